//! Strict CSV reading: the literal header is checked, polars parses under an explicit schema
//! (no type inference), and on any failure a line-by-line scan names the line and column.
//!
//! Blank lines are skipped wherever they are, as pandas' `read_csv` skips them
//! (`skip_blank_lines=True`, its default) and other highD readers accept them: before the
//! header, between records and at the end, with LF or CRLF endings. A blank line is one with
//! nothing on it (`\n`, or `\r\n`). A line holding only spaces or only commas is not blank: it
//! is a record with the wrong number of fields or empty fields, and is refused with its line
//! number, as is every other malformed line. Line numbers in errors are the file's own
//! (1-based, blank lines counted), in the checks made while parsing and in those made after it
//! on the parsed rows alike: [`Csv::line`] gives each data row's file line.
use crate::{Error, Result};
use polars::prelude::*;
use std::borrow::Cow;
use std::io::Cursor;
use std::path::Path;
use std::sync::Arc;

/// The type of a CSV column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A signed integer (i64).
    Int,
    /// A finite floating-point number (f64).
    Float,
    /// Free text (non-empty).
    Text,
}

impl Kind {
    fn dtype(self) -> DataType {
        match self {
            Kind::Int => DataType::Int64,
            Kind::Float => DataType::Float64,
            Kind::Text => DataType::String,
        }
    }

    fn describe(self) -> &'static str {
        match self {
            Kind::Int => "an integer",
            Kind::Float => "a finite number",
            Kind::Text => "a non-empty text",
        }
    }

    fn accepts(self, field: &str) -> bool {
        match self {
            Kind::Int => field.parse::<i64>().is_ok(),
            Kind::Float => field.parse::<f64>().is_ok_and(f64::is_finite),
            Kind::Text => !field.is_empty(),
        }
    }
}

/// The expected layout of one CSV file: its column names in order and their kinds.
#[derive(Debug, Clone, Copy)]
pub struct CsvSpec {
    /// Column names, in the file's order.
    pub columns: &'static [(&'static str, Kind)],
}

impl CsvSpec {
    /// The literal header line.
    pub fn header(&self) -> String {
        self.columns
            .iter()
            .map(|c| c.0)
            .collect::<Vec<_>>()
            .join(",")
    }

    fn schema(&self) -> Schema {
        Schema::from_iter(
            self.columns
                .iter()
                .map(|(name, kind)| Field::new((*name).into(), kind.dtype())),
        )
    }
}

/// A CSV file parsed under its [`CsvSpec`]: the rows as a polars frame, and the file line of
/// each row (blank lines skipped by the parse are counted, so a check made after parsing names
/// the line `sed -n Np` shows).
#[derive(Debug, Clone)]
pub struct Csv {
    /// The data rows, in file order.
    pub frame: DataFrame,
    /// The 1-based file line of each data row.
    lines: Vec<u64>,
}

impl Csv {
    /// The 1-based file line of data row `row` (0-based, in file order).
    pub fn line(&self, row: usize) -> u64 {
        self.lines[row]
    }

    /// Number of data rows.
    pub fn rows(&self) -> usize {
        self.lines.len()
    }
}

/// Reads `path` under `spec`: checks the header, skips blank lines (see the module docs),
/// parses with polars, and rejects nulls and non-finite numbers. Errors name the file, the line
/// and the column.
pub fn read_csv(path: &Path, spec: &CsvSpec) -> Result<Csv> {
    let bytes = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::input(path, None, None, "file is missing"),
        _ => Error::io(path, e),
    })?;
    check_header(path, &bytes, spec)?;
    // A quote opening a numeric field can panic polars' CSV parser (a lone `"` in polars-io
    // 0.55.2, found by the highD fuzz driver); highD files quote nothing, so a file with a quote
    // is checked line by line first and a quoted number is refused with its line.
    if bytes.contains(&b'"')
        && let Some(e) = diagnose(path, &bytes, spec)
    {
        return Err(e);
    }
    let options = CsvReadOptions::default()
        .with_has_header(true)
        .with_schema(Some(Arc::new(spec.schema())))
        .with_raise_if_empty(true)
        .with_rechunk(true);
    let frame = options
        .into_reader_with_file_handle(Cursor::new(without_blank_lines(&bytes)))
        .finish();
    let frame = match frame {
        Ok(f) => f,
        Err(e) => {
            return Err(diagnose(path, &bytes, spec)
                .unwrap_or_else(|| Error::input(path, None, None, format!("cannot parse: {e}"))));
        }
    };
    for (name, kind) in spec.columns {
        let column = frame
            .column(name)
            .map_err(|e| Error::input(path, None, Some(name), e.to_string()))?;
        let bad_float = *kind == Kind::Float
            && column
                .f64()
                .is_ok_and(|c| c.into_no_null_iter().any(|v| !v.is_finite()));
        if column.null_count() > 0 || bad_float {
            return Err(diagnose(path, &bytes, spec).unwrap_or_else(|| {
                Error::input(
                    path,
                    None,
                    Some(name),
                    format!("empty or invalid field; expected {}", kind.describe()),
                )
            }));
        }
    }
    let lines = data_lines(&bytes);
    if lines.len() != frame.height() {
        // Only a quoted field holding a line break parses into fewer rows than lines (highD
        // files quote nothing).
        return Err(Error::input(
            path,
            None,
            None,
            format!(
                "{} data rows parsed from {} data lines: a quoted field spans lines (highD files quote nothing)",
                frame.height(),
                lines.len()
            ),
        ));
    }
    Ok(Csv { frame, lines })
}

/// The 1-based file lines of the data rows: the lines after the header that are not blank.
fn data_lines(bytes: &[u8]) -> Vec<u64> {
    let Some((header_no, _)) = header_line(bytes) else {
        return Vec::new();
    };
    numbered_lines(bytes)
        .skip(header_no as usize)
        .filter(|(_, l)| !is_blank(l))
        .map(|(n, _)| n)
        .collect()
}

/// Whether a line (without its `\n`) is blank: empty, or only the `\r` of a CRLF ending.
fn is_blank(line: &[u8]) -> bool {
    line.is_empty() || line == b"\r"
}

/// The lines of `bytes` with their 1-based numbers, each without its `\n`.
fn numbered_lines(bytes: &[u8]) -> impl Iterator<Item = (u64, &[u8])> {
    let body = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    body.split(|&b| b == b'\n')
        .enumerate()
        .map(|(i, l)| (i as u64 + 1, l))
        .filter(move |_| !bytes.is_empty())
}

/// `bytes` without its blank lines; borrowed (no copy) when it has none.
fn without_blank_lines(bytes: &[u8]) -> Cow<'_, [u8]> {
    let has_blank = bytes.starts_with(b"\n")
        || bytes.starts_with(b"\r\n")
        || bytes.windows(2).any(|w| w == b"\n\n")
        || bytes.windows(3).any(|w| w == b"\n\r\n");
    if !has_blank {
        return Cow::Borrowed(bytes);
    }
    let mut out = Vec::with_capacity(bytes.len());
    for line in bytes.split_inclusive(|&b| b == b'\n') {
        if !is_blank(line.strip_suffix(b"\n").unwrap_or(line)) {
            out.extend_from_slice(line);
        }
    }
    Cow::Owned(out)
}

/// The header: the first line that is not blank, with its line number.
fn header_line(bytes: &[u8]) -> Option<(u64, &[u8])> {
    numbered_lines(bytes).find(|(_, l)| !is_blank(l))
}

fn check_header(path: &Path, bytes: &[u8], spec: &CsvSpec) -> Result<()> {
    let Some((header_no, first)) = header_line(bytes) else {
        return Err(Error::input(
            path,
            None,
            None,
            "file is empty (expected a header line)",
        ));
    };
    let text = String::from_utf8_lossy(first);
    let line = text
        .trim_start_matches('\u{feff}')
        .trim_end_matches(['\n', '\r']);
    let found: Vec<&str> = line.split(',').collect();
    for (i, (name, _)) in spec.columns.iter().enumerate() {
        match found.get(i) {
            Some(f) if f == name => {}
            Some(f) => {
                return Err(Error::input(
                    path,
                    Some(header_no),
                    Some(name),
                    format!(
                        "header field {} is `{f}`, expected `{name}` (header must be `{}`)",
                        i + 1,
                        spec.header()
                    ),
                ));
            }
            None => {
                return Err(Error::input(
                    path,
                    Some(header_no),
                    Some(name),
                    format!(
                        "header lacks column {} `{name}` (header must be `{}`)",
                        i + 1,
                        spec.header()
                    ),
                ));
            }
        }
    }
    if found.len() > spec.columns.len() {
        return Err(Error::input(
            path,
            Some(header_no),
            Some(found[spec.columns.len()]),
            format!(
                "unexpected extra header column (header must be `{}`)",
                spec.header()
            ),
        ));
    }
    Ok(())
}

/// Scans the lines after the header for the first one that does not fit `spec` (blank lines
/// are skipped, as the parse skipped them).
fn diagnose(path: &Path, bytes: &[u8], spec: &CsvSpec) -> Option<Error> {
    let (header_no, _) = header_line(bytes)?;
    for (line_no, raw) in numbered_lines(bytes).skip(header_no as usize) {
        if is_blank(raw) {
            continue;
        }
        let Ok(text) = std::str::from_utf8(raw) else {
            return Some(Error::input(
                path,
                Some(line_no),
                None,
                "line is not valid UTF-8",
            ));
        };
        let text = text.strip_suffix('\r').unwrap_or(text);
        let fields: Vec<&str> = text.split(',').collect();
        if fields.len() != spec.columns.len() {
            return Some(Error::input(
                path,
                Some(line_no),
                None,
                format!("{} fields, expected {}", fields.len(), spec.columns.len()),
            ));
        }
        for ((name, kind), field) in spec.columns.iter().zip(&fields) {
            if !kind.accepts(field) {
                return Some(Error::input(
                    path,
                    Some(line_no),
                    Some(name),
                    format!("`{field}` is not {}", kind.describe()),
                ));
            }
        }
    }
    None
}

/// The values of an integer column (the frame was checked for nulls).
pub fn ints(frame: &DataFrame, name: &str, path: &Path) -> Result<Vec<i64>> {
    frame
        .column(name)
        .and_then(|c| c.i64().map(|c| c.into_no_null_iter().collect()))
        .map_err(|e| Error::input(path, None, Some(name), e.to_string()))
}

/// The values of a float column (the frame was checked for nulls).
pub fn floats(frame: &DataFrame, name: &str, path: &Path) -> Result<Vec<f64>> {
    frame
        .column(name)
        .and_then(|c| {
            c.f64().map(|c| match c.cont_slice() {
                Ok(s) => s.to_vec(),
                Err(_) => c.into_no_null_iter().collect(),
            })
        })
        .map_err(|e| Error::input(path, None, Some(name), e.to_string()))
}

/// The values of a text column (the frame was checked for nulls).
pub fn texts(frame: &DataFrame, name: &str, path: &Path) -> Result<Vec<String>> {
    frame
        .column(name)
        .and_then(|c| {
            c.str().map(|c| {
                c.iter()
                    .map(|v| v.unwrap_or_default().to_string())
                    .collect()
            })
        })
        .map_err(|e| Error::input(path, None, Some(name), e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: CsvSpec = CsvSpec {
        columns: &[
            ("frame", Kind::Int),
            ("x", Kind::Float),
            ("class", Kind::Text),
        ],
    };

    fn read(text: &str) -> Result<DataFrame> {
        read_lines(text).map(|c| c.frame)
    }

    fn read_lines(text: &str) -> Result<Csv> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        std::fs::write(&p, text).unwrap();
        read_csv(&p, &SPEC)
    }

    #[test]
    fn rows_know_their_file_lines_after_blank_lines_boms_and_crlf() {
        let text = "\r\n\u{feff}frame,x,class\r\n1,2.5,Car\r\n\r\n\n2,3.5,Car\n3,4.5,Car";
        let csv = read_lines(text).unwrap();
        // The lines, counted independently: every line holding `,Car`.
        let want: Vec<u64> = text
            .split('\n')
            .enumerate()
            .filter(|(_, l)| l.contains(",Car"))
            .map(|(i, _)| i as u64 + 1)
            .collect();
        assert_eq!(want, [3, 6, 7]);
        assert_eq!(csv.rows(), 3);
        assert_eq!((0..3).map(|r| csv.line(r)).collect::<Vec<_>>(), want);
        // Without blank lines, row r is line r + 2.
        let csv = read_lines("frame,x,class\n1,2.5,Car\n2,3.5,Car\n").unwrap();
        assert_eq!((csv.line(0), csv.line(1)), (2, 3));
    }

    #[test]
    fn quotes_in_numeric_fields_are_errors_with_the_line_not_panics() {
        // A regression of the highD fuzz driver: a lone `"` in a numeric field panicked polars
        // (`slice index starts at 1 but ends at 0`).
        for (text, at) in [
            (
                "frame,x,class\n1,2.5,Car\n\",3.5,Car\n",
                "t.csv:3: column `frame`",
            ),
            ("frame,x,class\n1,\",Car\n", "t.csv:2: column `x`"),
            ("frame,x,class\n1,\"2.5\",Car\n", "t.csv:2: column `x`"),
        ] {
            let e = read(text).unwrap_err().to_string();
            assert!(e.contains(at), "{text:?}: {e}");
        }
        // A quoted text field is read as polars reads it.
        let f = read("frame,x,class\n1,2.5,\"Car\"\n").unwrap();
        assert_eq!(
            f.column("class").unwrap().str().unwrap().get(0),
            Some("Car")
        );
    }
}
