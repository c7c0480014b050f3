//! Command-line options shared by every ingest subcommand.
use rhp_schemas::stage::Shard;
use std::path::PathBuf;

/// Options of a stage run over a store.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// The store root (`tracks/` is written below it).
    #[arg(long, default_value = "store")]
    pub store: PathBuf,
    /// Output rate in Hz; must divide the source rate (25 Hz highD, 10 Hz SHRP2).
    #[arg(long, default_value_t = 5)]
    pub hz: u32,
    /// Only the units of shard I of N (1-based), by a stable hash of the unit name.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Go on after a failed unit; exit 2 at the end with the list of failures.
    #[arg(long)]
    pub keep_going: bool,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Refuse at once, instead of waiting, when another run of this stage holds the lock.
    #[arg(long)]
    pub no_wait: bool,
}

impl StageArgs {
    /// The options of a plain run over `store`: every other option at its command-line default
    /// (5 Hz, no shard, stop at the first failure, one thread per core, no JSON, wait for locks).
    pub fn new(store: impl Into<PathBuf>) -> Self {
        StageArgs {
            store: store.into(),
            hz: 5,
            shard: None,
            keep_going: false,
            threads: None,
            json: false,
            no_wait: false,
        }
    }
}
