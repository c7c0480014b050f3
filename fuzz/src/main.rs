//! `rhp-fuzz`: parses the command line and runs the fuzz drivers (bench/fuzz/run.sh).
use clap::Parser;
use rhp_fuzz::{RunOptions, run, targets};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Seeded, structure-aware fuzzing of the pipeline's readers.
#[derive(Debug, Parser)]
#[command(
    name = "rhp-fuzz",
    after_help = "Examples:\n  rhp-fuzz all --cases 100000 --work target/fuzz\n  rhp-fuzz highd --seed 1 --first-case 4711 --cases 1   (replay one case)\n\nExit codes: 0 nothing found, 1 a finding (panic, error naming no file, invalid output), 2 bad usage, 3 a case ran past --time-limit-s."
)]
struct Cli {
    /// Readers: `all` or a comma-separated list of highd, shrp2-h5, shrp2-csv, shrp2-parquet,
    /// tracks, windows, intentions, checkpoints.
    readers: String,
    /// Cases per reader.
    #[arg(long, default_value_t = 1000)]
    cases: u64,
    /// Index of the first case (with --cases 1: replay one case).
    #[arg(long, default_value_t = 0)]
    first_case: u64,
    /// Seed of the run.
    #[arg(long, default_value_t = 20)]
    seed: u64,
    /// A case running longer than this is a hang (s).
    #[arg(long, default_value_t = 10.0)]
    time_limit_s: f64,
    /// Worker threads per reader.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Scratch folder (created; emptied of this run's files at the end).
    #[arg(long, default_value = "target/fuzz")]
    work: PathBuf,
    /// The SHRP2 fixtures folder (default: the ingest tests').
    #[arg(long)]
    fixtures: Option<PathBuf>,
    /// A progress line on stderr every this many cases (0: none).
    #[arg(long, default_value_t = 10_000)]
    progress_every: u64,
    /// Append each reader's report as one JSON line to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let names: Vec<String> = if cli.readers == "all" {
        targets::NAMES.iter().map(|s| s.to_string()).collect()
    } else {
        cli.readers
            .split(',')
            .map(|s| s.trim().to_string())
            .collect()
    };
    if !(cli.time_limit_s > 0.0 && cli.time_limit_s.is_finite()) {
        eprintln!("error: --time-limit-s must be a positive number of seconds");
        return ExitCode::from(2);
    }
    let fixtures = cli
        .fixtures
        .clone()
        .unwrap_or_else(targets::default_fixtures);
    let mut clean = true;
    for name in &names {
        let setup = cli.work.join(format!("{name}-setup"));
        let target = match targets::build(name, &setup, &fixtures) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("error: {name}: {e}");
                return ExitCode::from(2);
            }
        };
        let options = RunOptions {
            cases: cli.cases,
            first_case: cli.first_case,
            seed: cli.seed,
            time_limit: Duration::from_secs_f64(cli.time_limit_s),
            jobs: cli.jobs,
            work: cli.work.clone(),
            max_listed: 20,
            progress_every: cli.progress_every,
        };
        let report = match run(target.as_ref(), &options) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("error: {name}: scratch folder {}: {e}", cli.work.display());
                return ExitCode::from(1);
            }
        };
        let _ = std::fs::remove_dir_all(&setup);
        println!("{}", report.line());
        for f in &report.findings {
            println!(
                "  {} case {} ({}): {}\n    replay: rhp-fuzz {name} --seed {} --first-case {} --cases 1",
                f.kind, f.case, f.what, f.message, cli.seed, f.case
            );
        }
        if !report.guarded_cases.is_empty() {
            let cases: Vec<String> = report.guarded_cases.iter().map(u64::to_string).collect();
            println!(
                "  caught by a guard, during cases {} (not findings; replay one: rhp-fuzz {name} \
                 --seed {} --first-case K --cases 1 --jobs 1)",
                cases.join(", "),
                cli.seed
            );
        }
        if let Some(path) = &cli.json {
            let line = serde_json::to_string(&report).unwrap_or_default() + "\n";
            let appended = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()));
            if let Err(e) = appended {
                eprintln!("error: --json {}: {e}", path.display());
                return ExitCode::from(1);
            }
        }
        clean &= report.clean();
    }
    if clean {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
