//! One way for every stage binary to start and fail: the exit codes (0 success, 1 an internal
//! error or problems found, 2 bad input or usage) come from one mapping, errors are printed as
//! `<program>: <error>` on stderr, and `--threads` sizes rayon's pool the same way everywhere;
//! the flags of a unit-running stage ([`RunFlags`]) are declared once, here.
//!
//! ```
//! use rhp_schemas::runtime::cli::exit_code_of;
//! let bad: Result<i32, rhp_schemas::Error> = Err(rhp_schemas::Error::Usage("--k 0".into()));
//! assert_eq!(exit_code_of("rhp-cluster", bad), 2);
//! assert_eq!(exit_code_of::<rhp_schemas::Error>("rhp-cluster", Ok(0)), 0);
//! ```
use crate::runtime::stage::{Shard, UnitError};
use std::process::ExitCode;

/// The run flags of every stage binary that runs units through [`crate::runtime::stage`]
/// (`rhp-ingest highd` and `shrp2`, `rhp-features`), declared once and flattened into each
/// command line (`#[command(flatten)]`), so that they read and behave the same in every stage.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RunFlags {
    /// Only the units of shard I of N (1-based), by a stable hash of the unit name.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Go on after a failed unit and list every failure at the end (exit 2 where all were bad
    /// input, 1 otherwise).
    #[arg(long)]
    pub keep_going: bool,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The exit code of a stage's `run`: its own code on success; on an error, the error printed
/// as `<program>: <error>` on stderr and its [`UnitError::exit_code`].
pub fn exit_code_of<E: UnitError>(program: &str, result: Result<i32, E>) -> i32 {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{program}: {e}");
            e.exit_code()
        }
    }
}

/// [`exit_code_of`] as the value `main` returns.
pub fn exit<E: UnitError>(program: &str, result: Result<i32, E>) -> ExitCode {
    ExitCode::from(exit_code_of(program, result).clamp(0, 255) as u8)
}

/// Sets the size of rayon's global pool (`--threads`); `None` or 0 keeps rayon's default
/// (one thread per core).
pub fn init_threads(threads: Option<usize>) -> crate::Result<()> {
    if let Some(n) = threads.filter(|n| *n > 0) {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| crate::Error::Usage(format!("--threads {n}: {e}")))?;
    }
    Ok(())
}
