use std::path::PathBuf;

/// Errors of `rhp-cluster`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An error of the shared store layer (I/O, Parquet, schema mismatch, manifest).
    #[error(transparent)]
    Store(#[from] rhp_schemas::Error),
    /// Reading a windows file of either layout (`rhp_windows::assemble`).
    #[error(transparent)]
    Windows(#[from] rhp_windows::Error),
    /// The input cannot be clustered as asked (an empty split, k larger than the windows).
    #[error("{0}")]
    Input(String),
    /// A windows file holds a value that cannot be clustered (NaN, a wrong list length).
    #[error("{path}: row {row}: {message}")]
    BadRow {
        /// The windows file.
        path: PathBuf,
        /// 0-based row in the file.
        row: u64,
        /// What is wrong.
        message: String,
    },
    /// linfa's k-means failed.
    #[error("linfa k-means: {0}")]
    Linfa(String),
}

rhp_schemas::store_error_constructors!(Error);

impl Error {
    /// Whether the error comes from the input or the command line (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Error::Store(e) => e.is_bad_input(),
            Error::Windows(e) => e.is_bad_input(),
            Error::Input(_) | Error::BadRow { .. } => true,
            Error::Linfa(_) => false,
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
