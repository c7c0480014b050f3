//! The crate's error type.
use std::path::PathBuf;

/// Errors of the training stage.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Bad input or usage (exit code 2): a wrong argument, a missing or malformed input file.
    #[error("{0}")]
    Input(String),
    /// A Parquet or Arrow error reading a file.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The store layer (schemas, manifests, Parquet and other file I/O, locks, usage).
    #[error(transparent)]
    Store(#[from] rhp_schemas::Error),
    /// Saving or loading a checkpoint failed.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Training diverged (a non-finite loss) or another internal failure (exit code 1).
    #[error("{0}")]
    Internal(String),
}

rhp_schemas::store_error_constructors!(Error);

impl rhp_schemas::runtime::stage::UnitError for Error {
    fn is_bad_input(&self) -> bool {
        match self {
            Error::Input(_) | Error::Read { .. } => true,
            // The store's error knows whether it is the input's fault (a schema, a manifest)
            // or the machine's (a full disk while writing a checkpoint is not bad input).
            Error::Store(e) => e.is_bad_input(),
            _ => false,
        }
    }
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;
