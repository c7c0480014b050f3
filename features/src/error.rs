use std::path::PathBuf;

/// Errors of the features stage.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An error of the shared store layer (I/O, Parquet, schema, manifest).
    #[error(transparent)]
    Store(#[from] rhp_schemas::Error),
    /// An operating-system error on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Input data that the stage cannot use (a duplicate row, a wrong sampling rate).
    #[error("{path}: {message}")]
    Input {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong, with the row, recording and agent where known.
        message: String,
    },
    /// Bad usage: an invalid argument or parameter value.
    #[error("{0}")]
    Usage(String),
    /// An Arrow operation failed while building an output.
    #[error("{context}: arrow: {source}")]
    Arrow {
        /// What was being built.
        context: String,
        /// The underlying error.
        source: arrow::error::ArrowError,
    },
}

impl Error {
    /// Wraps an I/O error with its path.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// Bad input or usage (exit code 2) rather than an internal failure (exit code 1).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Store(e) => e.is_bad_input(),
            Error::Input { .. } | Error::Usage(_) => true,
            Error::Io { .. } | Error::Arrow { .. } => false,
        }
    }
}

impl rhp_schemas::stage::UnitError for Error {
    fn is_bad_input(&self) -> bool {
        Error::is_bad_input(self)
    }
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
