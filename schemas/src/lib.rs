//! Shared ground of every RHP pipeline stage.
//!
//! - [`artifact`]: the Arrow schema of every artifact (columns with docs and units), its name and
//!   version, and validation of files against it;
//! - [`tracks`]: the `tracks` and `recordings` artifacts written by `rhp-ingest`, and [`table`]:
//!   a `tracks` file read as column vectors;
//! - [`events`]: the per-event table of SHRP2 (scenario, event window, impact time);
//! - [`features`]: the `risk` and `windows` artifacts written by `rhp-features`;
//! - [`runs`]: the `train_log` of a training run;
//! - [`evaluation`]: the `predictions`, `metrics` and `summary` artifacts written by `rhp-eval`;
//! - [`store`]: the store's layout, the path of every artifact, and [`catalog`]: the way back
//!   (from a file's place to the artifact it must be);
//! - [`risk`]: the risk field's parameters (one type, one set of defaults);
//! - [`enums`]: dataset, split, scenario and agent class;
//! - [`manifest`] and [`stage`]: incremental runs (what each output was made from, which units to
//!   redo, skip or remove) with a per-stage lock;
//! - [`cli`]: one way for every binary to start and fail (exit codes, threads), and [`guard`]:
//!   one way to turn a third-party reader's panic into an error;
//! - [`atomic`] and [`parquet_io`]: crash-safe writes (temporary file, fsync, rename) of Parquet
//!   files carrying the schema name and the stage's configuration in their key-value metadata.
//!
//! ```
//! use rhp_schemas::tracks;
//! let schema = tracks::tracks_schema();
//! assert_eq!(schema.field(0).name(), "dataset");
//! assert_eq!(schema.metadata()["rhp.schema"], "tracks/1");
//! ```
#![deny(missing_docs)]

pub mod artifact;
pub mod catalog;
pub mod atomic;
pub mod cli;
pub mod enums;
mod error;
pub mod evaluation;
pub mod events;
pub mod features;
pub mod guard;
pub mod intentions;
pub mod lock;
pub mod manifest;
pub mod parquet_io;
pub mod risk;
pub mod runs;
pub mod stage;
pub mod store;
pub mod table;
pub mod tracks;

pub use error::{Error, Result};

/// Every artifact of the store that this crate defines (`windows` with the default N = 8), in
/// pipeline order: the column reference (docs/artifacts.md) is generated from these.
pub fn artifacts() -> Vec<artifact::Artifact> {
    vec![
        tracks::tracks(),
        tracks::recordings(),
        events::events(),
        features::risk(),
        features::windows(8),
        intentions::intentions(),
        runs::train_log(),
        evaluation::predictions(),
        evaluation::metrics(),
        evaluation::summary(),
        evaluation::seed_summary(),
    ]
}
