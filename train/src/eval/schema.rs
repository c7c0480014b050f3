//! The evaluation artifacts (their one home is `rhp_schemas::evaluation`, beside every other
//! artifact of the store).
pub use rhp_schemas::evaluation::*;
