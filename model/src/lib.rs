#![deny(missing_docs)]
//! `rhp-model`: the networks of the RHP project in Burn, with their inputs, outputs, losses
//! and gradient tools; no files, no loader, no training loop (those are `rhp-train`'s).
//!
//! Rooms, bottom to top: [`error`]; [`batch`] (what every network reads, [`Batch`], and
//! returns, [`Prediction`]); [`params`] and [`clip`] (parameters by id, global-norm
//! clipping); [`rhp`] (the RHP model: configuration, variants, forms, encoder, coarse head,
//! risk field, profiler, decoder); [`loss`] (its losses); [`baselines`] (CS-LSTM, S-LSTM);
//! [`authors`] (the authors' released network, its weights, inputs, loss); [`kind`] (which
//! network a run trains and what the trainer needs of each); [`synthetic`] (generated batches
//! for tests and benchmarks). The fused CPU kernels are `rhp-kernels`, below this crate.
pub mod authors;
pub mod baselines;
pub mod batch;
pub mod clip;
pub mod error;
pub mod kind;
pub mod loss;
pub mod params;
pub mod rhp;
pub mod synthetic;

pub use batch::{Batch, Prediction};
pub use error::{Error, Result};
