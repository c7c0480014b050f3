//! Shared ground of every RHP pipeline stage.
//!
//! - [`artifact`]: the Arrow schema of every artifact (columns with docs and units), its name and
//!   version, and validation of files against it;
//! - [`tracks`]: the `tracks` and `recordings` artifacts written by `rhp-ingest`, and [`table`]:
//!   a `tracks` file read as column vectors;
//! - [`events`]: the per-event table of SHRP2 (scenario, event window, impact time);
//! - [`features`]: the `risk` and `windows` artifacts written by `rhp-features`, and
//!   [`windows_config`]: the configuration a windows file records (`rhp.config`);
//! - [`runs`]: the `train_log` of a training run;
//! - [`evaluation`]: the `predictions`, `metrics` and `summary` artifacts written by `rhp-eval`;
//! - [`store`]: the store's layout, the path of every artifact, and [`catalog`]: the way back
//!   (from a file's place to the artifact it must be);
//! - [`risk`]: the risk field's parameters (one type, one set of defaults), and [`geometry`]:
//!   the road frame to an agent's frame (nalgebra's `Isometry2`);
//! - [`enums`]: dataset, split, scenario and agent class;
//! - [`runtime`]: what every stage binary shares apart from the schemas: incremental runs
//!   (`runtime::manifest`, `runtime::stage`) under a per-stage lock (`runtime::lock`),
//!   crash-safe writes (`runtime::atomic`, `runtime::parquet_io`), one way to start and fail
//!   (`runtime::cli`) and to turn a reader's panic into an error (`runtime::guard`).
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
pub mod enums;
mod error;
pub mod evaluation;
pub mod events;
pub mod features;
pub mod geometry;
pub mod intentions;
pub mod risk;
pub mod runs;
pub mod runtime;
pub mod store;
pub mod table;
pub mod tracks;
pub mod windows_config;

/// Arrow's error, which [`Error::arrow`] wraps (named here so that the stage errors'
/// [`store_error_constructors`] need no Arrow dependency of their own).
pub use arrow::error::ArrowError;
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
