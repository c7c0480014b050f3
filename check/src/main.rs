//! `rhp-check`: validates a store (schemas, manifests, hashes, row counts, windows invariants).
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

/// Validates every artifact of a store: its schema, its size, BLAKE3 hash and row count against
/// the stage's manifest, the windows' invariants, and that no file is missing, unrecorded or
/// left over from an interrupted write. Prints one line per file.
///
/// Exit codes: 0 clean, 1 problems found, 2 bad usage.
///
/// Example: rhp-check --store store --json
#[derive(Parser, Debug)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Args {
    /// The store root.
    #[arg(long)]
    store: PathBuf,
    /// Print the report as JSON on stdout (the per-file lines go to stderr).
    #[arg(long)]
    json: bool,
}

fn run(args: &Args) -> Result<i32, rhp_check::Error> {
    let report = rhp_check::check_store(&args.store)?;
    if args.json {
        eprint!("{}", report.text());
        match serde_json::to_string_pretty(&report) {
            Ok(text) => println!("{text}"),
            Err(e) => {
                eprintln!("error: cannot print the report as JSON: {e}");
                return Ok(1);
            }
        }
    } else {
        print!("{}", report.text());
    }
    Ok(report.exit_code())
}

fn main() -> ExitCode {
    let args = Args::parse();
    rhp_schemas::runtime::cli::exit("rhp-check", run(&args))
}
