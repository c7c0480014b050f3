//! Strict CSV reading: the literal header is checked, polars parses under an explicit schema
//! (no type inference), and on any failure a line-by-line scan names the line and column.
use crate::{Error, Result};
use polars::prelude::*;
use std::fs::File;
use std::io::{BufRead, BufReader};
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

/// Reads `path` under `spec`: checks the header, parses with polars, and rejects nulls and
/// non-finite numbers. Errors name the file, the line and the column.
pub fn read_csv(path: &Path, spec: &CsvSpec) -> Result<DataFrame> {
    check_header(path, spec)?;
    let options = CsvReadOptions::default()
        .with_has_header(true)
        .with_schema(Some(Arc::new(spec.schema())))
        .with_raise_if_empty(true)
        .with_rechunk(true);
    let frame = options
        .try_into_reader_with_file_path(Some(path.to_path_buf()))
        .and_then(|r| r.finish());
    let frame = match frame {
        Ok(f) => f,
        Err(e) => {
            return Err(diagnose(path, spec)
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
            return Err(diagnose(path, spec).unwrap_or_else(|| {
                Error::input(
                    path,
                    None,
                    Some(name),
                    format!("empty or invalid field; expected {}", kind.describe()),
                )
            }));
        }
    }
    Ok(frame)
}

fn check_header(path: &Path, spec: &CsvSpec) -> Result<()> {
    let file = File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::input(path, None, None, "file is missing"),
        _ => Error::io(path, e),
    })?;
    let mut first = Vec::new();
    BufReader::new(file)
        .take_line(&mut first)
        .map_err(|e| Error::io(path, e))?;
    if first.is_empty() {
        return Err(Error::input(
            path,
            None,
            None,
            "file is empty (expected a header line)",
        ));
    }
    let text = String::from_utf8_lossy(&first);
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
                    Some(1),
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
                    Some(1),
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
            Some(1),
            Some(found[spec.columns.len()]),
            format!(
                "unexpected extra header column (header must be `{}`)",
                spec.header()
            ),
        ));
    }
    Ok(())
}

trait TakeLine {
    fn take_line(self, buf: &mut Vec<u8>) -> std::io::Result<usize>;
}

impl<R: BufRead> TakeLine for R {
    fn take_line(mut self, buf: &mut Vec<u8>) -> std::io::Result<usize> {
        self.read_until(b'\n', buf)
    }
}

/// Scans the file line by line for the first field that does not fit `spec`.
fn diagnose(path: &Path, spec: &CsvSpec) -> Option<Error> {
    let file = File::open(path).ok()?;
    let reader = BufReader::new(file);
    for (index, line) in reader.split(b'\n').enumerate() {
        let line_no = index as u64 + 1;
        let Ok(raw) = line else {
            return Some(Error::input(path, Some(line_no), None, "cannot read line"));
        };
        if index == 0 {
            continue;
        }
        let Ok(text) = std::str::from_utf8(&raw) else {
            return Some(Error::input(
                path,
                Some(line_no),
                None,
                "line is not valid UTF-8",
            ));
        };
        let text = text.trim_end_matches('\r');
        if text.is_empty() {
            continue;
        }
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
