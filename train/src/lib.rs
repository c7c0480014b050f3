#![deny(missing_docs)]
//! `rhp-train`: the training stage (`rhp-train`) and the evaluation stage (`rhp-eval`) of the
//! RHP networks of `rhp-model`.
//!
//! Rooms, bottom to top (no room uses one above it): [`device`] (the `--device` backends),
//! [`allocator`]; [`data`] (the streaming `windows` loader); [`metrics`] and [`kinematic`]
//! (displacement metrics, the constant-velocity and -acceleration baselines); [`run`] (the run
//! folder: configuration, checkpoints, intentions, log); [`training`] (the training loop);
//! [`authors`] (the authors' network as runs: imported, and trained their way);
//! [`inference`] (loading a run of any kind and predicting); [`stage`] (the training stage,
//! `rhp-train`'s top) and [`eval`] (the evaluation stage, `rhp-eval`'s top). [`synthetic`]
//! writes generated `windows` and `intentions` files for tests and benchmarks.
pub mod allocator;
pub mod authors;
pub mod data;
pub mod device;
pub mod eval;
pub mod inference;
pub mod kinematic;
pub mod metrics;
pub mod run;
pub mod stage;
pub mod synthetic;
pub mod training;

/// The error type of the networks and both stages (`rhp_model::error`).
pub use rhp_model::error;
pub use rhp_model::{Error, Result};
