//! Valid `windows` files with chosen ego futures, for tests and the benchmark (`bench/cluster`):
//! every column of the `windows` schema is filled (keys, split, zero tensors, empty neighbour
//! slots), the ego future is the caller's.
use crate::{Error, Result};
use arrow::array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, Field, SchemaRef};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rhp_schemas::enums::Split;
use rhp_schemas::features::{FUTURE_STEPS, WINDOW_HZ, windows_schema};
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use std::path::Path;
use std::sync::Arc;

/// Values of one ego future: [25, 4] (x, y, vx, vy) row-major.
pub const FUTURE_LEN: usize = FUTURE_STEPS * 4;

/// One window to write: its split and its ego future ([`FUTURE_LEN`] values).
#[derive(Debug, Clone, PartialEq)]
pub struct SynthWindow {
    /// Split of the window.
    pub split: Split,
    /// Ego future [25, 4] (x, y, vx, vy), row-major.
    pub future: Vec<f32>,
}

/// Writes `windows` as a windows file with `neighbours` slots (the recording name is the file
/// stem) in row groups of `row_group_rows`; `schema` overrides the schema (tests of a wrong
/// version). Returns the rows written.
pub fn write_windows_file(
    path: &Path,
    windows: &[SynthWindow],
    neighbours: usize,
    row_group_rows: usize,
    schema: Option<SchemaRef>,
) -> Result<u64> {
    let schema = schema.unwrap_or_else(|| windows_schema(neighbours));
    let recording = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("00")
        .to_string();
    let mut batches = Vec::new();
    for (c, chunk) in windows.chunks(row_group_rows.max(1)).enumerate() {
        let first = (c * row_group_rows.max(1)) as i64;
        let rows = chunk.len();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        for field in schema.fields() {
            let col: ArrayRef = match (field.name().as_str(), field.data_type()) {
                ("dataset", _) => Arc::new(StringArray::from(vec!["highD"; rows])),
                ("recording", _) => Arc::new(StringArray::from(vec![recording.as_str(); rows])),
                ("split", _) => Arc::new(StringArray::from_iter_values(
                    chunk.iter().map(|w| w.split.as_str()),
                )),
                ("scenario", _) => Arc::new(StringArray::from(vec!["unlabelled"; rows])),
                ("ego_id" | "t0_frame", _) => Arc::new(Int64Array::from_iter_values(
                    (0..rows as i64).map(|i| first + i + 1),
                )),
                ("t0_s", _) => Arc::new(Float64Array::from_iter_values(
                    (0..rows).map(|i| (first as f64 + i as f64) / WINDOW_HZ),
                )),
                ("road", _) => Arc::new(Int32Array::from(vec![1; rows])),
                ("ego_future", DataType::FixedSizeList(item, len)) => {
                    let mut values = Vec::with_capacity(rows * *len as usize);
                    for w in chunk {
                        if w.future.len() != *len as usize {
                            return Err(Error::Input(format!(
                                "a synthetic future has {} values, expected {len}",
                                w.future.len()
                            )));
                        }
                        values.extend_from_slice(&w.future);
                    }
                    fsl(item, *len, Arc::new(Float32Array::from(values)))?
                }
                (_, DataType::Utf8) => Arc::new(StringArray::from(vec![""; rows])),
                (_, DataType::Int64) => Arc::new(Int64Array::from(vec![0; rows])),
                (_, DataType::Int32) => Arc::new(Int32Array::from(vec![0; rows])),
                (_, DataType::Float64) => Arc::new(Float64Array::from(vec![0.0; rows])),
                (_, DataType::Boolean) => Arc::new(BooleanArray::from(vec![false; rows])),
                (_, DataType::FixedSizeList(item, len)) => {
                    let n = rows * *len as usize;
                    let values: ArrayRef = match item.data_type() {
                        DataType::Int64 => Arc::new(Int64Array::from(vec![-1; n])),
                        _ => Arc::new(Float32Array::from(vec![0.0; n])),
                    };
                    fsl(item, *len, values)?
                }
                (name, t) => {
                    return Err(Error::Input(format!(
                        "synthetic windows: no filler for column `{name}` ({t})"
                    )));
                }
            };
            columns.push(col);
        }
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|source| Error::arrow(path.display().to_string(), source))?;
        batches.push(batch);
    }
    let options = WriteOptions {
        row_group_rows: row_group_rows.max(1),
        ..WriteOptions::default()
    };
    Ok(write_batches(path, &schema, &batches, &options)?)
}

fn fsl(item: &Arc<Field>, len: i32, values: ArrayRef) -> Result<ArrayRef> {
    FixedSizeListArray::try_new(item.clone(), len, values, None)
        .map(|a| Arc::new(a) as ArrayRef)
        .map_err(|source| Error::arrow("synthetic windows".into(), source))
}

/// A constant-acceleration ego future with a smooth lateral move: speed `v0` (m/s) along x,
/// acceleration `ax` (m/s^2), lateral offset `dy` (m) reached with a cosine profile over the 5 s.
pub fn future_from(v0: f64, ax: f64, dy: f64) -> Vec<f32> {
    let mut out = Vec::with_capacity(FUTURE_LEN);
    let horizon = FUTURE_STEPS as f64 / WINDOW_HZ;
    for s in 1..=FUTURE_STEPS {
        let t = s as f64 / WINDOW_HZ;
        let phase = std::f64::consts::PI * t / horizon;
        let y = dy * 0.5 * (1.0 - phase.cos());
        let vy = dy * 0.5 * phase.sin() * std::f64::consts::PI / horizon;
        let vx = (v0 + ax * t).max(0.0);
        let x = v0 * t + 0.5 * ax * t * t;
        out.extend([x as f32, y as f32, vx as f32, vy as f32]);
    }
    out
}

/// `rows` plausible highway ego futures (speeds 15..40 m/s, accelerations N(0, 0.6) m/s^2,
/// 15 % lane changes of +-3.5 m, small noise), 70 % train, 10 % val, 20 % test, from `seed`.
pub fn highway_windows(rows: usize, seed: u64) -> Vec<SynthWindow> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..rows)
        .map(|_| {
            let v0 = 15.0 + 25.0 * rng.random::<f64>();
            let ax = 0.6 * normal(&mut rng);
            let u: f64 = rng.random();
            let dy = if u < 0.075 {
                3.5
            } else if u < 0.15 {
                -3.5
            } else {
                0.3 * normal(&mut rng)
            };
            let mut future = future_from(v0, ax, dy);
            for v in future.iter_mut() {
                *v += (0.05 * normal(&mut rng)) as f32;
            }
            let s: f64 = rng.random();
            let split = if s < 0.7 {
                Split::Train
            } else if s < 0.8 {
                Split::Val
            } else {
                Split::Test
            };
            SynthWindow { split, future }
        })
        .collect()
}

/// A standard normal variate (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn future_from_is_consistent_kinematics() {
        let f = future_from(30.0, 1.0, 3.5);
        // Step 25 (t = 5 s): x = 30 * 5 + 0.5 * 25 = 162.5, y = 3.5, vx = 35, vy = 0.
        let last = &f[24 * 4..];
        assert!((last[0] - 162.5).abs() < 1e-4 && (last[1] - 3.5).abs() < 1e-5);
        assert!((last[2] - 35.0).abs() < 1e-5 && last[3].abs() < 1e-5);
    }
}
