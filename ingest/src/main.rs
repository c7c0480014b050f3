//! `rhp-ingest`: parses the command line and calls the library.
use clap::{Parser, Subcommand};
use rhp_ingest::{highd, shrp2, synth};
use std::process::ExitCode;

/// Raw highD / SHRP2 recordings -> `tracks` Parquet; generators of raw recordings.
#[derive(Debug, Parser)]
#[command(
    name = "rhp-ingest",
    version,
    after_help = "Examples:\n  rhp-ingest synth highd --out raw/highD --recordings 2 --minutes 1 --seed 7\n  rhp-ingest highd --raw raw/highD --store store\n  rhp-ingest synth shrp2 --out raw/SHRP2 --events 40\n  rhp-ingest shrp2 --raw raw/SHRP2 --store store"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Ingest highD recordings (`NN_recordingMeta.csv`, `NN_tracksMeta.csv`, `NN_tracks.csv`).
    Highd(highd::HighdArgs),
    /// Ingest an SHRP2 bird's-eye-view release folder.
    Shrp2(shrp2::Shrp2Args),
    /// Write raw recordings in a dataset's exact format from a traffic simulation.
    #[command(subcommand)]
    Synth(SynthCommand),
}

#[derive(Debug, Subcommand)]
enum SynthCommand {
    /// highD-format recordings (two directions, IDM + MOBIL traffic, 25 Hz).
    Highd(synth::highd::SynthHighdArgs),
    /// An SHRP2-format release folder (urban events at 10 Hz).
    Shrp2(synth::shrp2::SynthShrp2Args),
}

fn run() -> Result<i32, rhp_ingest::Error> {
    let cli = Cli::parse();
    let (summary, json) = match cli.command {
        Command::Highd(args) => (highd::run(&args)?, args.stage.json),
        Command::Shrp2(args) => (shrp2::run(&args)?, args.stage.json),
        Command::Synth(SynthCommand::Highd(args)) => {
            eprintln!("{}", synth::highd::run(&args)?);
            return Ok(0);
        }
        Command::Synth(SynthCommand::Shrp2(args)) => {
            eprintln!("{}", synth::shrp2::run(&args)?);
            return Ok(0);
        }
    };
    Ok(rhp_schemas::stage::finish(&summary, json))
}

fn main() -> ExitCode {
    rhp_schemas::cli::exit("rhp-ingest", run())
}
