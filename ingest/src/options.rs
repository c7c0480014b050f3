//! Options shared by every ingest run (the library's types; `rhp-ingest`'s command line maps
//! its flags onto them).
use crate::bounds::Bounds;
use rhp_schemas::runtime::stage::Shard;
use std::path::PathBuf;

/// Options of a stage run over a store.
#[derive(Debug, Clone)]
pub struct IngestOptions {
    /// The store root (`tracks/` is written below it).
    pub store: PathBuf,
    /// Output rate in Hz; must divide the source rate (25 Hz highD, 10 Hz SHRP2).
    pub hz: u32,
    /// Only the units of shard I of N (1-based), by a stable hash of the unit name.
    pub shard: Option<Shard>,
    /// Go on after a failed unit; exit 2 at the end with the list of failures.
    pub keep_going: bool,
    /// Worker threads (default: one per core).
    pub threads: Option<usize>,
    /// Refuse at once, instead of waiting, when another run of this stage holds the lock.
    pub no_wait: bool,
    /// The physical bounds every raw value must keep ([`crate::bounds`]); they decide only
    /// whether a recording is accepted, never its outputs (so they are not in the manifest's
    /// configuration).
    pub bounds: Bounds,
}

impl IngestOptions {
    /// The options of a plain run over `store`: every other option at its command-line default
    /// (5 Hz, no shard, stop at the first failure, one thread per core, wait for locks,
    /// [`Bounds::DEFAULT`]).
    pub fn new(store: impl Into<PathBuf>) -> Self {
        IngestOptions {
            store: store.into(),
            hz: 5,
            shard: None,
            keep_going: false,
            threads: None,
            no_wait: false,
            bounds: Bounds::DEFAULT,
        }
    }
}
