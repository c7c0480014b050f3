//! The commands of `rhp-eval` beside the evaluation itself ([`crate::eval::stage::run`]): draw
//! one window ([`plot_window`]) and put the tables of several runs side by side ([`compare`],
//! the ablation table); `seeds` is [`crate::eval::seeds::seeds`].
use crate::error::{Error, Result};
use crate::eval::column;
use crate::eval::plots::{self, Figure, WindowPlot};
use crate::eval::stage::{SummaryRow, WindowParts, eval_dir, read_run_summary, window_parts};
use crate::kinematic::Baseline;
use crate::metrics::window_metrics;
use arrow::array::{
    AsArray, FixedSizeListArray, Float64Array, Int32Array, Int64Array, StringArray,
};
use arrow::datatypes::Float32Type;
use std::path::{Path, PathBuf};

/// Options of `rhp-eval plot`.
#[derive(Debug, Clone)]
pub struct PlotOptions {
    /// The store folder.
    pub store: PathBuf,
    /// Run name.
    pub run: String,
    /// Split whose evaluation holds the window.
    pub split: String,
    /// The window: `dataset/recording/ego_id/t0_frame` (as in `metrics.parquet`).
    pub window: String,
}

/// Options of `rhp-eval compare`.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// The store folder.
    pub store: PathBuf,
    /// Evaluated runs (their baselines are shown once, from the first run).
    pub runs: Vec<String>,
    /// Split.
    pub split: String,
}

/// The summary rows of several runs: each run's own model rows, and the baselines once.
pub fn compare(args: &CompareOptions) -> Result<Vec<SummaryRow>> {
    let mut rows: Vec<SummaryRow> = Vec::new();
    // `--runs "a, b"` names a and b.
    let runs: Vec<&str> = args
        .runs
        .iter()
        .map(|r| r.trim())
        .filter(|r| !r.is_empty())
        .collect();
    if runs.is_empty() {
        return Err(Error::Input("--runs names no run".into()));
    }
    for (k, run) in runs.into_iter().enumerate() {
        rows.extend(
            read_run_summary(&args.store, run, &args.split)?
                .into_iter()
                .filter(|r| r.method == run || (k == 0 && Baseline::parse(&r.method).is_some())),
        );
    }
    Ok(rows)
}

/// A parsed window key.
struct Key<'a> {
    dataset: &'a str,
    recording: &'a str,
    ego_id: i64,
    t0_frame: i64,
}

fn parse_key(s: &str) -> Result<Key<'_>> {
    let parts: Vec<&str> = s.split('/').collect();
    let bad = || {
        Error::Input(format!(
            "--window `{s}`: expected dataset/recording/ego_id/t0_frame (as in metrics.parquet)"
        ))
    };
    if parts.len() != 4 {
        return Err(bad());
    }
    Ok(Key {
        dataset: parts[0],
        recording: parts[1],
        ego_id: parts[2].parse().map_err(|_| bad())?,
        t0_frame: parts[3].parse().map_err(|_| bad())?,
    })
}

/// `rhp-eval plot`: reads the window's predictions from the evaluation and its history from
/// the windows files, and draws it into the evaluation's `plots/`.
pub fn plot_window(args: &PlotOptions) -> Result<Vec<PathBuf>> {
    let key = parse_key(&args.window)?;
    let dir = eval_dir(&args.store, &args.run, &args.split);
    let pred_path = dir.join("predictions.parquet");
    if !pred_path.exists() {
        return Err(Error::Input(format!(
            "{}: no evaluation (run rhp-eval --run {} --split {} first)",
            pred_path.display(),
            args.run,
            args.split
        )));
    }
    let modes = read_modes(&pred_path, &args.run, &key)?;
    if modes.is_empty() {
        return Err(Error::Input(format!(
            "{}: no predictions of window {} by {}",
            pred_path.display(),
            args.window,
            args.run
        )));
    }
    let (hist, nbrs, truth) = read_window(&args.store, &args.split, &key)?.ok_or_else(|| {
        Error::Input(format!(
            "window {} is not in the windows files",
            args.window
        ))
    })?;
    let paths: Vec<Vec<[f64; 2]>> = modes.iter().map(|m| m.0.clone()).collect();
    let probs: Vec<f64> = modes.iter().map(|m| m.1).collect();
    let m = window_metrics(&paths, &probs, &truth);
    let plot = WindowPlot {
        run: args.run.clone(),
        key: args.window.clone(),
        ego_history: hist,
        neighbour_histories: nbrs,
        truth,
        modes,
        paper_5s: (m.best_mode_ade[4], m.best_mode_fde[4]),
        per_horizon_5s: (m.min_ade[4], m.min_fde[4]),
    };
    let stem = dir
        .join("plots")
        .join(format!("window-{}", args.window.replace('/', "_")));
    plots::save(&stem, Figure::Window(&plot))
}

type Path2 = Vec<[f64; 2]>;

/// The modes (agent-frame positions, probability) of one window by `method`.
fn read_modes(path: &Path, method: &str, key: &Key) -> Result<Vec<(Path2, f64)>> {
    let bad = |m: String| Error::Read {
        path: path.to_path_buf(),
        message: m,
    };
    let mut modes: Vec<(i32, Path2, f64)> = Vec::new();
    for b in rhp_schemas::runtime::parquet_io::read_checked(
        path,
        &rhp_schemas::evaluation::predictions(),
    )? {
        let s = |n: &str| column::<StringArray>(&b, n).map_err(bad);
        let i = |n: &str| column::<Int64Array>(&b, n).map_err(bad);
        let list = |n: &str| column::<FixedSizeListArray>(&b, n).map_err(bad);
        let (m, ds, rec) = (s("method")?, s("dataset")?, s("recording")?);
        let (ego, frame) = (i("ego_id")?, i("t0_frame")?);
        let mode = column::<Int32Array>(&b, "mode").map_err(bad)?;
        let prob = column::<Float64Array>(&b, "probability").map_err(bad)?;
        let (mx, my) = (list("mu_x")?, list("mu_y")?);
        for r in 0..b.num_rows() {
            if m.value(r) != method
                || ds.value(r) != key.dataset
                || rec.value(r) != key.recording
                || ego.value(r) != key.ego_id
                || frame.value(r) != key.t0_frame
            {
                continue;
            }
            let xs = mx.value(r);
            let ys = my.value(r);
            let (xs, ys) = match (
                xs.as_primitive_opt::<Float32Type>(),
                ys.as_primitive_opt::<Float32Type>(),
            ) {
                (Some(x), Some(y)) => (x.clone(), y.clone()),
                _ => return Err(bad("`mu_x` / `mu_y` are not f32 lists".into())),
            };
            let pts = (0..xs.len().min(ys.len()))
                .map(|s| [xs.value(s) as f64, ys.value(s) as f64])
                .collect();
            modes.push((mode.value(r), pts, prob.value(r)));
        }
    }
    modes.sort_by_key(|m| m.0);
    Ok(modes.into_iter().map(|m| (m.1, m.2)).collect())
}

/// The ego history, the neighbours' histories and the ego future of one window.
fn read_window(store: &Path, split: &str, key: &Key) -> Result<Option<WindowParts>> {
    let files = crate::data::WindowFiles::discover(store, &[key.dataset.to_string()])?;
    let n = files.neighbours;
    for path in &files.files {
        for b in rhp_schemas::runtime::parquet_io::read_checked(
            path,
            &rhp_schemas::features::windows(n),
        )? {
            let bad = |m: String| Error::Read {
                path: path.clone(),
                message: m,
            };
            let chunk = crate::data::Chunk::from_batch(&b, split, n).map_err(bad)?;
            let splits = column::<StringArray>(&b, "split").map_err(bad)?;
            let rec = column::<StringArray>(&b, "recording").map_err(bad)?;
            let i = |n: &str| column::<Int64Array>(&b, n).map_err(bad);
            let (ego, frame) = (i("ego_id")?, i("t0_frame")?);
            // Chunk rows are the split's rows in batch order.
            let rows = (0..b.num_rows()).filter(|r| splits.value(*r) == split);
            for (k, r) in rows.enumerate() {
                if rec.value(r) != key.recording
                    || ego.value(r) != key.ego_id
                    || frame.value(r) != key.t0_frame
                {
                    continue;
                }
                return Ok(Some(window_parts(&chunk, k, n)));
            }
        }
    }
    Ok(None)
}
