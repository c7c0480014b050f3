//! Generated `windows` and `intentions` files of the model's shapes (from the generated
//! batches of [`rhp_model::synthetic`]), for tests and the loader benchmark.
use crate::error::{Error, Result};
use arrow::array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, Field};
use burn::prelude::*;
use rhp_model::synthetic::{batch, host, intentions};
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZONS};
use rhp_schemas::features::{STEP_FEATURES, windows_schema};
use rhp_schemas::intentions::intentions_schema;
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use std::path::Path;
use std::sync::Arc;

/// A non-null fixed-size-list column of `len` f32 values per row.
fn f32_list(values: Vec<f32>, len: usize) -> ArrayRef {
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    Arc::new(FixedSizeListArray::new(
        item,
        len as i32,
        Arc::new(Float32Array::from(values)),
        None,
    ))
}

/// Writes a `windows` file of `rows` generated windows ([`rhp_model::synthetic::batch`] with `n` neighbour slots and
/// seed `seed`), `row_group_rows` per row group; the splits cycle train x7, val x2, test, and
/// the columns the model does not read hold fixed values; the file's `rhp.config` records the
/// default risk parameters. For tests and the loader benchmark.
pub fn write_windows(
    path: &Path,
    rows: usize,
    n: usize,
    seed: u64,
    row_group_rows: usize,
) -> Result<()> {
    let params = rhp_schemas::risk::RiskParams::default();
    write_windows_with_params(path, rows, n, seed, row_group_rows, &params)
}

/// [`write_windows`] with the risk parameters `params` recorded in the file's `rhp.config` (what
/// `rhp-features --risk-params` records, and `rhp-train --risk-init windows` starts from).
pub fn write_windows_with_params(
    path: &Path,
    rows: usize,
    n: usize,
    seed: u64,
    row_group_rows: usize,
    params: &rhp_schemas::risk::RiskParams,
) -> Result<()> {
    let batch = windows_batch(rows, n, seed)?;
    let opts = WriteOptions {
        row_group_rows,
        config_json: serde_json::json!({ "stage": "windows", "params": params }).to_string(),
        ..WriteOptions::default()
    };
    write_batches(path, &batch.schema(), &[batch], &opts)?;
    Ok(())
}

/// The record batch [`write_windows`] writes: `rows` generated windows with `n` neighbour
/// slots, every column of the `windows` schema.
pub fn windows_batch(rows: usize, n: usize, seed: u64) -> Result<RecordBatch> {
    let f = STEP_FEATURES.len();
    let b = batch(rows, n, f, seed, &Device::flex());
    let a = n + 1;
    let hist = host(b.hist)?;
    let per = HISTORY_STEPS * f;
    let (mut ego_hist, mut nbr_hist) = (Vec::new(), Vec::new());
    for r in 0..rows {
        ego_hist.extend_from_slice(&hist[r * a * per..r * a * per + per]);
        nbr_hist.extend_from_slice(&hist[r * a * per + per..(r + 1) * a * per]);
    }
    // The neighbours' rows of an agent-major [rows, A, size] tensor.
    let neighbours_of = |v: &[f32], size: usize| -> Vec<f32> {
        (0..rows)
            .flat_map(|r| v[(r * a + 1) * size..(r + 1) * a * size].iter().copied())
            .collect()
    };
    let nbr_mask = neighbours_of(&host(b.hist_valid.float())?, HISTORY_STEPS);
    let nbr_ends = neighbours_of(&host(b.endpoints)?, HORIZONS * 4);
    let nbr_ends_mask = neighbours_of(&host(b.endpoints_valid.float())?, HORIZONS);
    let ego_future = host(b.ego_future)?;
    let schema = windows_schema(n);
    let split = |r: usize| match r % 10 {
        7 | 8 => "val",
        9 => "test",
        _ => "train",
    };
    let mut cols: Vec<ArrayRef> = Vec::new();
    for field in schema.fields() {
        let name = field.name().as_str();
        let col: ArrayRef = match name {
            "dataset" => Arc::new(StringArray::from_iter_values((0..rows).map(|_| "highD"))),
            "recording" => Arc::new(StringArray::from_iter_values((0..rows).map(|_| "01"))),
            "split" => Arc::new(StringArray::from_iter_values((0..rows).map(split))),
            "scenario" => Arc::new(StringArray::from_iter_values(
                (0..rows).map(|_| "unlabelled"),
            )),
            "ego_hist" => f32_list(std::mem::take(&mut ego_hist), HISTORY_STEPS * f),
            "nbr_hist" => f32_list(std::mem::take(&mut nbr_hist), n * HISTORY_STEPS * f),
            "nbr_hist_mask" => f32_list(nbr_mask.clone(), n * HISTORY_STEPS),
            "ego_future" => f32_list(ego_future.clone(), FUTURE_STEPS * 4),
            "nbr_endpoints" => f32_list(nbr_ends.clone(), n * HORIZONS * 4),
            "nbr_endpoints_mask" => f32_list(nbr_ends_mask.clone(), n * HORIZONS),
            "classes" | "lane_ids" => f32_list(vec![0.0; rows * a], a),
            "lengths" => f32_list(vec![4.5; rows * a], a),
            "widths" => f32_list(vec![1.9; rows * a], a),
            "nbr_ids" => {
                let item = Arc::new(Field::new("item", DataType::Int64, false));
                Arc::new(FixedSizeListArray::new(
                    item,
                    n as i32,
                    Arc::new(Int64Array::from(vec![-1; rows * n])),
                    None,
                ))
            }
            _ => match field.data_type() {
                DataType::Int64 => {
                    Arc::new(Int64Array::from_iter_values((0..rows).map(|r| r as i64)))
                }
                DataType::Int32 => Arc::new(Int32Array::from(vec![0; rows])),
                DataType::Float64 => Arc::new(Float64Array::from(vec![0.0; rows])),
                DataType::Boolean => Arc::new(BooleanArray::from(vec![false; rows])),
                t => {
                    return Err(Error::Internal(format!(
                        "windows column `{name}`: no generated values for type {t}"
                    )));
                }
            },
        };
        cols.push(col);
    }
    RecordBatch::try_new(schema, cols).map_err(|e| Error::Internal(e.to_string()))
}

/// Writes an `intentions` file of `j` generated intentions ([`intentions`] with seed 5), as
/// `rhp-cluster` would, for tests.
pub fn write_intentions(path: &Path, j: usize) -> Result<()> {
    let v = host(intentions(j, 5, &Device::flex()))?;
    let schema = intentions_schema();
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(Int32Array::from_iter_values(0..j as i32)),
            Arc::new(Int64Array::from(vec![1; j])),
            Arc::new(Float64Array::from(vec![1.0 / j as f64; j])),
            Arc::new(Float64Array::from(vec![0.0; j])),
            f32_list(v, 20),
            f32_list(vec![0.0; j * 50], 50),
        ],
    )
    .map_err(|e| Error::Internal(e.to_string()))?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| Error::io(dir.to_path_buf(), source))?;
    }
    // The clustering result as rhp-cluster records it, for these `j` rows.
    let meta = serde_json::json!({
        "config": {},
        "result": {"k": j, "seed": 0, "inertia_m2": 0.0, "sample_size": j, "windows_seen": j,
                   "iterations": 1, "best_init": 0, "windows_hash": ""}
    });
    let opts = WriteOptions {
        config_json: meta.to_string(),
        ..WriteOptions::default()
    };
    write_batches(path, &schema, &[batch], &opts)?;
    Ok(())
}
