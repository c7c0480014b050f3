//! Seeded mutations of input files, the one home of the corruption logic of every fuzz driver
//! and of the seeded fuzz tests.
//!
//! Three levels, each a pure function of the random generator's state (so a case replays from
//! its seed):
//! - bytes ([`corrupt`], [`corrupt_binary`]): truncations, overwritten or inserted bytes,
//!   hostile tokens, wrong delimiters and encodings, zeroed or flipped blocks;
//! - structure ([`mutate_csv`], [`mutate_parquet_bytes`], [`mutate_h5_bytes`]): CSV fields, rows,
//!   headers, blank lines and line endings; Parquet footers, footer lengths and magic; HDF5
//!   superblocks and object headers;
//! - values ([`hostile_batch`]): a valid Parquet file whose columns hold hostile values (NaN,
//!   inf, extremes, nulls, empty or huge strings), lack a column, rename, retype or duplicate
//!   one, or hold no rows.
use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    GenericListArray, Int32Array, Int64Array, OffsetSizeTrait, RecordBatch, StringArray,
    UInt32Array,
};
use arrow::compute::{cast, concat_batches, take};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Hostile text tokens: huge and overflowing numbers, NaN and inf, an empty field, a malformed
/// number, a quote, whitespace, a negative zero, a non-ASCII digit.
pub const HOSTILE_TOKENS: [&str; 14] = [
    "1e308",
    "-1e309",
    "NaN",
    "inf",
    "-inf",
    "99999999999999999999",
    "",
    "1.2.3",
    "\"",
    " ",
    "-0",
    "\u{661}",
    "0x10",
    "9223372036854775808",
];

fn at(rng: &mut ChaCha8Rng, len: usize) -> usize {
    rng.random_range(0..len.max(1))
}

/// One seeded byte-level corruption of `bytes`: a truncation, random bytes overwritten, a
/// hostile token spliced in (huge numbers, NaN, inf, an empty field, a malformed number), every
/// comma turned into a semicolon (a wrong delimiter), the text re-encoded as UTF-16 (a wrong
/// encoding), the header line only, two lines swapped, or random bytes inserted.
pub fn corrupt(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    match rng.random_range(0..9) {
        0 => b.truncate(at(rng, b.len())),
        1 => {
            for _ in 0..rng.random_range(1..8) {
                let i = at(rng, b.len());
                if i < b.len() {
                    b[i] = rng.random();
                }
            }
        }
        2 | 3 => {
            let token = HOSTILE_TOKENS[rng.random_range(0..HOSTILE_TOKENS.len())].as_bytes();
            let i = at(rng, b.len()).min(b.len());
            let end = (i + rng.random_range(1..6)).min(b.len());
            b.splice(i..end, token.iter().copied());
        }
        4 => {
            b = b
                .iter()
                .map(|&c| if c == b',' { b';' } else { c })
                .collect()
        }
        5 => {
            let text = String::from_utf8_lossy(&b).into_owned();
            b = text.encode_utf16().flat_map(|u| u.to_le_bytes()).collect();
        }
        6 => {
            let first = b
                .iter()
                .position(|&c| c == b'\n')
                .map_or(b.len(), |p| p + 1);
            b.truncate(first);
        }
        7 => {
            let mut lines: Vec<&[u8]> = b.split(|&c| c == b'\n').collect();
            let (i, j) = (at(rng, lines.len()), at(rng, lines.len()));
            lines.swap(i, j);
            b = lines.join(&b'\n');
        }
        _ => {
            let extra: Vec<u8> = (0..rng.random_range(1..64)).map(|_| rng.random()).collect();
            let i = at(rng, b.len()).min(b.len());
            b.splice(i..i, extra);
        }
    }
    b
}

/// A binary-minded corruption: [`corrupt`] plus zeroed or flipped blocks, the file's magic
/// alone, an empty file and garbage appended.
pub fn corrupt_binary(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    if b.is_empty() {
        return b;
    }
    match rng.random_range(0..12) {
        0 => {
            let start = at(rng, b.len());
            let len = rng.random_range(1..256).min(b.len() - start);
            b[start..start + len].fill(0);
        }
        1 => {
            let i = at(rng, b.len());
            b[i] ^= 1 << rng.random_range(0..8);
        }
        2 => b.truncate(if b.starts_with(b"PAR1") { 4 } else { 8 }),
        3 => b.clear(),
        4 => b.extend((0..rng.random_range(1..512)).map(|_| rng.random::<u8>())),
        _ => b = corrupt(rng, &b),
    }
    b
}

/// A structure-aware mutation of a CSV file: a field of a data row replaced by a hostile token,
/// rows removed, duplicated or reordered, a field dropped or added, header names renamed,
/// swapped, dropped or duplicated, blank or whitespace-only lines (between records, at the end,
/// before the header), CRLF line endings, quoted fields, a byte-order mark, or (one case in
/// four) a byte-level [`corrupt`].
pub fn mutate_csv(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    if rng.random_range(0..4) == 0 {
        return corrupt(rng, bytes);
    }
    let text = String::from_utf8_lossy(bytes);
    let trailing_newline = text.ends_with('\n');
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if lines.is_empty() {
        return corrupt(rng, bytes);
    }
    let data_row = |rng: &mut ChaCha8Rng, n: usize| 1 + at(rng, n.saturating_sub(1));
    let n = lines.len();
    match rng.random_range(0..14) {
        0 | 1 => {
            // A hostile field in a data row.
            let r = data_row(rng, n).min(n - 1);
            let mut fields: Vec<String> = lines[r].split(',').map(str::to_string).collect();
            let f = at(rng, fields.len());
            fields[f] = HOSTILE_TOKENS[at(rng, HOSTILE_TOKENS.len())].to_string();
            lines[r] = fields.join(",");
        }
        2 => {
            // Rows removed (possibly all data rows).
            let from = data_row(rng, n).min(n);
            let to = (from + rng.random_range(1..n.max(2))).min(n);
            lines.drain(from..to);
        }
        3 => {
            // A row duplicated elsewhere.
            let r = at(rng, n);
            let copy = lines[r].clone();
            lines.insert(at(rng, n + 1).min(lines.len()), copy);
        }
        4 => {
            // A field dropped from, or added to, one row.
            let r = at(rng, n);
            let mut fields: Vec<&str> = lines[r].split(',').collect();
            if rng.random() && fields.len() > 1 {
                fields.remove(at(rng, fields.len()));
            } else {
                fields.insert(at(rng, fields.len() + 1).min(fields.len()), "0");
            }
            lines[r] = fields.join(",");
        }
        5 => {
            // Header: a column renamed, dropped, duplicated or two swapped.
            let mut names: Vec<String> = lines[0].split(',').map(str::to_string).collect();
            let i = at(rng, names.len());
            let j = at(rng, names.len());
            match rng.random_range(0..4) {
                0 => names[i] = format!("{}_", names[i]),
                1 if names.len() > 1 => {
                    names.remove(i);
                }
                2 => {
                    let copy = names[i].clone();
                    names.insert(j, copy);
                }
                _ => names.swap(i, j),
            }
            lines[0] = names.join(",");
        }
        6 | 7 => {
            // Blank or whitespace-only lines between records, at the end or before the header.
            let blank = ["", "", " ", "\t", ",,", "\r"][at(rng, 6)].to_string();
            for _ in 0..rng.random_range(1..4) {
                let where_ = match rng.random_range(0..3) {
                    0 => lines.len(),
                    1 => 0,
                    _ => at(rng, lines.len() + 1).min(lines.len()),
                };
                lines.insert(where_, blank.clone());
            }
        }
        8 => {
            // CRLF endings, with or without a final line ending, blank lines too.
            let mut out = lines.join("\r\n");
            if rng.random() {
                out.push_str("\r\n");
            }
            if rng.random() {
                out.push_str("\r\n\r\n");
            }
            return out.into_bytes();
        }
        9 => {
            // A quoted field, balanced or not.
            let r = at(rng, n);
            let mut fields: Vec<String> = lines[r].split(',').map(str::to_string).collect();
            let f = at(rng, fields.len());
            fields[f] = if rng.random() {
                format!("\"{}\"", fields[f])
            } else {
                format!("\"{}", fields[f])
            };
            lines[r] = fields.join(",");
        }
        10 => lines[0] = format!("\u{feff}{}", lines[0]),
        11 => {
            // Rows shuffled (order matters to readers that check frames are increasing).
            let (i, j) = (data_row(rng, n).min(n - 1), data_row(rng, n).min(n - 1));
            lines.swap(i, j);
        }
        12 => {
            // One very long field.
            let r = data_row(rng, n).min(n - 1);
            lines[r].push_str(&"9".repeat(rng.random_range(20..5000)));
        }
        _ => {
            // Numbers in another notation: exponent, leading +, trailing spaces.
            let r = data_row(rng, n).min(n - 1);
            let mut fields: Vec<String> = lines[r].split(',').map(str::to_string).collect();
            let f = at(rng, fields.len());
            fields[f] = match rng.random_range(0..3) {
                0 => format!("+{}", fields[f]),
                1 => format!("{} ", fields[f]),
                _ => format!("{}e0", fields[f]),
            };
            lines[r] = fields.join(",");
        }
    }
    let mut out = lines.join("\n");
    if trailing_newline {
        out.push('\n');
    }
    out.into_bytes()
}

/// A structure-aware mutation of Parquet bytes: the footer length (the 4 bytes before the
/// closing `PAR1`) set to 0, a huge value or off by a few; bytes flipped inside the footer
/// (the Thrift file metadata) or inside the column chunks; the closing magic removed; the file
/// cut inside the footer; or (one case in three) a [`corrupt_binary`].
pub fn mutate_parquet_bytes(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let n = b.len();
    if n < 12 || rng.random_range(0..3) == 0 {
        return corrupt_binary(rng, &b);
    }
    let footer_len = u32::from_le_bytes([b[n - 8], b[n - 7], b[n - 6], b[n - 5]]) as usize;
    let footer_start = n.saturating_sub(8 + footer_len).clamp(4, n - 9);
    match rng.random_range(0..6) {
        0 => {
            let len: u32 = match rng.random_range(0..4) {
                0 => 0,
                1 => u32::MAX,
                2 => (footer_len as u32).wrapping_add(rng.random_range(1..16)),
                _ => (footer_len as u32).saturating_sub(rng.random_range(1..16)),
            };
            b[n - 8..n - 4].copy_from_slice(&len.to_le_bytes());
        }
        1 | 2 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(footer_start..n - 8);
                b[i] = match rng.random_range(0..3) {
                    0 => rng.random(),
                    1 => b[i] ^ (1 << rng.random_range(0..8)),
                    _ => 0xff,
                };
            }
        }
        3 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(4..footer_start.max(5));
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        4 => b.truncate(n - 4),
        _ => b.truncate(rng.random_range(footer_start..n)),
    }
    b
}

/// A structure-aware mutation of HDF5 bytes: bytes flipped in the superblock (offsets and
/// sizes of the root group and the end of file), in the object headers and B-trees near the
/// start, or in the data near the end; the file cut after its superblock; or (one case in three)
/// a [`corrupt_binary`].
pub fn mutate_h5_bytes(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let n = b.len();
    if n < 256 || rng.random_range(0..3) == 0 {
        return corrupt_binary(rng, &b);
    }
    let region = match rng.random_range(0..4) {
        0 => 8..96.min(n),
        1 => 96..4096.min(n),
        2 => n / 2..n,
        _ => {
            b.truncate(rng.random_range(96..n.min(4096)));
            return b;
        }
    };
    for _ in 0..rng.random_range(1..5) {
        let i = rng.random_range(region.clone());
        b[i] = match rng.random_range(0..3) {
            0 => rng.random(),
            1 => b[i] ^ (1 << rng.random_range(0..8)),
            _ => 0xff,
        };
    }
    b
}

/// A hostile value for a float column: NaN, infinities, huge, negative zero, subnormal,
/// negative or large.
pub fn hostile_f64(rng: &mut ChaCha8Rng) -> f64 {
    [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        1e308,
        f64::MAX,
        -1e300,
        -0.0,
        f64::MIN_POSITIVE / 4.0,
        -1.0,
        1e9,
    ][at(rng, 10)]
}

/// A hostile value for an integer column: the extremes, -1, 0, or just past i32.
pub fn hostile_i64(rng: &mut ChaCha8Rng) -> i64 {
    [i64::MAX, i64::MIN, -1, 0, 1 << 62, i64::from(i32::MAX) + 1][at(rng, 6)]
}

/// `array` with a hostile value at one random position (recursing into list values), or `None`
/// when its type has no such value here.
fn with_hostile_value(rng: &mut ChaCha8Rng, array: &ArrayRef) -> Option<ArrayRef> {
    let len = array.len();
    if len == 0 {
        return None;
    }
    let i = at(rng, len);
    let a = array.as_any();
    let out: ArrayRef = match array.data_type() {
        DataType::Float64 => {
            let mut v: Vec<Option<f64>> = a.downcast_ref::<Float64Array>()?.iter().collect();
            v[i] = Some(hostile_f64(rng));
            Arc::new(Float64Array::from(v))
        }
        DataType::Float32 => {
            let mut v: Vec<Option<f32>> = a.downcast_ref::<Float32Array>()?.iter().collect();
            v[i] = Some(hostile_f64(rng) as f32);
            Arc::new(Float32Array::from(v))
        }
        DataType::Int64 => {
            let mut v: Vec<Option<i64>> = a.downcast_ref::<Int64Array>()?.iter().collect();
            v[i] = Some(hostile_i64(rng));
            Arc::new(Int64Array::from(v))
        }
        DataType::Int32 => {
            let mut v: Vec<Option<i32>> = a.downcast_ref::<Int32Array>()?.iter().collect();
            v[i] = Some([i32::MAX, i32::MIN, -1, 0][at(rng, 4)]);
            Arc::new(Int32Array::from(v))
        }
        DataType::Boolean => {
            let mut v: Vec<Option<bool>> = a.downcast_ref::<BooleanArray>()?.iter().collect();
            v[i] = v[i].map(|b| !b);
            Arc::new(BooleanArray::from(v))
        }
        DataType::Utf8 => {
            let s = a.downcast_ref::<StringArray>()?;
            let mut v: Vec<Option<String>> = s.iter().map(|x| x.map(str::to_string)).collect();
            v[i] = Some(match rng.random_range(0..5) {
                0 => String::new(),
                1 => "x".repeat(rng.random_range(100..10_000)),
                2 => "\u{0}\u{feff}é".to_string(),
                3 => "other".to_string(),
                // Another row's value (a different recording, split or dataset).
                _ => v[at(rng, len)].clone().unwrap_or_default(),
            });
            Arc::new(StringArray::from(v))
        }
        DataType::FixedSizeList(field, size) => {
            let l = a.downcast_ref::<FixedSizeListArray>()?;
            let values = with_hostile_value(rng, l.values())?;
            Arc::new(
                FixedSizeListArray::try_new(field.clone(), *size, values, l.nulls().cloned())
                    .ok()?,
            )
        }
        DataType::List(_) => list_with_hostile_value::<i32>(rng, array)?,
        DataType::LargeList(_) => list_with_hostile_value::<i64>(rng, array)?,
        _ => return None,
    };
    Some(out)
}

/// A list array (offsets of type `O`) with one hostile value among its elements, its offsets
/// and nulls as they were.
fn list_with_hostile_value<O: OffsetSizeTrait>(
    rng: &mut ChaCha8Rng,
    array: &ArrayRef,
) -> Option<ArrayRef> {
    let l = array.as_any().downcast_ref::<GenericListArray<O>>()?;
    let (DataType::List(field) | DataType::LargeList(field)) = array.data_type() else {
        return None;
    };
    let values = with_hostile_value(rng, l.values())?;
    let list = GenericListArray::<O>::try_new(
        field.clone(),
        l.offsets().clone(),
        values,
        l.nulls().cloned(),
    );
    Some(Arc::new(list.ok()?))
}

/// `array` with one random position set to null (its field is made nullable).
fn with_null(rng: &mut ChaCha8Rng, array: &ArrayRef) -> Option<ArrayRef> {
    let len = array.len();
    if len == 0 {
        return None;
    }
    let i = at(rng, len);
    let mut valid: Vec<bool> = (0..len).map(|k| array.is_valid(k)).collect();
    valid[i] = false;
    let data = array
        .to_data()
        .into_builder()
        .nulls(Some(arrow::buffer::NullBuffer::from(valid)))
        .build()
        .ok()?;
    Some(arrow::array::make_array(data))
}

/// The type a column is retyped to (a writer that did not keep the documented type).
fn other_type(t: &DataType) -> Option<DataType> {
    Some(match t {
        DataType::Float64 => DataType::Float32,
        DataType::Float32 => DataType::Float64,
        DataType::Int64 => DataType::Int32,
        DataType::Int32 => DataType::Int64,
        DataType::Utf8 => DataType::LargeUtf8,
        DataType::Boolean => DataType::Int32,
        _ => DataType::Utf8,
    })
}

/// A valid batch built from `batch` holding something hostile: a value (NaN, inf, extremes,
/// an empty or huge string, a flipped flag) at one random row of one random column, several such
/// values, a null, a column dropped, renamed, duplicated, retyped or moved, no rows, one row,
/// or the rows duplicated or reversed. `what` says which.
pub fn hostile_batch(rng: &mut ChaCha8Rng, batch: &RecordBatch) -> (RecordBatch, String) {
    let schema = batch.schema();
    let ncols = batch.num_columns();
    let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
    let k = at(rng, ncols);
    let name = fields.get(k).map(|f| f.name().clone()).unwrap_or_default();
    let what;
    match rng.random_range(0..12) {
        0..=3 => {
            let times = if rng.random_range(0..4) == 0 { 8 } else { 1 };
            for _ in 0..times {
                if let Some(c) = with_hostile_value(rng, &columns[k]) {
                    columns[k] = c;
                }
            }
            what = format!("hostile value(s) in `{name}`");
        }
        4 => {
            if let Some(c) = with_null(rng, &columns[k]) {
                columns[k] = c;
                fields[k] = fields[k].clone().with_nullable(true);
            }
            what = format!("a null in `{name}`");
        }
        5 => {
            fields.remove(k);
            columns.remove(k);
            what = format!("column `{name}` dropped");
        }
        6 => {
            fields[k] = fields[k].clone().with_name(format!("{name}_renamed"));
            what = format!("column `{name}` renamed");
        }
        7 => {
            match other_type(fields[k].data_type())
                .and_then(|t| cast(&columns[k], &t).ok().map(|c| (t, c)))
            {
                Some((t, c)) => {
                    fields[k] = fields[k]
                        .clone()
                        .with_data_type(t.clone())
                        .with_nullable(true);
                    columns[k] = c;
                    what = format!("column `{name}` retyped to {t}");
                }
                None => what = "unchanged (no other type)".to_string(),
            }
        }
        8 => {
            let j = at(rng, ncols);
            fields.swap(k, j);
            columns.swap(k, j);
            what = format!("columns {k} and {j} swapped");
        }
        9 => {
            let rows = batch.num_rows();
            let keep = if rng.random() { 0 } else { 1.min(rows) };
            columns = columns.iter().map(|c| c.slice(0, keep)).collect();
            what = format!("{keep} rows");
        }
        10 => {
            let rows = batch.num_rows() as u32;
            let order: UInt32Array = if rng.random() {
                (0..rows).rev().collect()
            } else {
                (0..rows).chain(0..rows).collect()
            };
            columns = columns
                .iter()
                .map(|c| take(c, &order, None).unwrap_or_else(|_| c.clone()))
                .collect();
            what = "rows reversed or duplicated".to_string();
        }
        _ => {
            fields.push(fields[k].clone());
            columns.push(columns[k].clone());
            what = format!("column `{name}` duplicated");
        }
    }
    let new_schema = Arc::new(Schema::new_with_metadata(fields, schema.metadata().clone()));
    match RecordBatch::try_new(new_schema, columns) {
        Ok(b) => (b, what),
        Err(_) => (
            batch.clone(),
            format!("unchanged ({what} not representable)"),
        ),
    }
}

/// Writes `batch` as a Parquet file in memory with the key-value metadata `kv` (the schema tag
/// and configuration a stage wrote), `row_group_rows` rows per row group.
pub fn parquet_bytes(
    batch: &RecordBatch,
    kv: Option<Vec<KeyValue>>,
    row_group_rows: usize,
) -> Result<Vec<u8>, String> {
    let props = WriterProperties::builder()
        .set_key_value_metadata(kv)
        .set_max_row_group_row_count(Some(row_group_rows.max(1)))
        .build();
    let mut out = Vec::new();
    let mut w =
        ArrowWriter::try_new(&mut out, batch.schema(), Some(props)).map_err(|e| e.to_string())?;
    w.write(batch).map_err(|e| e.to_string())?;
    w.close().map_err(|e| e.to_string())?;
    Ok(out)
}

/// A Parquet file read back into one batch and its key-value metadata (for [`hostile_batch`]).
pub fn read_parquet(bytes: &[u8]) -> Result<(RecordBatch, Option<Vec<KeyValue>>), String> {
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
        bytes::Bytes::copy_from_slice(bytes),
    )
    .map_err(|e| e.to_string())?;
    let kv = b.metadata().file_metadata().key_value_metadata().cloned();
    let schema = b.schema().clone();
    let batches = b
        .build()
        .map_err(|e| e.to_string())?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let batch = concat_batches(&schema, &batches).map_err(|e| e.to_string())?;
    Ok((batch, kv))
}

/// A mutation of a Parquet file at any of the three levels: one case in two a valid file with
/// hostile content ([`hostile_batch`]), else its bytes ([`mutate_parquet_bytes`]). `what` says
/// which.
pub fn mutate_parquet(
    rng: &mut ChaCha8Rng,
    bytes: &[u8],
    parsed: &(RecordBatch, Option<Vec<KeyValue>>),
) -> (Vec<u8>, String) {
    if rng.random() {
        let (batch, what) = hostile_batch(rng, &parsed.0);
        let rows = [1, 7, 64, 1 << 20][at(rng, 4)];
        match parquet_bytes(&batch, parsed.1.clone(), rows) {
            Ok(b) => return (b, what),
            Err(e) => return (bytes.to_vec(), format!("unchanged (cannot write: {e})")),
        }
    }
    (mutate_parquet_bytes(rng, bytes), "corrupted bytes".into())
}

/// A structure-aware mutation of a JSON file: one value (a leaf, an object or an array)
/// replaced by a hostile one (null, a negative or huge number, NaN's spelling, a string, an
/// empty or long array, an object), a key removed or renamed, or (one case in four) a
/// byte-level [`corrupt`]. Text that is not JSON gets [`corrupt`].
pub fn mutate_json(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let parsed = serde_json::from_slice::<serde_json::Value>(bytes);
    let Ok(mut value) = parsed else {
        return corrupt(rng, bytes);
    };
    if rng.random_range(0..4) == 0 {
        return corrupt(rng, bytes);
    }
    // Every node's path, then one of them changed.
    fn paths(v: &serde_json::Value, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        out.push(prefix.clone());
        match v {
            serde_json::Value::Object(m) => {
                for (k, child) in m {
                    prefix.push(k.clone());
                    paths(child, prefix, out);
                    prefix.pop();
                }
            }
            serde_json::Value::Array(a) => {
                for (i, child) in a.iter().enumerate().take(64) {
                    prefix.push(i.to_string());
                    paths(child, prefix, out);
                    prefix.pop();
                }
            }
            _ => {}
        }
    }
    let mut all = Vec::new();
    paths(&value, &mut Vec::new(), &mut all);
    let path = all[at(rng, all.len())].clone();
    let pointer: String = path.iter().map(|p| format!("/{p}")).collect();
    let choice = rng.random_range(0..10);
    if choice >= 8 && !path.is_empty() {
        // A key removed or renamed.
        let parent: String = path[..path.len() - 1]
            .iter()
            .map(|p| format!("/{p}"))
            .collect();
        let key = &path[path.len() - 1];
        if let Some(serde_json::Value::Object(m)) = value.pointer_mut(&parent)
            && let Some(v) = m.remove(key)
            && choice == 9
        {
            m.insert(format!("{key}_"), v);
        }
    } else if let Some(slot) = value.pointer_mut(&pointer) {
        *slot = match choice {
            0 => serde_json::Value::Null,
            1 => serde_json::json!(-1),
            2 => serde_json::json!(1e308),
            3 => serde_json::json!(u64::MAX),
            4 => serde_json::json!("NaN"),
            5 => serde_json::json!([]),
            6 => serde_json::Value::Array(vec![serde_json::json!(0.5); 1000]),
            _ => serde_json::json!({}),
        };
    }
    serde_json::to_vec_pretty(&value).unwrap_or_else(|_| bytes.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn batch() -> RecordBatch {
        let schema = Arc::new(Schema::new(vec![
            Field::new("x", DataType::Float64, false),
            Field::new("id", DataType::Int64, false),
            Field::new("s", DataType::Utf8, false),
        ]));
        RecordBatch::try_new(
            schema,
            vec![
                Arc::new(Float64Array::from(vec![1.0, 2.0, 3.0])),
                Arc::new(Int64Array::from(vec![1, 2, 3])),
                Arc::new(StringArray::from(vec!["a", "b", "c"])),
            ],
        )
        .unwrap()
    }

    #[test]
    fn mutations_are_reproducible_from_the_seed() {
        let csv = b"a,b,c\n1,2,3\n4,5,6\n".to_vec();
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..50)
                .map(|_| mutate_csv(&mut rng, &csv))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
        // Most mutations change the file.
        let changed = run(7).iter().filter(|m| **m != csv).count();
        assert!(changed > 40, "{changed} of 50 changed");
    }

    #[test]
    fn hostile_batches_are_valid_and_parquet_round_trips() {
        let b = batch();
        let bytes = parquet_bytes(&b, None, 2).unwrap();
        let (back, _) = read_parquet(&bytes).unwrap();
        assert_eq!(back, b);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut differ = 0;
        for _ in 0..200 {
            let (h, what) = hostile_batch(&mut rng, &b);
            // Every hostile batch can be written: the fuzz drivers' valid files.
            parquet_bytes(&h, None, 2).unwrap_or_else(|e| panic!("{what}: {e}"));
            differ += usize::from(h != b);
        }
        assert!(differ > 150, "{differ} of 200 differ");
    }

    /// The list arms of `with_hostile_value`, both offset widths: the offsets and nulls stay,
    /// and one element at most changes (bit for bit: the hostile value may be NaN).
    #[test]
    fn a_list_gets_one_hostile_element_and_keeps_its_offsets() {
        use arrow::array::{GenericListArray, OffsetSizeTrait};
        fn check<O: OffsetSizeTrait>() {
            let list =
                GenericListArray::<O>::from_iter_primitive::<arrow::datatypes::Float64Type, _, _>(
                    vec![
                        Some(vec![Some(1.0), Some(2.0)]),
                        Some(vec![Some(3.0)]),
                        Some(vec![Some(4.0), Some(5.0), Some(6.0)]),
                    ],
                );
            let before: ArrayRef = Arc::new(list.clone());
            let bits = |a: &ArrayRef| -> Vec<u64> {
                let l = a.as_any().downcast_ref::<GenericListArray<O>>().unwrap();
                let v = l.values().as_any().downcast_ref::<Float64Array>().unwrap();
                v.values().iter().map(|x| x.to_bits()).collect()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(4);
            let mut changed = 0;
            for _ in 0..50 {
                let after = with_hostile_value(&mut rng, &before).unwrap();
                assert_eq!(after.data_type(), before.data_type());
                let l = after
                    .as_any()
                    .downcast_ref::<GenericListArray<O>>()
                    .unwrap();
                assert_eq!(l.offsets(), list.offsets());
                let differ = bits(&after)
                    .iter()
                    .zip(bits(&before))
                    .filter(|(a, b)| **a != *b)
                    .count();
                assert!(differ <= 1, "{differ} elements changed");
                changed += differ;
            }
            assert!(changed > 30, "{changed} of 50 changed an element");
        }
        check::<i32>();
        check::<i64>();
    }

    #[test]
    fn parquet_byte_mutations_change_the_footer() {
        let bytes = parquet_bytes(&batch(), None, 2).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let unreadable = (0..100)
            .filter(|_| read_parquet(&mutate_parquet_bytes(&mut rng, &bytes)).is_err())
            .count();
        assert!(unreadable > 50, "{unreadable} of 100 unreadable");
    }
}
