//! One raw SHRP2 table (an `Ego_birdseye*` / `Surrounding_birdseye*` file or the metadata CSV)
//! as named columns, whichever format it came in: a pandas fixed-format `.h5` store (see
//! [`super::h5`]), a `.csv` export or a `.parquet` export. Typed access checks the column's
//! presence and dtype and names the file, the row (CSV: the 1-based line) and the column.
//!
//! The CSV and Parquet readers are here; [`Frame::read`], which picks the reader from the
//! extension, is in `super::read`, above this module and the HDF5 one, which builds its frames
//! from the types here.
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// The format of a raw table file, from its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// pandas HDF store in the fixed format (`.h5`).
    H5,
    /// Comma-separated text with a header line (`.csv`).
    Csv,
    /// Parquet (`.parquet`).
    Parquet,
}

impl Format {
    /// Extensions in the order of preference when several exports of one table exist.
    pub const ALL: [(Format, &'static str); 3] = [
        (Format::H5, "h5"),
        (Format::Parquet, "parquet"),
        (Format::Csv, "csv"),
    ];

    /// The format of `path` from its extension.
    pub fn of(path: &Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?;
        Format::ALL.iter().find(|(_, e)| *e == ext).map(|(f, _)| *f)
    }
}

/// The values of one column.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// Floating point (float32 or float64 in the file).
    F64(Vec<f64>),
    /// Integers of any width.
    I64(Vec<i64>),
    /// Booleans.
    Bool(Vec<bool>),
    /// Text (CSV fields, string columns).
    Text(Vec<String>),
    /// A dtype this reader does not decode (e.g. a pandas object block); an error if used.
    Other(usize),
}

impl Values {
    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Values::F64(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::Bool(v) => v.len(),
            Values::Text(v) => v.len(),
            Values::Other(n) => *n,
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One named column.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// Column name.
    pub name: String,
    /// The dtype as the file has it (`float64`, `int64`, `bool`, `string`, `text` for CSV, ...).
    pub dtype: String,
    /// The values.
    pub values: Values,
    /// The first row holding a null (Parquet), if any.
    pub first_null: Option<usize>,
}

/// A table: named columns of equal length.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The file it was read from.
    pub file: PathBuf,
    /// Its format.
    pub format: Format,
    /// The columns in file order.
    pub columns: Vec<Column>,
    /// Number of rows.
    pub rows: usize,
    /// CSV: the 1-based line of each row in the file (blank lines, which are skipped, make it
    /// differ from row + 2); empty for the other formats.
    pub csv_lines: Vec<u64>,
}

impl Frame {
    /// The position of row `row` (0-based) as the error's line: the 1-based line for CSV (the
    /// header is line 1), the 1-based row otherwise.
    pub fn line(&self, row: usize) -> u64 {
        match self.format {
            Format::Csv => self.csv_lines.get(row).copied().unwrap_or(row as u64 + 2),
            _ => row as u64 + 1,
        }
    }

    /// An input error at `row` of `column`.
    pub fn error(
        &self,
        row: Option<usize>,
        column: Option<&str>,
        message: impl Into<String>,
    ) -> Error {
        Error::input(&self.file, row.map(|r| self.line(r)), column, message)
    }

    /// The table as one Arrow batch (float, integer, boolean and text columns, none nullable):
    /// what a `DataFrame.to_parquet` export of it holds.
    pub fn to_batch(&self) -> Result<arrow::array::RecordBatch> {
        use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, StringArray};
        use arrow::datatypes::{DataType, Field, Schema};
        use std::sync::Arc;
        let mut fields = Vec::with_capacity(self.columns.len());
        let mut arrays: Vec<ArrayRef> = Vec::with_capacity(self.columns.len());
        for c in &self.columns {
            let (dtype, array): (DataType, ArrayRef) = match &c.values {
                Values::F64(v) => (DataType::Float64, Arc::new(Float64Array::from(v.clone()))),
                Values::I64(v) => (DataType::Int64, Arc::new(Int64Array::from(v.clone()))),
                Values::Bool(v) => (DataType::Boolean, Arc::new(BooleanArray::from(v.clone()))),
                Values::Text(v) => (DataType::Utf8, Arc::new(StringArray::from(v.clone()))),
                Values::Other(_) => {
                    return Err(self.error(
                        None,
                        Some(&c.name),
                        format!("dtype `{}` has no Arrow export here", c.dtype),
                    ));
                }
            };
            fields.push(Field::new(&c.name, dtype, false));
            arrays.push(array);
        }
        arrow::array::RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
            .map_err(|source| Error::arrow(self.file.display().to_string(), source))
    }

    /// Whether the table has a column `name`.
    pub fn has(&self, name: &str) -> bool {
        self.columns.iter().any(|c| c.name == name)
    }

    /// The column `name`, or an error naming it and the file.
    pub fn column(&self, name: &str) -> Result<&Column> {
        self.columns.iter().find(|c| c.name == name).ok_or_else(|| {
            let have: Vec<&str> = self.columns.iter().map(|c| c.name.as_str()).collect();
            self.error(
                None,
                Some(name),
                format!("missing column (the file has: {})", have.join(", ")),
            )
        })
    }

    fn no_nulls(&self, c: &Column) -> Result<()> {
        match c.first_null {
            Some(row) => Err(self.error(Some(row), Some(&c.name), "null value")),
            None => Ok(()),
        }
    }

    /// Column `name` as finite floats; integer columns are converted.
    pub fn f64s(&self, name: &str) -> Result<Vec<f64>> {
        let c = self.column(name)?;
        self.no_nulls(c)?;
        let out: Vec<f64> = match &c.values {
            Values::F64(v) => v.clone(),
            Values::I64(v) => v.iter().map(|&x| x as f64).collect(),
            Values::Text(v) => v
                .iter()
                .enumerate()
                .map(|(row, s)| {
                    s.trim().parse::<f64>().map_err(|_| {
                        self.error(Some(row), Some(name), format!("`{s}` is not a number"))
                    })
                })
                .collect::<Result<_>>()?,
            Values::Bool(_) | Values::Other(_) => {
                return Err(self.error(
                    None,
                    Some(name),
                    format!("dtype is {}, expected a number", c.dtype),
                ));
            }
        };
        if let Some(row) = out.iter().position(|x| !x.is_finite()) {
            return Err(self.error(
                Some(row),
                Some(name),
                format!("{} is not a finite number", out[row]),
            ));
        }
        Ok(out)
    }

    /// Column `name` as integers; float columns must hold integral values, booleans are 0/1.
    pub fn i64s(&self, name: &str) -> Result<Vec<i64>> {
        let c = self.column(name)?;
        self.no_nulls(c)?;
        let integral = |row: usize, x: f64| -> Result<i64> {
            if x.is_finite() && x.fract() == 0.0 && x.abs() < 9.0e15 {
                Ok(x as i64)
            } else {
                Err(self.error(Some(row), Some(name), format!("{x} is not an integer")))
            }
        };
        match &c.values {
            Values::I64(v) => Ok(v.clone()),
            Values::Bool(v) => Ok(v.iter().map(|&b| i64::from(b)).collect()),
            Values::F64(v) => v
                .iter()
                .enumerate()
                .map(|(row, &x)| integral(row, x))
                .collect(),
            Values::Text(v) => v
                .iter()
                .enumerate()
                .map(|(row, s)| {
                    let s = s.trim();
                    match s.parse::<i64>() {
                        Ok(x) => Ok(x),
                        Err(_) => match s.parse::<f64>() {
                            Ok(x) => integral(row, x),
                            Err(_) => Err(self.error(
                                Some(row),
                                Some(name),
                                format!("`{s}` is not an integer"),
                            )),
                        },
                    }
                })
                .collect(),
            Values::Other(_) => Err(self.error(
                None,
                Some(name),
                format!("dtype is {}, expected an integer", c.dtype),
            )),
        }
    }

    /// Column `name` as text (numbers are formatted).
    pub fn texts(&self, name: &str) -> Result<Vec<String>> {
        let c = self.column(name)?;
        self.no_nulls(c)?;
        Ok(match &c.values {
            Values::Text(v) => v.clone(),
            Values::I64(v) => v.iter().map(|x| x.to_string()).collect(),
            Values::F64(v) => v.iter().map(|x| x.to_string()).collect(),
            Values::Bool(v) => v.iter().map(|x| x.to_string()).collect(),
            Values::Other(_) => {
                return Err(self.error(
                    None,
                    Some(name),
                    format!("dtype is {}, expected text", c.dtype),
                ));
            }
        })
    }
}

/// Splits one CSV line into fields; double quotes group a field (`""` inside is a quote).
fn split_csv_line(line: &str) -> Vec<String> {
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            '"' => quoted = !quoted,
            ',' if !quoted => fields.push(std::mem::take(&mut field)),
            other => field.push(other),
        }
    }
    fields.push(field);
    fields
}

/// Reads a CSV file with a header line; every field stays text until typed access parses it
/// (so errors name the line).
pub fn read_csv(path: &Path) -> Result<Frame> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8(bytes)
        .map_err(|e| Error::input(path, None, None, format!("not UTF-8 text ({e})")))?;
    let mut lines = text.lines().enumerate();
    let header = loop {
        match lines.next() {
            Some((_, l)) if l.trim().is_empty() => continue,
            Some((_, l)) => break l,
            None => {
                return Err(Error::input(
                    path,
                    None,
                    None,
                    "empty file (no header line)",
                ));
            }
        }
    };
    let names = split_csv_line(header.trim_start_matches('\u{feff}'));
    let mut cols: Vec<Vec<String>> = vec![Vec::new(); names.len()];
    let mut csv_lines = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        csv_lines.push(i as u64 + 1);
        let fields = split_csv_line(line);
        if fields.len() != names.len() {
            return Err(Error::input(
                path,
                Some(i as u64 + 1),
                None,
                format!("{} fields, the header has {}", fields.len(), names.len()),
            ));
        }
        for (c, f) in cols.iter_mut().zip(fields) {
            c.push(f);
        }
    }
    let rows = cols.first().map_or(0, Vec::len);
    let columns = names
        .into_iter()
        .zip(cols)
        .map(|(name, v)| Column {
            name: name.trim().to_string(),
            dtype: "text".into(),
            values: Values::Text(v),
            first_null: None,
        })
        .collect();
    Ok(Frame {
        file: path.to_path_buf(),
        format: Format::Csv,
        columns,
        rows,
        csv_lines,
    })
}

/// Reads a Parquet export (any writer: pandas / pyarrow / polars); a panic of the Parquet
/// decoder on corrupt pages is an error naming the file.
pub fn read_parquet(path: &Path) -> Result<Frame> {
    rhp_schemas::runtime::parquet_io::guard_decode(path, || read_parquet_unguarded(path))
}

fn read_parquet_unguarded(path: &Path) -> Result<Frame> {
    use arrow::array::{Array, AsArray};
    use arrow::datatypes::{DataType, Float64Type, Int64Type};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let bad = |m: String| Error::input(path, None, None, m);
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| bad(format!("not a readable Parquet file ({e})")))?;
    let schema = builder.schema().clone();
    let reader = builder
        .build()
        .map_err(|e| bad(format!("not a readable Parquet file ({e})")))?;
    let mut columns: Vec<Column> = schema
        .fields()
        .iter()
        .map(|f| {
            let (dtype, values) = match f.data_type() {
                DataType::Float16 | DataType::Float32 | DataType::Float64 => (
                    format!("{}", f.data_type()).to_lowercase(),
                    Values::F64(Vec::new()),
                ),
                t if t.is_integer() => (format!("{t}").to_lowercase(), Values::I64(Vec::new())),
                DataType::Boolean => ("bool".into(), Values::Bool(Vec::new())),
                DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View => {
                    ("string".into(), Values::Text(Vec::new()))
                }
                other => (format!("{other}"), Values::Other(0)),
            };
            Column {
                name: f.name().clone(),
                dtype,
                values,
                first_null: None,
            }
        })
        .collect();
    let mut rows = 0usize;
    for batch in reader {
        let batch = batch.map_err(|e| bad(format!("corrupt Parquet data ({e})")))?;
        for (c, array) in columns.iter_mut().zip(batch.columns()) {
            if c.first_null.is_none() && array.null_count() > 0 {
                c.first_null = (0..array.len())
                    .find(|&i| array.is_null(i))
                    .map(|i| rows + i);
            }
            let cast = |to: &DataType| {
                arrow::compute::cast(array, to).map_err(|e| {
                    Error::input(path, None, Some(&c.name), format!("cannot convert ({e})"))
                })
            };
            match &mut c.values {
                Values::F64(v) => v.extend(
                    cast(&DataType::Float64)?
                        .as_primitive::<Float64Type>()
                        .values()
                        .iter(),
                ),
                Values::I64(v) => v.extend(
                    cast(&DataType::Int64)?
                        .as_primitive::<Int64Type>()
                        .values()
                        .iter(),
                ),
                Values::Bool(v) => {
                    let a = array.as_boolean();
                    v.extend((0..a.len()).map(|i| a.value(i)));
                }
                Values::Text(v) => {
                    let a = cast(&DataType::Utf8)?;
                    let a = a.as_string::<i32>();
                    v.extend((0..a.len()).map(|i| a.value(i).to_string()));
                }
                Values::Other(n) => *n += array.len(),
            }
        }
        rows += batch.num_rows();
    }
    Ok(Frame {
        file: path.to_path_buf(),
        format: Format::Parquet,
        columns,
        rows,
        csv_lines: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_lines_split_with_quotes() {
        assert_eq!(
            split_csv_line("1,\"a,b\",\"x\"\"y\","),
            vec!["1", "a,b", "x\"y", ""]
        );
    }

    #[test]
    fn line_numbers_count_the_skipped_blank_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        std::fs::write(&p, "\na,b\r\n1,2.5\r\n\r\n  \n3,x\n\n").unwrap();
        let f = read_csv(&p).unwrap();
        assert_eq!(f.rows, 2);
        let e = f.f64s("b").unwrap_err().to_string();
        assert!(e.contains("t.csv:6: column `b`"), "{e}");
    }

    #[test]
    fn typed_access_names_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        std::fs::write(&p, "a,b\n1,2.5\n3,x\n").unwrap();
        let f = read_csv(&p).unwrap();
        assert_eq!(f.rows, 2);
        assert_eq!(f.i64s("a").unwrap(), vec![1, 3]);
        let e = f.f64s("b").unwrap_err().to_string();
        assert!(
            e.ends_with("t.csv:3: column `b`: `x` is not a number"),
            "{e}"
        );
        let e = f.f64s("c").unwrap_err().to_string();
        assert!(
            e.contains("column `c`: missing column (the file has: a, b)"),
            "{e}"
        );
        std::fs::write(&p, "a,b\n1.5,2\n").unwrap();
        let e = read_csv(&p).unwrap().i64s("a").unwrap_err().to_string();
        assert!(e.contains(":2: column `a`: 1.5 is not an integer"), "{e}");
    }
}
