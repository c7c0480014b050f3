use std::path::PathBuf;

/// Errors of the shared store layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An operating-system error on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A Parquet file could not be written or read.
    #[error("{path}: parquet: {source}")]
    Parquet {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: parquet::errors::ParquetError,
    },
    /// An Arrow operation failed (building a batch, casting).
    #[error("{context}: arrow: {source}")]
    Arrow {
        /// What was being done.
        context: String,
        /// The underlying error.
        source: arrow::error::ArrowError,
    },
    /// A file does not match the schema it should have.
    #[error("{path}: {message}")]
    Schema {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong: the missing or mistyped column, the wrong version.
        message: String,
    },
    /// A manifest could not be parsed.
    #[error("{path}: manifest: {message}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Bad usage: an invalid argument value.
    #[error("{0}")]
    Usage(String),
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A bad command line or setting (exit code 2).
    pub fn usage(message: String) -> Self {
        Error::Usage(message)
    }

    /// An Arrow error while building or reading `context` (a file, a batch).
    pub fn arrow(context: String, source: arrow::error::ArrowError) -> Self {
        Error::Arrow { context, source }
    }

    /// Whether the error comes from the input or the command line (exit code 2) rather than from
    /// the machine or the program (exit code 1).
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            Error::Schema { .. } | Error::Manifest { .. } | Error::Usage(_)
        )
    }
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Gives a stage crate's error, which wraps this error in a `Store` variant, the constructors
/// `io`, `arrow` and `usage` of the store's error (one home for what every stage's error
/// builds the same way): `rhp_schemas::store_error_constructors!(Error);` beside its enum.
#[macro_export]
macro_rules! store_error_constructors {
    ($error:ident) => {
        impl $error {
            /// An I/O error on `path`, as the store's error.
            pub fn io(path: impl Into<std::path::PathBuf>, source: std::io::Error) -> Self {
                $error::Store($crate::Error::io(path, source))
            }

            /// An Arrow error while building or reading `context`, as the store's error.
            pub fn arrow(context: String, source: $crate::ArrowError) -> Self {
                $error::Store($crate::Error::arrow(context, source))
            }

            /// A bad command line or setting (exit code 2), as the store's error.
            pub fn usage(message: String) -> Self {
                $error::Store($crate::Error::usage(message))
            }
        }
    };
}
