//! `rhp-windows`: how a training window is cut from a `risk` table and filled with its tensors,
//! in one place for the writer and the readers of the `windows` artifact. rhp-features cuts
//! and writes the dense layout with it ([`windower`], with the splits and scenario labels of
//! [`split`] and the authors' neighbour selection of [`paper_neighbours`]); rhp-cluster,
//! rhp-train and rhp-eval read the `keys` layout through [`assemble`], which fills a keys
//! file's windows from the same code, so a window is the same tensor whichever layout holds it.
//!
//! This crate is below the stages and above the contract (`rhp-schemas`): the artifacts'
//! schemas say what a window's columns are; this crate is the one computation of their values.
//!
//! ```
//! use rhp_schemas::enums::Split;
//! use rhp_windows::split::highd_split;
//! // A highD ego's split is its id against the recording's largest: 70 / 10 / 20.
//! assert_eq!(highd_split(70, 100), Split::Train);
//! assert_eq!(highd_split(75, 100), Split::Val);
//! assert_eq!(highd_split(81, 100), Split::Test);
//! ```
#![deny(missing_docs)]

pub mod assemble;
mod error;
pub mod paper_neighbours;
pub mod split;
pub mod windower;

pub use error::{Error, Result};
