//! The authors' network as runs of this store (the network itself is `rhp_model::authors`):
//!
//! - [`run`]: the imported run folder (`rhp-train import-authors`) and its predictions in
//!   this project's metres and agent frame, for `rhp-eval`;
//! - [`train`]: training it their way (`rhp-train --model authors`, their targets, loss,
//!   clipping and schedule; docs/authors-training.md).
pub mod run;
pub mod train;
