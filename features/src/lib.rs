//! `rhp-features`: the risk potential field ([`risk`]), the per-step risk every agent perceives
//! ([`perstep`], the `risk` artifact) and the training windows (the `windows` artifact, cut and
//! filled by `rhp_windows`, with its splits, labels and the authors' neighbour selection);
//! [`stage`] runs it all incrementally over a store.
//!
//! ```
//! use rhp_features::risk::closest_approach;
//! use rhp_schemas::risk::RiskParams;
//! // j 30 m behind i on the same line, closing at 6 m/s: d = p_i - p_j = (30, 0), w = (-6, 0).
//! let (t_m, d_m) = closest_approach([30.0, 0.0], [-6.0, 0.0]).unwrap();
//! assert_eq!((t_m, d_m), (5.0, 0.0));
//! assert!(RiskParams::default().validate().is_ok());
//! ```
#![deny(missing_docs)]

pub mod perstep;
pub mod risk;
pub mod stage;

/// The error type of this stage: the windows' own (`rhp_windows::Error`), one type for the
/// cutting of windows and everything around it.
pub use rhp_windows::{Error, Result};
