use std::path::PathBuf;

/// Errors of cutting and assembling windows, and of the features stage (which shares this type).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An error of the shared store layer (I/O, Parquet, schema, manifest).
    #[error(transparent)]
    Store(#[from] rhp_schemas::Error),
    /// Input data that the stage cannot use (a duplicate row, a wrong sampling rate).
    #[error("{path}: {message}")]
    Input {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong, with the row, recording and agent where known.
        message: String,
    },
}

rhp_schemas::store_error_constructors!(Error);

impl Error {
    /// Bad input or usage (exit code 2) rather than an internal failure (exit code 1).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Store(e) => e.is_bad_input(),
            Error::Input { .. } => true,
        }
    }
}

impl rhp_schemas::runtime::stage::UnitError for Error {
    fn is_bad_input(&self) -> bool {
        Error::is_bad_input(self)
    }
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
