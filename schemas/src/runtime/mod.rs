//! The runtime every stage binary shares, apart from the artifact schemas it moves: what a
//! stage does (run units incrementally, lock, record, write crash-safe, start and fail) rather
//! than what its files are.
//!
//! - [`stage`]: the incremental unit runner (skip / redo / remove from the [`manifest`], rayon
//!   across units, the summary), under a per-stage [`lock`];
//! - [`manifest`]: what each output was made from (names, sizes, BLAKE3 hashes);
//! - [`atomic`] and [`parquet_io`]: crash-safe writes (temporary file, fsync, rename) of Parquet
//!   files carrying the schema name and the stage's configuration in their key-value metadata,
//!   and their checked reading;
//! - [`guard`]: one way to turn a third-party reader's panic into an error;
//! - [`cli`]: one way for every binary to start and fail (exit codes, threads).
//!
//! It depends on the layout ([`crate::store`]) and the [`crate::artifact`] type, never on an
//! artifact module: those sit above it and use it to read and write their files.

pub mod atomic;
pub mod cli;
pub mod guard;
pub mod lock;
pub mod manifest;
pub mod parquet_io;
pub mod stage;
