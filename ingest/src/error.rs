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
    /// The store layer (manifest, Parquet writes, locks).
    #[error(transparent)]
    Store(#[from] rhp_schemas::Error),
}

rhp_schemas::store_error_constructors!(Error);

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
}

impl rhp_schemas::runtime::stage::UnitError for Error {
    fn is_bad_input(&self) -> bool {
        match self {
            Error::Input { .. } => true,
            Error::Store(e) => e.is_bad_input(),
        }
    }
}
/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
