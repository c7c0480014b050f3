//! `rhp-cluster`: the intention trajectories of METHOD.md (Intention trajectories): k-means
//! over the ego futures of the training windows, written as `store/intentions/<name>.parquet`
//! (the `intentions` artifact of `rhp_schemas::intentions`).
//!
//! - [`sample`]: streams the windows files (two columns, row group by row group) and keeps a
//!   seeded uniform sample (reservoir sampling) of at most `--max-windows` ego futures;
//! - [`kmeans`]: k-means++ initialisations, Lloyd iterations, the best inertia kept, by
//!   linfa-clustering or by this crate's faster engine;
//! - [`stage`]: the incremental stage (one unit per name, chained to the windows);
//! - [`synth`]: valid windows files with chosen ego futures (tests, benchmark).
//!
//! ```
//! use rhp_cluster::kmeans::{kmeans, KMeansConfig};
//! // Four points on a line (d = 1): two clusters with means 0.5 and 10.5, inertia 1 m^2.
//! let config = KMeansConfig { k: 2, ..KMeansConfig::default() };
//! let c = kmeans(&[0.0, 1.0, 10.0, 11.0], 1, &config).unwrap();
//! assert!((c.inertia - 1.0).abs() < 1e-9);
//! ```
#![deny(missing_docs)]

mod error;
pub mod kmeans;
pub mod sample;
pub mod stage;
pub mod synth;

pub use error::{Error, Result};
pub use stage::{ClusterOptions, run};
