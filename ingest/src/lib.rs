//! `rhp-ingest`: raw highD and SHRP2 recordings -> the common `tracks` Parquet format, and
//! generators of raw recordings in each dataset's exact format.
//!
//! - [`highd`]: reads `NN_recordingMeta.csv`, `NN_tracksMeta.csv`, `NN_tracks.csv` with polars
//!   under an explicit schema, validates them, converts to the road frame, decimates to 5 Hz and
//!   writes `store/tracks/highD/NN.parquet` and `store/tracks/highD/recordings/NN.parquet`.
//! - [`shrp2`]: reads the SHRP2 bird's-eye-view release folder.
//! - [`synth`]: traffic simulations that write raw files in the datasets' formats.
//!
//! - [`csv`]: the strict CSV reader of the highD files; blank lines (LF or CRLF) are skipped
//!   wherever they are, as pandas skips them, and every other malformed line is refused with
//!   its line number (docs/raw-input.md).
//!
//! - [`bounds`]: the physical bounds every raw value is checked against, on every row read, by
//!   both datasets' readers (docs/raw-input.md).
//! - [`options`]: [`options::IngestOptions`], the options every ingest run shares (store, rate,
//!   shard, threads, bounds), which `rhp-ingest`'s command line fills.
//!
//! Every reader runs through [`rhp_schemas::runtime::stage::run_units`], so re-runs are incremental. The
//! inputs are matched on file name, size and BLAKE3, not on their folder: a raw folder moved or
//! copied elsewhere does no work.
#![deny(missing_docs)]

pub mod bounds;
pub mod csv;
mod error;
pub mod highd;
pub mod options;
pub mod shrp2;
pub mod synth;

pub use error::{Error, Result};

/// Code version recorded in the `tracks` manifest: outputs of another version are redone.
pub fn code_version() -> String {
    format!(
        "rhp-ingest {} tracks/{}",
        env!("CARGO_PKG_VERSION"),
        rhp_schemas::tracks::TRACKS_VERSION
    )
}
