//! The evaluation stage (`rhp-eval`): predictions, per-window metrics and the paper's tables for
//! a trained run and the kinematic baselines, evaluated by the same code on the same windows,
//! and the plots.
//!
//! `store/eval/<run>/<split>/` holds `predictions.parquet` (one row per window, method and
//! mode), `metrics.parquet` (one row per window and method), `summary.parquet` (one row per
//! method, dataset, group, convention and horizon) and `plots/` (SVG and PNG); `rhp-eval seeds`
//! writes `seed_summary` (the spread over seeds of several runs) where it is told, and
//! `rhp-eval report` one HTML page of several runs (`store/reports/<name>.html`, [`report`]).
//! The artifacts' schemas are `rhp_schemas::evaluation`.
pub mod commands;
pub mod plots;
pub mod report;
pub mod seeds;
pub mod stage;
pub mod tables;

use arrow::array::{Array, RecordBatch};

/// Column `name` of `batch` as the array type `T` (the error names the column and its type).
pub(crate) fn column<'a, T: Array + 'static>(
    batch: &'a RecordBatch,
    name: &str,
) -> std::result::Result<&'a T, String> {
    let c = batch
        .column_by_name(name)
        .ok_or_else(|| format!("no column `{name}`"))?;
    c.as_any().downcast_ref::<T>().ok_or_else(|| {
        format!(
            "column `{name}` is {}, not the documented type",
            c.data_type()
        )
    })
}
