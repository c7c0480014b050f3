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

    /// The polars schema the file is parsed under (every column's type fixed, no inference).
    pub fn schema(&self) -> Schema {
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
    /// The file line of each data row.
    lines: DataLines,
}

/// Where the data rows of a file sit, from one pass over its bytes ([`scan_lines`]).
#[derive(Debug, Clone, PartialEq, Eq)]
enum DataLines {
    /// No blank line among the records: row `r` is on line `first + r`.
    Consecutive {
        /// The 1-based line of the first data row.
        first: u64,
        /// Number of data rows.
        count: usize,
    },
    /// Blank lines among the records: the 1-based line of each row.
    Listed(Vec<u64>),
}

impl DataLines {
    fn line(&self, row: usize) -> u64 {
        match self {
            Self::Consecutive { first, .. } => first + row as u64,
            Self::Listed(lines) => lines[row],
        }
    }

    fn len(&self) -> usize {
        match self {
            Self::Consecutive { count, .. } => *count,
            Self::Listed(lines) => lines.len(),
        }
    }
}

/// What one pass over a file's lines finds (the line ends found with `memchr`, the whole of
/// the per-byte work of a well-formed file besides polars' parse).
#[derive(Debug, Clone, PartialEq, Eq)]
struct LineScan {
    /// The 1-based line of the header (the first line that is not blank).
    header: Option<u64>,
    /// The data rows' lines (the lines after the header that are not blank).
    data: DataLines,
    /// Whether any line is blank, before the header included.
    any_blank: bool,
}

/// Scans the lines of `bytes` (as [`numbered_lines`] numbers them) once.
fn scan_lines(bytes: &[u8]) -> LineScan {
    let mut scan = LineScan {
        header: None,
        data: DataLines::Consecutive { first: 0, count: 0 },
        any_blank: false,
    };
    for (no, line) in numbered_lines(bytes) {
        let blank = is_blank(line);
        scan.any_blank |= blank;
        match (&mut scan.data, scan.header, blank) {
            (_, None, true) => {}
            (_, None, false) => {
                scan.header = Some(no);
                scan.data = DataLines::Consecutive {
                    first: no + 1,
                    count: 0,
                };
            }
            (DataLines::Consecutive { first, count }, Some(_), true) => {
                scan.data = DataLines::Listed((*first..*first + *count as u64).collect());
            }
            (DataLines::Consecutive { count, .. }, Some(_), false) => *count += 1,
            (DataLines::Listed(_), Some(_), true) => {}
            (DataLines::Listed(lines), Some(_), false) => lines.push(no),
        }
    }
    scan
}

impl Csv {
    /// The 1-based file line of data row `row` (0-based, in file order).
    pub fn line(&self, row: usize) -> u64 {
        self.lines.line(row)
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
    let scan = scan_lines(&bytes);
    check_header(path, &bytes, spec)?;
    // A quote opening a numeric field can panic polars' CSV parser (a lone `"` in polars-io
    // 0.55.2, found by the highD fuzz driver); highD files quote nothing, so a file with a quote
    // is checked line by line first and a quoted number is refused with its line.
    if memchr::memchr(b'"', &bytes).is_some()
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
        .into_reader_with_file_handle(Cursor::new(without_blank_lines(&bytes, scan.any_blank)))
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
    let lines = scan.data;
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

/// Whether a line (without its `\n`) is blank: empty, or only the `\r` of a CRLF ending.
fn is_blank(line: &[u8]) -> bool {
    line.is_empty() || line == b"\r"
}

/// The lines of `bytes` with their 1-based numbers, each without its `\n` (line ends found
/// with `memchr`, many bytes at a time).
fn numbered_lines(bytes: &[u8]) -> impl Iterator<Item = (u64, &[u8])> {
    let body = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    let ends = memchr::memchr_iter(b'\n', body).chain(std::iter::once(body.len()));
    let mut start = 0;
    ends.enumerate()
        .map(move |(i, end)| {
            let line = &body[start..end];
            start = end + 1;
            (i as u64 + 1, line)
        })
        .filter(move |_| !bytes.is_empty())
}

/// `bytes` without its blank lines; borrowed (no copy) when it has none (`any_blank`, from
/// [`scan_lines`]).
fn without_blank_lines(bytes: &[u8], any_blank: bool) -> Cow<'_, [u8]> {
    if !any_blank {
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
    fn one_scan_finds_the_header_the_rows_and_the_blank_lines() {
        // Against a plain split of the text on `\n` (the last `\n` ending the last line).
        for text in [
            "",
            "\n",
            "\n\r\n",
            "h\n",
            "h\na\nb",
            "h\na\nb\n",
            "\r\nh\r\na\r\n\r\nb\n\nc\n",
            "h\na\n\n",
            "h\na\n\r",
            "\n\nh\n\na",
        ] {
            let body = text.strip_suffix('\n').unwrap_or(text);
            let lines: Vec<(u64, &str)> = if text.is_empty() {
                Vec::new()
            } else {
                body.split('\n').zip(1..).map(|(l, n)| (n, l)).collect()
            };
            let blank = |l: &str| l.is_empty() || l == "\r";
            let header = lines.iter().find(|(_, l)| !blank(l)).map(|(n, _)| *n);
            let rows: Vec<u64> = lines
                .iter()
                .filter(|(n, l)| header.is_some_and(|h| *n > h) && !blank(l))
                .map(|(n, _)| *n)
                .collect();
            let scan = scan_lines(text.as_bytes());
            assert_eq!(scan.header, header, "{text:?}");
            assert_eq!(
                scan.any_blank,
                lines.iter().any(|(_, l)| blank(l)),
                "{text:?}"
            );
            assert_eq!(scan.data.len(), rows.len(), "{text:?}");
            let got: Vec<u64> = (0..rows.len()).map(|r| scan.data.line(r)).collect();
            assert_eq!(got, rows, "{text:?}");
            // Consecutive exactly when no blank line follows the header.
            let blank_after_header = lines
                .iter()
                .any(|(n, l)| header.is_some_and(|h| *n > h) && blank(l));
            assert_eq!(
                matches!(scan.data, DataLines::Listed(_)),
                blank_after_header,
                "{text:?}"
            );
        }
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
