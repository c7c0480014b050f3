use std::path::PathBuf;

/// Errors of `rhp-check` itself (problems found in the store are not errors: they are reported).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Bad usage: the store is not a folder.
    #[error("{0}")]
    Usage(String),
    /// The store could not be listed.
    #[error("{path}: {source}")]
    Io {
        /// The folder concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

impl rhp_schemas::stage::UnitError for Error {
    fn is_bad_input(&self) -> bool {
        matches!(self, Error::Usage(_))
    }
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
