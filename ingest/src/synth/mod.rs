//! Generators of raw recordings in each dataset's exact format, from traffic simulations.
pub mod highd;
pub use crate::shrp2::synth as shrp2;
