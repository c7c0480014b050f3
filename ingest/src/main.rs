//! `rhp-ingest`: parses the command line into the library's options and calls the library.
//!
//! The flags' defaults are the library constructors' (`HighdOptions::new` and the others), so
//! that a default has one home.
use clap::{Args, Parser, Subcommand};
use rhp_ingest::bounds::Bounds;
use rhp_ingest::highd::HighdOptions;
use rhp_ingest::options::IngestOptions;
use rhp_ingest::shrp2::Shrp2Options;
use rhp_ingest::synth::highd::SynthHighdOptions;
use rhp_ingest::synth::shrp2::SynthShrp2Options;
use rhp_ingest::{highd, shrp2, synth};
use rhp_schemas::runtime::cli::RunFlags;
use std::path::PathBuf;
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
    Highd(HighdCli),
    /// Ingest an SHRP2 bird's-eye-view release folder.
    Shrp2(Shrp2Cli),
    /// Write raw recordings in a dataset's exact format from a traffic simulation.
    #[command(subcommand)]
    Synth(SynthCommand),
}

#[derive(Debug, Subcommand)]
enum SynthCommand {
    /// highD-format recordings (two directions, IDM + MOBIL traffic, 25 Hz).
    Highd(SynthHighdCli),
    /// An SHRP2-format release folder (urban events at 10 Hz).
    Shrp2(SynthShrp2Cli),
}

/// The defaults of [`IngestOptions`].
fn ingest_defaults() -> IngestOptions {
    IngestOptions::new("store")
}

/// Store and run options of `highd` and `shrp2` ([`IngestOptions`]).
#[derive(Debug, Args)]
struct StageCli {
    /// The store root (`tracks/` is written below it).
    #[arg(long, default_value_os_t = ingest_defaults().store)]
    store: PathBuf,
    /// Output rate in Hz; must divide the source rate (25 Hz highD, 10 Hz SHRP2).
    #[arg(long, default_value_t = ingest_defaults().hz)]
    hz: u32,
    #[command(flatten)]
    run: RunFlags,
    /// Refuse at once, instead of waiting, when another run of this stage holds the lock.
    #[arg(long)]
    no_wait: bool,
    /// Largest speed and velocity component of any raw row (m/s); a faster row fails its
    /// recording, naming file, line and column (docs/raw-input.md).
    #[arg(long, value_name = "M_S", default_value_t = ingest_defaults().bounds.max_speed_m_s)]
    max_speed: f64,
    /// Largest acceleration magnitude of any raw row (m/s^2); crash events may need more.
    #[arg(long, value_name = "M_S2", default_value_t = ingest_defaults().bounds.max_accel_m_s2)]
    max_accel: f64,
    /// Largest vehicle length (m).
    #[arg(long, value_name = "M", default_value_t = ingest_defaults().bounds.max_length_m)]
    max_length: f64,
    /// Largest vehicle width (m).
    #[arg(long, value_name = "M", default_value_t = ingest_defaults().bounds.max_width_m)]
    max_width: f64,
    /// How far (m) a raw position may lie outside its recording's extent (highD: the 420 m
    /// section and the lane markings' span; SHRP2: the distance covered at --max-speed).
    #[arg(long, value_name = "M", default_value_t = ingest_defaults().bounds.position_margin_m)]
    position_margin: f64,
}

impl StageCli {
    fn options(self) -> IngestOptions {
        IngestOptions {
            store: self.store,
            hz: self.hz,
            shard: self.run.shard,
            keep_going: self.run.keep_going,
            threads: self.run.threads,
            no_wait: self.no_wait,
            bounds: Bounds {
                max_speed_m_s: self.max_speed,
                max_accel_m_s2: self.max_accel,
                max_length_m: self.max_length,
                max_width_m: self.max_width,
                position_margin_m: self.position_margin,
            },
        }
    }
}

/// Options of `rhp-ingest highd` ([`HighdOptions`]).
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  rhp-ingest highd --raw data/highD --store store --recordings 01,07 --json"
)]
struct HighdCli {
    /// Folder with `NN_recordingMeta.csv`, `NN_tracksMeta.csv`, `NN_tracks.csv`.
    #[arg(long)]
    raw: PathBuf,
    /// Only these recordings (comma-separated ids, e.g. `01,07`); outputs of others are kept.
    #[arg(long, value_delimiter = ',')]
    recordings: Option<Vec<String>>,
    #[command(flatten)]
    stage: StageCli,
}

/// Options of `rhp-ingest shrp2` ([`Shrp2Options`]).
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  rhp-ingest shrp2 --raw raw/SHRP2 --store store --categories Crash,NearCrash"
)]
struct Shrp2Cli {
    /// The release folder (`metadata_birdseye.csv` and one folder per category).
    #[arg(long)]
    raw: PathBuf,
    /// Only these category folders (comma-separated, e.g. `Crash,NearCrash`); outputs of the
    /// others are kept.
    #[arg(long, value_delimiter = ',')]
    categories: Option<Vec<String>>,
    #[command(flatten)]
    stage: StageCli,
}

/// The defaults of [`SynthHighdOptions`].
fn synth_highd_defaults() -> SynthHighdOptions {
    SynthHighdOptions::new("")
}

/// Options of `rhp-ingest synth highd` ([`SynthHighdOptions`]).
#[derive(Debug, Args)]
#[command(
    after_help = "Example:\n  rhp-ingest synth highd --out raw/highD --recordings 3 --minutes 2 --seed 7 --truth"
)]
struct SynthHighdCli {
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// Number of recordings.
    #[arg(long, default_value_t = synth_highd_defaults().recordings)]
    recordings: u32,
    /// Minutes per recording (highD's are about 15).
    #[arg(long, default_value_t = synth_highd_defaults().minutes)]
    minutes: f64,
    /// Random seed: the same seed gives the same files.
    #[arg(long, default_value_t = synth_highd_defaults().seed)]
    seed: u64,
    /// Id of the first recording (later ones follow on).
    #[arg(long, default_value_t = synth_highd_defaults().first_recording)]
    first_recording: u32,
    /// Also write `NN_truth.csv`: the simulator's own road-frame state at full precision.
    #[arg(long)]
    truth: bool,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
}

/// The defaults of [`SynthShrp2Options`].
fn synth_shrp2_defaults() -> SynthShrp2Options {
    SynthShrp2Options::new("")
}

/// Options of `rhp-ingest synth shrp2` ([`SynthShrp2Options`]).
#[derive(Debug, Args)]
#[command(after_help = "Example:\n  rhp-ingest synth shrp2 --out raw/SHRP2 --events 40 --seed 7")]
struct SynthShrp2Cli {
    /// Output release folder.
    #[arg(long)]
    out: PathBuf,
    /// Number of events.
    #[arg(long, default_value_t = synth_shrp2_defaults().events)]
    events: usize,
    /// Random seed (the output is a function of the seed and the number of events).
    #[arg(long, default_value_t = synth_shrp2_defaults().seed)]
    seed: u64,
    /// Also write the simulator's ground truth under `OUT/ground_truth/`.
    #[arg(long)]
    truth: bool,
}

fn run() -> Result<i32, rhp_ingest::Error> {
    let cli = Cli::parse();
    let (summary, json) = match cli.command {
        Command::Highd(a) => {
            let json = a.stage.run.json;
            let options = HighdOptions {
                raw: a.raw,
                recordings: a.recordings,
                stage: a.stage.options(),
            };
            (highd::run(&options)?, json)
        }
        Command::Shrp2(a) => {
            let json = a.stage.run.json;
            let options = Shrp2Options {
                raw: a.raw,
                categories: a.categories,
                stage: a.stage.options(),
            };
            (shrp2::run(&options)?, json)
        }
        Command::Synth(SynthCommand::Highd(a)) => {
            let options = SynthHighdOptions {
                out: a.out,
                recordings: a.recordings,
                minutes: a.minutes,
                seed: a.seed,
                first_recording: a.first_recording,
                truth: a.truth,
                threads: a.threads,
            };
            eprintln!("{}", synth::highd::run(&options)?);
            return Ok(0);
        }
        Command::Synth(SynthCommand::Shrp2(a)) => {
            let options = SynthShrp2Options {
                out: a.out,
                events: a.events,
                seed: a.seed,
                truth: a.truth,
            };
            eprintln!("{}", synth::shrp2::run(&options)?);
            return Ok(0);
        }
    };
    Ok(rhp_schemas::runtime::stage::finish(&summary, json))
}

fn main() -> ExitCode {
    rhp_schemas::runtime::cli::exit("rhp-ingest", run())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bare command lines give the library's defaults.
    #[test]
    fn the_command_line_defaults_are_the_library_defaults() {
        let Command::Highd(h) = Cli::parse_from(["rhp-ingest", "highd", "--raw", "r"]).command
        else {
            panic!("not highd")
        };
        assert!(!h.stage.run.json);
        let options = h.stage.options();
        assert_eq!(
            format!("{options:?}"),
            format!("{:?}", IngestOptions::new("store"))
        );
        assert_eq!(options.bounds, Bounds::DEFAULT);
        // Each bound's flag sets its field.
        let Command::Shrp2(s) = Cli::parse_from([
            "rhp-ingest",
            "shrp2",
            "--raw",
            "r",
            "--max-speed",
            "120",
            "--max-accel",
            "90",
            "--max-length",
            "40",
            "--max-width",
            "6",
            "--position-margin",
            "0",
        ])
        .command
        else {
            panic!("not shrp2")
        };
        assert_eq!(
            s.stage.options().bounds,
            Bounds {
                max_speed_m_s: 120.0,
                max_accel_m_s2: 90.0,
                max_length_m: 40.0,
                max_width_m: 6.0,
                position_margin_m: 0.0,
            }
        );
        let Command::Synth(SynthCommand::Highd(s)) =
            Cli::parse_from(["rhp-ingest", "synth", "highd", "--out", "o"]).command
        else {
            panic!("not synth highd")
        };
        let d = SynthHighdOptions::new("o");
        assert_eq!(
            (
                s.recordings,
                s.minutes,
                s.seed,
                s.first_recording,
                s.truth,
                s.threads
            ),
            (
                d.recordings,
                d.minutes,
                d.seed,
                d.first_recording,
                d.truth,
                d.threads
            )
        );
        let Command::Synth(SynthCommand::Shrp2(s)) =
            Cli::parse_from(["rhp-ingest", "synth", "shrp2", "--out", "o"]).command
        else {
            panic!("not synth shrp2")
        };
        let d = SynthShrp2Options::new("o");
        assert_eq!((s.events, s.seed, s.truth), (d.events, d.seed, d.truth));
    }
}
