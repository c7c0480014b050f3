use std::path::PathBuf;

/// Errors of `rhp-ingest`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Bad raw input: names the file and, where known, the line (1-based, the header is line 1)
    /// and the column.
    #[error("{}", input_message(file, *line, column.as_deref(), message))]
    Input {
        /// The raw file.
        file: PathBuf,
        /// 1-based line (CSV) or row where known.
        line: Option<u64>,
        /// Column name where known.
        column: Option<String>,
        /// What is wrong and what was expected.
        message: String,
    },
    /// Bad usage of the command line.
    #[error("{0}")]
    Usage(String),
    /// The store layer (manifest, Parquet writes, locks).
    #[error(transparent)]
    Store(#[from] rhp_schemas::Error),
    /// An I/O error on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Building Arrow arrays failed.
    #[error("{context}: arrow: {source}")]
    Arrow {
        /// What was being built.
        context: String,
        /// The underlying error.
        source: arrow::error::ArrowError,
    },
}

fn input_message(
    file: &std::path::Path,
    line: Option<u64>,
    column: Option<&str>,
    message: &str,
) -> String {
    let mut out = file.display().to_string();
    if let Some(line) = line {
        out.push_str(&format!(":{line}"));
    }
    if let Some(column) = column {
        out.push_str(&format!(": column `{column}`"));
    }
    out.push_str(": ");
    out.push_str(message);
    out
}

impl Error {
    /// A bad-input error.
    pub fn input(
        file: impl Into<PathBuf>,
        line: Option<u64>,
        column: Option<&str>,
        message: impl Into<String>,
    ) -> Self {
        Error::Input {
            file: file.into(),
            line,
            column: column.map(str::to_string),
            message: message.into(),
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

impl rhp_schemas::stage::UnitError for Error {
    fn is_bad_input(&self) -> bool {
        match self {
            Error::Input { .. } | Error::Usage(_) => true,
            Error::Store(e) => e.is_bad_input(),
            _ => false,
        }
    }
}
/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
