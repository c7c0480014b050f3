#![deny(missing_docs)]
//! `rhp-train`: the Risk Horizon Profiling (RHP) trajectory-prediction model in Burn, its
//! losses, the streaming `windows` loader, and the training stage with checkpoints and resume.
//!
//! Layout (Burn-examples style): [`model`] (the network, one module per part, with its
//! learnable risk field, its variants and its forms), [`loss`], [`data`] (the streaming
//! loader), [`training`] (the training loop), [`run`] (the run folder: config, checkpoints, intentions,
//! log), [`inference`] (loading a run and
//! predicting), [`eval`] (the evaluation stage: metrics, baselines, tables, plots),
//! [`baselines`] (the learned baselines CS-LSTM and S-LSTM), [`model_kind`] (which network
//! a run trains) and [`authors`] (the authors' released network, its checkpoint import and
//! inputs).
pub mod allocator;
pub mod authors;
pub mod baselines;
pub mod cli;
pub mod clip;
pub mod data;
pub mod error;
pub mod eval;
pub mod fused;
pub mod inference;
pub mod loss;
pub mod model;
pub mod model_kind;
pub mod params;
pub mod run;
pub mod synthetic;
pub mod training;

pub use error::{Error, Result};
