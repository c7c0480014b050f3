//! The evaluation stage: predicts every window of a split with a trained run, evaluates the
//! model and the kinematic baselines with the same code on the same windows, and writes
//! `store/eval/<run>/<split>/{predictions,metrics,summary}.parquet` and the plots. One unit per
//! (run, split) through the shared incremental runner: an unchanged model, windows and
//! configuration mean no work.
use crate::data::{Chunk, HostBatch, LOADER_COLUMNS, WindowFiles};
use crate::error::{Error, Result};
use crate::eval::column;
use crate::eval::plots::{self, Figure, ProfilePoint, WeightGroup, WindowPlot};
use crate::inference::Checkpoint;
use crate::kinematic::Baseline;
use crate::metrics::{Convention, Summary, WindowMetrics, groups, window_metrics};
use crate::run::RunDir;
use arrow::array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field, SchemaRef};
use burn::prelude::*;
use rhp_model::Prediction;
use rhp_schemas::enums::Dataset;
use rhp_schemas::evaluation::{self as schema, HORIZONS_S};
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS};
use rhp_schemas::features::{STEP_FEATURES, step_feature_index};
use rhp_schemas::geometry::AgentFrame;
use rhp_schemas::runtime::manifest::{FileRecord, Manifest};
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches, write_stream};
use rhp_schemas::runtime::stage::{Output, StageOptions, Unit, run_units};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The stage folder under the store.
pub const EVAL_STAGE: &str = rhp_schemas::store::EVAL;

/// Options of one evaluation.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The store root.
    pub store: PathBuf,
    /// Run name (`store/runs/<RUN>/`).
    pub run: String,
    /// Split to evaluate (`test`, `val`, `train`).
    pub split: String,
    /// Datasets whose windows are evaluated (`None`: the run's training datasets; others
    /// measure how the model carries over).
    pub datasets: Option<Vec<String>>,
    /// Which saved model of the run (`None`: the run's default, the last epoch's for the
    /// authors' model trained here (their released files are their last epoch's) and for RHP
    /// runs of `--form model_kept=last` (the paper preset), the best by validation loss
    /// otherwise).
    pub checkpoint: Option<Checkpoint>,
    /// Baselines evaluated beside the model.
    pub baselines: Vec<Baseline>,
    /// Windows per forward pass.
    pub batch: usize,
    /// Burn device name (`cpu`, or a GPU with its cargo feature).
    pub device: String,
    /// Prediction plots of sampled windows, per dataset (0: none).
    pub plot_windows: usize,
    /// Whether to draw the plots at all.
    pub plots: bool,
    /// Seed of the window sample for the plots.
    pub seed: u64,
    /// Wait for another evaluation of the same run and split (true) or refuse at once.
    pub wait_for_lock: bool,
}

impl EvalOptions {
    /// The test split of run `run` of `store`, its best model, beside constant velocity and
    /// constant acceleration, on the run's training datasets: batches of 256 on the CPU, 6
    /// plotted windows of seed 0, waiting for another evaluation's lock.
    pub fn new(store: impl Into<PathBuf>, run: &str) -> Self {
        EvalOptions {
            store: store.into(),
            run: run.to_string(),
            split: "test".to_string(),
            datasets: None,
            checkpoint: None,
            baselines: vec![Baseline::ConstantVelocity, Baseline::ConstantAcceleration],
            batch: 256,
            device: "cpu".to_string(),
            plot_windows: 6,
            plots: true,
            seed: 0,
            wait_for_lock: true,
        }
    }
}

/// What an evaluation produced.
#[derive(Debug, Clone)]
pub struct EvalReport {
    /// `store/eval/<run>/<split>/`.
    pub dir: PathBuf,
    /// The summary rows (read back from `summary.parquet` when the stage had no work).
    pub summary: Vec<SummaryRow>,
    /// The runner's summary (done / skipped units, failures).
    pub stage: rhp_schemas::runtime::stage::Summary,
    /// The plots written by this call.
    pub plots: Vec<PathBuf>,
    /// Datasets whose rows and plots this call kept from the earlier evaluation in the folder
    /// rather than recomputing them (empty when it had no work or recomputed everything).
    pub kept: Vec<String>,
}

/// One row of `summary.parquet`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SummaryRow {
    /// Method (the run name, `cv`, `ca`).
    pub method: String,
    /// Dataset or `all`.
    pub dataset: String,
    /// Group (`all`, `collision_in_5s`, ...).
    pub group: String,
    /// Convention of `min_ade_m` and `min_fde_m`.
    pub convention: Convention,
    /// Windows in the group.
    pub windows: u64,
    /// Horizon (s).
    pub horizon_s: usize,
    /// Mean minADE (m).
    pub min_ade_m: f64,
    /// Mean minFDE (m).
    pub min_fde_m: f64,
    /// RMSE of the most probable mode (m).
    pub rmse_m: f64,
    /// RMSE of the mode chosen on the 5 s displacement (m).
    pub rmse_best_mode_m: f64,
}

/// `store/eval/<run>/<split>/`.
pub fn eval_dir(store: &Path, run: &str, split: &str) -> PathBuf {
    rhp_schemas::store::Store::new(store).eval(run, split)
}

/// The configuration that decides redo or skip (recorded in the manifest and the files).
#[derive(Debug, Serialize)]
struct EvalConfig<'a> {
    run: &'a str,
    split: &'a str,
    datasets: &'a [String],
    checkpoint: &'a str,
    baselines: Vec<&'static str>,
    plot_windows: usize,
    plots: bool,
    seed: u64,
}

/// Columns read from the windows files besides the loader's ([`LOADER_COLUMNS`]): the keys
/// and labels of each window.
const KEY_COLUMNS: [&str; 11] = [
    "dataset",
    "recording",
    "ego_id",
    "t0_frame",
    "t0_s",
    "origin_x",
    "origin_y",
    "heading",
    "scenario",
    "collision_in_5s",
    "collision_in_10s",
];

/// Runs the evaluation of `options.run` on `options.split`.
pub fn run(options: &EvalOptions) -> Result<EvalReport> {
    if options.batch == 0 {
        return Err(Error::Input("--batch must be at least 1".into()));
    }
    if !["train", "val", "test"].contains(&options.split.as_str()) {
        return Err(Error::Input(format!(
            "unknown split `{}` (train, val, test)",
            options.split
        )));
    }
    let store = rhp_schemas::store::Store::new(&options.store);
    store.require()?;
    // Dataset names are checked (and trimmed) by the schemas crate, as in every stage.
    let named = match &options.datasets {
        Some(d) => Some(Dataset::parse_names(d)?),
        None => None,
    };
    // An unknown device is refused before any work (and before the unit, whose failures are
    // reported as a failed unit).
    crate::device::plain_device(&options.device)?;
    let run_dir = RunDir::new(&options.store, &options.run);
    // An imported run of the authors' checkpoints (rhp-train import-authors) has its own files.
    let authors_run = crate::authors::run::is_authors_run(&run_dir.root);
    if !authors_run && !run_dir.config().exists() {
        return Err(store.no_run(&options.run).into());
    }
    let (run_datasets, model_files, resolved) = if authors_run {
        let info = crate::authors::run::read_info(&run_dir.root)?;
        (
            info.datasets,
            crate::authors::run::run_inputs(&run_dir.root)?,
            None,
        )
    } else {
        let cfg = run_dir.read_config()?;
        let which = checkpoint_of(options, &cfg);
        let model_file = match which {
            Checkpoint::Best => run_dir.best().join("model.bpk"),
            Checkpoint::Last => run_dir
                .latest_checkpoint()?
                .ok_or_else(|| Error::Input(format!("{}: no checkpoint", run_dir.root.display())))?
                .join("model.bpk"),
        };
        (
            cfg.datasets,
            vec![run_dir.config(), model_file],
            Some(which),
        )
    };
    let requested = canonical_datasets(named.as_ref().unwrap_or(&run_datasets));
    let dir = eval_dir(&options.store, &options.run, &options.split);
    // Nothing lost: the folder keeps every dataset evaluated so far, so this evaluation covers
    // the earlier one's datasets too (their rows are kept where still current, see
    // `kept_results`, else recomputed).
    let mut all = requested.clone();
    all.extend(
        earlier_evaluation(&dir)?
            .map(|e| e.datasets)
            .unwrap_or_default(),
    );
    let datasets = canonical_datasets(&all);
    for ds in datasets.iter().filter(|d| !requested.contains(d)) {
        WindowFiles::discover(&options.store, std::slice::from_ref(ds)).map_err(|e| {
            Error::Input(format!(
                "{} holds {ds}'s results, which an evaluation keeps, but {e}: make {ds}'s windows again or remove {} to evaluate afresh",
                dir.display(),
                dir.display()
            ))
        })?;
    }
    let datasets = &datasets;
    let files = WindowFiles::discover(&options.store, datasets)?;
    let options = &EvalOptions {
        checkpoint: resolved,
        ..options.clone()
    };
    let config = EvalConfig {
        run: &options.run,
        split: &options.split,
        datasets,
        checkpoint: match (authors_run, &resolved) {
            (true, _) => "imported",
            (false, Some(Checkpoint::Best)) => "best",
            (false, _) => "last",
        },
        baselines: options.baselines.iter().map(|b| b.name()).collect(),
        plot_windows: options.plot_windows,
        plots: options.plots,
        seed: options.seed,
    };
    let config_json = serde_json::to_string(&config).map_err(|e| Error::Internal(e.to_string()))?;
    let unit_name = format!("{}/{}", options.run, options.split);
    let stage = StageOptions {
        store: options.store.clone(),
        stage: EVAL_STAGE.to_string(),
        scope: unit_name.clone(),
        code_version: format!(
            "rhp-eval {} predictions/1 metrics/1 summary/1",
            env!("CARGO_PKG_VERSION")
        ),
        config_json: config_json.clone(),
        shard: None,
        remove_missing: false,
        keep_going: false,
        wait_for_lock: options.wait_for_lock,
    };
    let rel = |p: &Path| {
        p.strip_prefix(&options.store)
            .unwrap_or(p)
            .to_string_lossy()
            .into_owned()
    };
    let mut inputs: Vec<(PathBuf, String)> =
        files.files.iter().map(|p| (p.clone(), rel(p))).collect();
    for p in model_files {
        if !p.exists() {
            return Err(Error::Input(format!("{}: no such file", p.display())));
        }
        inputs.push((p.clone(), rel(&p)));
    }
    let plots_written = std::sync::Mutex::new(Vec::new());
    let kept_datasets = std::sync::Mutex::new(Vec::new());
    let stage_summary = run_units(
        &stage,
        vec![Unit {
            name: unit_name,
            inputs,
        }],
        |unit| -> Result<Vec<Output>> {
            let not_requested: Vec<String> = datasets
                .iter()
                .filter(|d| !requested.contains(d))
                .cloned()
                .collect();
            let kept = kept_results(&stage, &dir, unit, &not_requested)?;
            let (outputs, plots) = evaluate(options, &files, datasets, &kept, &dir, &config_json)?;
            if let Ok(mut k) = kept_datasets.lock() {
                *k = kept.datasets;
            }
            if let Ok(mut p) = plots_written.lock() {
                *p = plots;
            }
            Ok(outputs)
        },
    )?;
    let summary_path = dir.join("summary.parquet");
    let summary = if summary_path.exists() {
        read_summary(&summary_path)?
    } else {
        Vec::new()
    };
    Ok(EvalReport {
        dir,
        summary,
        stage: stage_summary,
        plots: plots_written.into_inner().unwrap_or_default(),
        kept: kept_datasets.into_inner().unwrap_or_default(),
    })
}

/// `datasets` without repeats, in the order of [`Dataset::ALL`] (others after, in their own
/// order): the order a one-shot evaluation of them has, whatever order they were asked in.
fn canonical_datasets(datasets: &[String]) -> Vec<String> {
    let rank = |d: &String| {
        Dataset::ALL
            .iter()
            .position(|k| k.as_str() == d)
            .unwrap_or(Dataset::ALL.len())
    };
    let mut out: Vec<String> = Vec::new();
    for d in datasets {
        if !out.contains(d) {
            out.push(d.clone());
        }
    }
    // A stable sort keeps the given order among names of equal rank.
    out.sort_by_key(rank);
    out
}

/// What `metrics.parquet` of an earlier evaluation in a folder says about it.
struct EarlierEvaluation {
    /// Its configuration, as recorded in the file (`rhp.config`).
    config_json: String,
    /// The datasets it covers.
    datasets: Vec<String>,
}

/// The evaluation already in `dir`, if any (its `metrics.parquet`'s recorded configuration).
/// A file whose configuration cannot be read is an error rather than a fresh start: a fresh
/// start would drop its datasets without a word.
fn earlier_evaluation(dir: &Path) -> Result<Option<EarlierEvaluation>> {
    let path = dir.join("metrics.parquet");
    if !path.exists() {
        return Ok(None);
    }
    let bad = |m: String| {
        Error::Input(format!(
            "{}: {m}: the earlier evaluation's datasets are unknown, so evaluating would lose them; remove {} to evaluate afresh",
            path.display(),
            dir.display()
        ))
    };
    let file = std::fs::File::open(&path).map_err(|source| Error::io(path.clone(), source))?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| bad(e.to_string()))?;
    let config_json = rhp_schemas::runtime::parquet_io::key_value(
        reader.metadata().file_metadata().key_value_metadata(),
        rhp_schemas::artifact::CONFIG_KEY,
    )
    .ok_or_else(|| bad(format!("no `{}`", rhp_schemas::artifact::CONFIG_KEY)))?;
    let value: serde_json::Value =
        serde_json::from_str(&config_json).map_err(|e| bad(e.to_string()))?;
    let datasets = value
        .get("datasets")
        .and_then(|d| d.as_array())
        .and_then(|d| {
            d.iter()
                .map(|x| x.as_str().map(str::to_string))
                .collect::<Option<Vec<_>>>()
        })
        .ok_or_else(|| bad("its configuration lists no `datasets`".into()))?;
    Ok(Some(EarlierEvaluation {
        config_json,
        datasets,
    }))
}

/// The rows and plots of an earlier evaluation that this one keeps instead of recomputing.
#[derive(Debug, Default)]
struct Kept {
    /// Datasets whose rows and plots are copied from the earlier evaluation.
    datasets: Vec<String>,
    /// Their plot files.
    plots: Vec<PathBuf>,
}

/// The dataset a plot file of an evaluation belongs to, from its name (`window-<dataset>_...`,
/// `horizon-weights-<dataset>.png`, `ego-profile-<dataset>.svg`); `None` for any other file.
fn plot_dataset(file_name: &str) -> Option<&'static str> {
    Dataset::ALL.iter().map(|d| d.as_str()).find(|ds| {
        file_name.starts_with(&format!("window-{ds}_"))
            || file_name.starts_with(&format!("horizon-weights-{ds}."))
            || file_name.starts_with(&format!("ego-profile-{ds}."))
    })
}

/// Which of `candidates` (datasets of the earlier evaluation in `dir` that this one was not
/// asked for) keep their rows: those whose results are still what this evaluation would
/// compute. That needs the earlier evaluation recorded in the manifest by this code, with the
/// same configuration apart from the datasets, the same model files and the same windows files
/// of the dataset, and its `predictions` and `metrics` as recorded. Any other candidate is
/// recomputed.
fn kept_results(
    stage: &StageOptions,
    dir: &Path,
    unit: &Unit,
    candidates: &[String],
) -> Result<Kept> {
    if candidates.is_empty() {
        return Ok(Kept::default());
    }
    let manifest = Manifest::load(&Manifest::path(&stage.store, &stage.stage), &stage.stage)?;
    let Some(old) = manifest.units.get(&unit.name) else {
        return Ok(Kept::default());
    };
    let Some(earlier) = earlier_evaluation(dir)? else {
        return Ok(Kept::default());
    };
    let without_datasets = |json: &str| {
        let mut v: serde_json::Value = serde_json::from_str(json).ok()?;
        v.as_object_mut()?.remove("datasets");
        Some(v)
    };
    let same_config = rhp_schemas::runtime::manifest::hash_str(&earlier.config_json)
        == old.config_hash
        && without_datasets(&earlier.config_json).is_some()
        && without_datasets(&earlier.config_json) == without_datasets(&stage.config_json);
    if old.code_version != stage.code_version || !same_config {
        return Ok(Kept::default());
    }
    // The inputs now (a hash is reused where size and modification time are unchanged).
    let now = unit
        .inputs
        .iter()
        .map(|(path, recorded)| {
            let prev = old.inputs.iter().find(|i| &i.path == recorded);
            FileRecord::of(path, recorded.clone(), prev).map_err(Error::Store)
        })
        .collect::<Result<Vec<_>>>()?;
    let windows = format!("{}/", rhp_schemas::store::WINDOWS);
    let same = |pick: &dyn Fn(&str) -> bool| {
        let a: Vec<&FileRecord> = old.inputs.iter().filter(|f| pick(&f.path)).collect();
        let b: Vec<&FileRecord> = now.iter().filter(|f| pick(&f.path)).collect();
        a.len() == b.len()
            && a.iter()
                .zip(&b)
                .all(|(x, y)| x.path == y.path && x.same_content(y))
    };
    if !same(&|p: &str| !p.starts_with(&windows)) {
        return Ok(Kept::default()); // another model
    }
    for name in ["predictions.parquet", "metrics.parquet"] {
        let verified = rhp_schemas::runtime::manifest::verify_recorded(&dir.join(name), None);
        if !matches!(
            verified,
            Ok(rhp_schemas::runtime::manifest::Verification::Verified)
        ) {
            return Ok(Kept::default());
        }
    }
    let datasets: Vec<String> = candidates
        .iter()
        .filter(|ds| {
            let prefix = format!("{windows}{ds}/");
            same(&|p: &str| p.starts_with(&prefix))
        })
        .cloned()
        .collect();
    let plots = old
        .outputs
        .iter()
        .map(|o| stage.store.join(&o.path))
        .filter(|p| p.parent() == Some(dir.join("plots").as_path()) && p.is_file())
        .filter(|p| {
            p.file_name()
                .and_then(|n| plot_dataset(&n.to_string_lossy()))
                .is_some_and(|ds| datasets.iter().any(|d| d == ds))
        })
        .collect();
    Ok(Kept { datasets, plots })
}

/// The keys and labels of one windows row.
#[derive(Debug, Clone)]
struct WindowKey {
    dataset: String,
    recording: String,
    ego_id: i64,
    t0_frame: i64,
    t0_s: f64,
    origin: [f64; 2],
    heading: f64,
    scenario: String,
    collision_in_5s: bool,
    collision_in_10s: bool,
}

impl WindowKey {
    fn key(&self) -> String {
        format!(
            "{}/{}/{}/{}",
            self.dataset, self.recording, self.ego_id, self.t0_frame
        )
    }

    /// Road-frame position of an agent-frame point: origin + R(heading) * p.
    fn to_road(&self, p: [f64; 2]) -> [f64; 2] {
        let (x, y) =
            AgentFrame::new(self.origin[0], self.origin[1], self.heading).road_point(p[0], p[1]);
        [x, y]
    }
}

/// The window keys of the rows of `split` in a windows record batch, in batch order (the
/// order of [`Chunk::from_batch`]).
fn keys_of(batch: &RecordBatch, split: &str) -> std::result::Result<Vec<WindowKey>, String> {
    let utf8 = |name: &str| column::<StringArray>(batch, name);
    let f64s = |name: &str| column::<Float64Array>(batch, name);
    let i64s = |name: &str| column::<Int64Array>(batch, name);
    let bools = |name: &str| column::<BooleanArray>(batch, name);
    let (splits, dataset, recording, scenario) = (
        utf8("split")?,
        utf8("dataset")?,
        utf8("recording")?,
        utf8("scenario")?,
    );
    let (ego, frame) = (i64s("ego_id")?, i64s("t0_frame")?);
    let (t0, ox, oy, hd) = (
        f64s("t0_s")?,
        f64s("origin_x")?,
        f64s("origin_y")?,
        f64s("heading")?,
    );
    let (c5, c10) = (bools("collision_in_5s")?, bools("collision_in_10s")?);
    Ok((0..batch.num_rows())
        .filter(|r| splits.value(*r) == split)
        .map(|r| WindowKey {
            dataset: dataset.value(r).to_string(),
            recording: recording.value(r).to_string(),
            ego_id: ego.value(r),
            t0_frame: frame.value(r),
            t0_s: t0.value(r),
            origin: [ox.value(r), oy.value(r)],
            heading: hd.value(r),
            scenario: scenario.value(r).to_string(),
            collision_in_5s: c5.value(r),
            collision_in_10s: c10.value(r),
        })
        .collect())
}

/// One method's prediction of one window, on the host.
struct MethodPrediction {
    method: String,
    /// Modes: positions (25 steps), probability, and (sigma_x, sigma_y, rho) per step for the model.
    modes: Vec<ModePrediction>,
    horizon_weights: Option<[f64; 5]>,
}

struct ModePrediction {
    mu: Vec<[f64; 2]>,
    probability: f64,
    spread: Option<Vec<[f32; 3]>>,
}

/// Rows of `predictions` and `metrics` collected for one windows record batch.
#[derive(Default)]
struct Rows {
    // predictions
    p_method: Vec<String>,
    p_key: Vec<usize>,
    p_mode: Vec<i32>,
    p_prob: Vec<f64>,
    p_mu: [Vec<f32>; 2],
    p_spread: [Vec<f32>; 3],
    p_spread_valid: Vec<bool>,
    p_road: [Vec<f32>; 2],
    // metrics
    m_method: Vec<String>,
    m_key: Vec<usize>,
    m: Vec<WindowMetrics>,
    m_weights: Vec<Option<[f64; 5]>>,
}

impl Rows {
    fn add(&mut self, k: usize, key: &WindowKey, pred: &MethodPrediction, metrics: WindowMetrics) {
        for (c, mode) in pred.modes.iter().enumerate() {
            self.p_method.push(pred.method.clone());
            self.p_key.push(k);
            self.p_mode.push(c as i32);
            self.p_prob.push(mode.probability);
            for p in &mode.mu {
                self.p_mu[0].push(p[0] as f32);
                self.p_mu[1].push(p[1] as f32);
                let r = key.to_road(*p);
                self.p_road[0].push(r[0] as f32);
                self.p_road[1].push(r[1] as f32);
            }
            match &mode.spread {
                Some(s) => {
                    for v in s {
                        for (out, x) in self.p_spread.iter_mut().zip(v) {
                            out.push(*x);
                        }
                    }
                    self.p_spread_valid.push(true);
                }
                None => {
                    for out in self.p_spread.iter_mut() {
                        out.extend(std::iter::repeat_n(0.0, FUTURE_STEPS));
                    }
                    self.p_spread_valid.push(false);
                }
            }
        }
        self.m_method.push(pred.method.clone());
        self.m_key.push(k);
        self.m.push(metrics);
        self.m_weights.push(pred.horizon_weights);
    }

    fn key_columns(idx: &[usize], keys: &[WindowKey], method: &[String]) -> Vec<ArrayRef> {
        vec![
            Arc::new(StringArray::from_iter_values(method.iter())),
            Arc::new(StringArray::from_iter_values(
                idx.iter().map(|k| keys[*k].dataset.as_str()),
            )),
            Arc::new(StringArray::from_iter_values(
                idx.iter().map(|k| keys[*k].recording.as_str()),
            )),
            Arc::new(Int64Array::from_iter_values(
                idx.iter().map(|k| keys[*k].ego_id),
            )),
            Arc::new(Int64Array::from_iter_values(
                idx.iter().map(|k| keys[*k].t0_frame),
            )),
            Arc::new(Float64Array::from_iter_values(
                idx.iter().map(|k| keys[*k].t0_s),
            )),
        ]
    }

    fn predictions_batch(&mut self, keys: &[WindowKey], schema: &SchemaRef) -> Result<RecordBatch> {
        let steps = |values: Vec<f32>, nulls: Option<NullBuffer>| -> Result<ArrayRef> {
            Ok(Arc::new(
                FixedSizeListArray::try_new(
                    Arc::new(Field::new("item", DataType::Float32, false)),
                    FUTURE_STEPS as i32,
                    Arc::new(Float32Array::from(values)),
                    nulls,
                )
                .map_err(|e| Error::Internal(e.to_string()))?,
            ))
        };
        let valid = NullBuffer::from(std::mem::take(&mut self.p_spread_valid));
        let nulls = (valid.null_count() > 0).then_some(valid);
        let mut cols = Self::key_columns(&self.p_key, keys, &self.p_method);
        cols.push(Arc::new(Int32Array::from(std::mem::take(&mut self.p_mode))));
        cols.push(Arc::new(Float64Array::from(std::mem::take(
            &mut self.p_prob,
        ))));
        let [mx, my] = std::mem::take(&mut self.p_mu);
        cols.push(steps(mx, None)?);
        cols.push(steps(my, None)?);
        let [sx, sy, rho] = std::mem::take(&mut self.p_spread);
        cols.push(steps(sx, nulls.clone())?);
        cols.push(steps(sy, nulls.clone())?);
        cols.push(steps(rho, nulls)?);
        let [rx, ry] = std::mem::take(&mut self.p_road);
        cols.push(steps(rx, None)?);
        cols.push(steps(ry, None)?);
        self.p_key.clear();
        self.p_method.clear();
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| Error::Internal(e.to_string()))
    }

    fn metrics_batch(&mut self, keys: &[WindowKey], schema: &SchemaRef) -> Result<RecordBatch> {
        let idx = std::mem::take(&mut self.m_key);
        let mut cols = Self::key_columns(&idx, keys, &self.m_method);
        cols.push(Arc::new(StringArray::from_iter_values(
            idx.iter().map(|k| keys[*k].scenario.as_str()),
        )));
        cols.push(Arc::new(BooleanArray::from_iter(
            idx.iter().map(|k| Some(keys[*k].collision_in_5s)),
        )));
        cols.push(Arc::new(BooleanArray::from_iter(
            idx.iter().map(|k| Some(keys[*k].collision_in_10s)),
        )));
        let m = std::mem::take(&mut self.m);
        for get in [
            |m: &WindowMetrics, h: usize| m.min_ade[h],
            |m: &WindowMetrics, h: usize| m.min_fde[h],
            |m: &WindowMetrics, h: usize| m.best_mode_ade[h],
            |m: &WindowMetrics, h: usize| m.best_mode_fde[h],
            |m: &WindowMetrics, h: usize| m.top1_error[h],
        ] {
            for h in 0..HORIZONS_S.len() {
                cols.push(Arc::new(Float64Array::from_iter_values(
                    m.iter().map(|w| get(w, h)),
                )));
            }
        }
        cols.push(Arc::new(Int32Array::from_iter_values(
            m.iter().map(|w| w.best_mode as i32),
        )));
        cols.push(Arc::new(Int32Array::from_iter_values(
            m.iter().map(|w| w.top1_mode as i32),
        )));
        let weights = std::mem::take(&mut self.m_weights);
        for h in 0..HORIZONS_S.len() {
            cols.push(Arc::new(Float64Array::from_iter(
                weights.iter().map(|w| w.map(|w| w[h])),
            )));
        }
        self.m_method.clear();
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| Error::Internal(e.to_string()))
    }
}

/// What the figures need of each model-predicted window (kept for the whole split: small).
struct ProfileRecord {
    ego: (String, String, i64),
    t0_s: f64,
    subjective_risk: f64,
    objective_risk: f64,
    weights: Option<[f64; 5]>,
    groups: Vec<String>,
}

/// Selected windows for the prediction plots: the smallest seeded hashes of the window keys,
/// half among windows with a collision label (the interesting ones) where there are any.
struct PlotSample {
    capacity: usize,
    seed: u64,
    collision: BTreeMap<u64, WindowPlot>,
    other: BTreeMap<u64, WindowPlot>,
}

impl PlotSample {
    fn hash(&self, key: &str) -> u64 {
        let h = blake3::hash(format!("{}:{key}", self.seed).as_bytes());
        u64::from_le_bytes(h.as_bytes()[..8].try_into().unwrap_or([0; 8]))
    }

    fn wants(&self, key: &str, collision: bool) -> Option<u64> {
        let cap = if collision {
            self.capacity.div_ceil(2)
        } else {
            self.capacity
        };
        let map = if collision {
            &self.collision
        } else {
            &self.other
        };
        let h = self.hash(key);
        (cap > 0 && (map.len() < cap || map.keys().next_back().is_some_and(|m| h < *m)))
            .then_some(h)
    }

    fn insert(&mut self, h: u64, collision: bool, plot: WindowPlot) {
        let cap = self.capacity;
        let map = if collision {
            &mut self.collision
        } else {
            &mut self.other
        };
        map.insert(h, plot);
        while map.len() > cap {
            map.pop_last();
        }
    }

    /// The final selection: up to half collision windows, the rest filled from the others.
    fn take(self) -> Vec<WindowPlot> {
        let c: Vec<WindowPlot> = self
            .collision
            .into_values()
            .take(self.capacity.div_ceil(2))
            .collect();
        let rest = self.capacity - c.len().min(self.capacity);
        c.into_iter()
            .chain(self.other.into_values().take(rest))
            .collect()
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Internal(format!("reading a tensor back: {e:?}")))
}

/// The ego history (16 steps), each filled neighbour's present history steps, and the ego
/// future (25 steps) of chunk row `r`: agent-frame positions (m).
pub(crate) type WindowParts = (Vec<[f64; 2]>, Vec<Vec<[f64; 2]>>, Vec<[f64; 2]>);

/// The drawing parts of chunk row `r` ([`WindowParts`]).
pub(crate) fn window_parts(chunk: &Chunk, r: usize, n: usize) -> WindowParts {
    let f = STEP_FEATURES.len();
    let xy = |s: &[f32], i: usize| [s[i * f] as f64, s[i * f + 1] as f64];
    let ego = chunk.ego_hist(r);
    let nbr = chunk.nbr_hist(r, n);
    let mask = chunk.nbr_hist_mask(r, n);
    let neighbours = (0..n)
        .map(|j| {
            (0..HISTORY_STEPS)
                .filter(|h| mask[j * HISTORY_STEPS + h] > 0.5)
                .map(|h| xy(nbr, j * HISTORY_STEPS + h))
                .collect::<Vec<_>>()
        })
        .filter(|v| !v.is_empty())
        .collect();
    (
        (0..HISTORY_STEPS).map(|h| xy(ego, h)).collect(),
        neighbours,
        truth_of(chunk, r),
    )
}

/// The true ego future positions of chunk row `r` (agent frame, m).
fn truth_of(chunk: &Chunk, r: usize) -> Vec<[f64; 2]> {
    let fut = chunk.ego_future(r);
    (0..FUTURE_STEPS)
        .map(|s| [fut[s * 4] as f64, fut[s * 4 + 1] as f64])
        .collect()
}

/// A window's drawing data from its chunk row (agent frame).
fn window_plot(
    key: &WindowKey,
    chunk: &Chunk,
    r: usize,
    n: usize,
    pred: &MethodPrediction,
    metrics: &WindowMetrics,
) -> WindowPlot {
    let (ego_history, neighbour_histories, truth) = window_parts(chunk, r, n);
    WindowPlot {
        run: pred.method.clone(),
        key: key.key(),
        ego_history,
        neighbour_histories,
        truth,
        modes: pred
            .modes
            .iter()
            .map(|m| (m.mu.clone(), m.probability))
            .collect(),
        paper_5s: (metrics.best_mode_ade[4], metrics.best_mode_fde[4]),
        per_horizon_5s: (metrics.min_ade[4], metrics.min_fde[4]),
    }
}

/// The saved model of a run that `options` evaluate: the one asked for, else the run's
/// default ([`EvalOptions::checkpoint`]).
fn checkpoint_of(options: &EvalOptions, cfg: &crate::run::TrainConfig) -> Checkpoint {
    use rhp_model::rhp::form::ModelKept;
    options.checkpoint.unwrap_or(match cfg.kind {
        rhp_model::kind::ModelKind::Authors => Checkpoint::Last,
        rhp_model::kind::ModelKind::Rhp if cfg.model.form.model_kept == ModelKept::Last => {
            Checkpoint::Last
        }
        _ => Checkpoint::Best,
    })
}

/// The model a run holds: one trained here (RHP or a learned baseline), or the authors'
/// network (their imported checkpoints, or trained here with `--model authors`).
// One per evaluation, moved once: the size of the trained model's variant does not matter.
#[allow(clippy::large_enum_variant)]
enum EvalModel {
    Trained(rhp_model::kind::AnyModel, Device),
    Authors(Box<crate::authors::run::AuthorsPredictor>),
}

impl EvalModel {
    fn load(options: &EvalOptions, device: &Device, plain: &Device) -> Result<Self> {
        let root = RunDir::new(&options.store, &options.run).root;
        if crate::authors::run::is_authors_run(&root) {
            let (_, net) = crate::authors::run::load_run(&root, plain)?;
            let p = crate::authors::run::AuthorsPredictor::new(net, &options.store, plain.clone());
            return Ok(Self::Authors(Box::new(p)));
        }
        let run = RunDir::new(&options.store, &options.run);
        let cfg = run.read_config()?;
        let which = checkpoint_of(options, &cfg);
        if cfg.authors.is_some() {
            let path = crate::inference::model_file(&run, which)?;
            let (model, _) = crate::authors::train::load_saved(&run, &path, plain)?;
            let p = crate::authors::run::AuthorsPredictor::new(
                model.net,
                &options.store,
                plain.clone(),
            );
            return Ok(Self::Authors(Box::new(p)));
        }
        // A run of any kind, labelled by the run's name.
        let (_cfg, model) =
            crate::inference::load_any_run(&options.store, &options.run, which, device)?;
        use burn::module::Module;
        Ok(Self::Trained(model.valid(), plain.clone()))
    }

    /// Predictions of chunk rows `rows` (keys `keys`), one per window.
    fn predict(
        &mut self,
        chunk: &Chunk,
        keys: &[WindowKey],
        rows: std::ops::Range<usize>,
        n: usize,
        run: &str,
    ) -> Result<Vec<MethodPrediction>> {
        match self {
            Self::Trained(model, plain) => {
                let batch =
                    HostBatch::from_chunk(chunk, rows, n).into_batch(n, STEP_FEATURES.len(), plain);
                model_predictions(model.forward(&batch), run)
            }
            Self::Authors(p) => authors_predictions(p, keys, run),
        }
    }
}

/// The authors' network's predictions of windows (inputs from `tracks`), in our frame.
fn authors_predictions(
    p: &mut crate::authors::run::AuthorsPredictor,
    keys: &[WindowKey],
    run: &str,
) -> Result<Vec<MethodPrediction>> {
    let anchors: Vec<crate::authors::run::WindowAnchor> = keys
        .iter()
        .map(|k| crate::authors::run::WindowAnchor {
            dataset: k.dataset.clone(),
            recording: k.recording.clone(),
            ego_id: k.ego_id,
            t0_frame: k.t0_frame,
            heading: k.heading,
        })
        .collect();
    p.predict(&anchors)?
        .into_iter()
        .zip(keys)
        .map(|(pred, k)| {
            let pred = pred.ok_or_else(|| {
                Error::Input(format!(
                    "{}: the ego's 16 history steps are not in tracks",
                    k.key()
                ))
            })?;
            Ok(MethodPrediction {
                method: run.to_string(),
                modes: (0..pred.mu.len())
                    .map(|m| ModePrediction {
                        mu: pred.mu[m].clone(),
                        probability: pred.probability[m],
                        spread: Some(pred.spread[m].clone()),
                    })
                    .collect(),
                horizon_weights: None,
            })
        })
        .collect()
}

/// The model's predictions of a batch on the host, one per window.
fn model_predictions(out: Prediction, run: &str) -> Result<Vec<MethodPrediction>> {
    let [b, c, t, _] = out.mu.dims();
    let mu = host(out.mu)?;
    let sigma = host(out.sigma)?;
    let rho = host(out.rho)?;
    let probs = host(out.log_probs.exp())?;
    let weights = match out.horizon_weights {
        Some(w) => Some(host(w)?),
        None => None,
    };
    Ok((0..b)
        .map(|i| {
            let modes = (0..c)
                .map(|m| {
                    let step = |s: usize| (i * c + m) * t + s;
                    ModePrediction {
                        mu: (0..t)
                            .map(|s| [mu[step(s) * 2] as f64, mu[step(s) * 2 + 1] as f64])
                            .collect(),
                        probability: probs[i * c + m] as f64,
                        spread: Some(
                            (0..t)
                                .map(|s| [sigma[step(s) * 2], sigma[step(s) * 2 + 1], rho[step(s)]])
                                .collect(),
                        ),
                    }
                })
                .collect();
            MethodPrediction {
                method: run.to_string(),
                modes,
                horizon_weights: weights
                    .as_ref()
                    .map(|w| std::array::from_fn(|h| w[i * 5 + h] as f64)),
            }
        })
        .collect())
}

/// What the evaluation gathers over the whole split besides the streamed rows.
struct Accumulator {
    summary: Summary,
    records: Vec<ProfileRecord>,
    /// The plot sample of each dataset (each dataset's plots are its own, so that a dataset
    /// evaluated later adds its plots without touching the others').
    samples: BTreeMap<String, PlotSample>,
    plot_capacity: usize,
    seed: u64,
    rs_idx: Option<usize>,
    ro_idx: Option<usize>,
}

impl Accumulator {
    /// Scores every method's prediction of chunk row `r` (the model's first) and records it
    /// in the rows, the summary, the figure data and the plot sample.
    fn add_window(
        &mut self,
        key: &WindowKey,
        chunk: &Chunk,
        r: usize,
        n: usize,
        preds: &[MethodPrediction],
        rows: &mut Rows,
    ) {
        let f = STEP_FEATURES.len();
        let truth = truth_of(chunk, r);
        let g = groups(key.collision_in_5s, key.collision_in_10s, &key.scenario);
        for (pi, p) in preds.iter().enumerate() {
            let modes: Vec<Vec<[f64; 2]>> = p.modes.iter().map(|m| m.mu.clone()).collect();
            let pr: Vec<f64> = p.modes.iter().map(|m| m.probability).collect();
            let wm = window_metrics(&modes, &pr, &truth);
            self.summary.add(&p.method, &key.dataset, &g, &wm);
            if pi == 0 {
                let collision = key.collision_in_10s;
                let sample =
                    self.samples
                        .entry(key.dataset.clone())
                        .or_insert_with(|| PlotSample {
                            capacity: self.plot_capacity,
                            seed: self.seed,
                            collision: BTreeMap::new(),
                            other: BTreeMap::new(),
                        });
                if let Some(h) = sample.wants(&key.key(), collision) {
                    let plot = window_plot(key, chunk, r, n, p, &wm);
                    sample.insert(h, collision, plot);
                }
                let last = &chunk.ego_hist(r)[(HISTORY_STEPS - 1) * f..HISTORY_STEPS * f];
                self.records.push(ProfileRecord {
                    ego: (key.dataset.clone(), key.recording.clone(), key.ego_id),
                    t0_s: key.t0_s,
                    subjective_risk: self.rs_idx.map_or(0.0, |i| last[i] as f64),
                    objective_risk: self.ro_idx.map_or(0.0, |i| last[i] as f64),
                    weights: p.horizon_weights,
                    groups: g.clone(),
                });
            }
            rows.add(r, key, p, wm);
        }
    }
}

/// The evaluation itself: every dataset of `datasets` in turn, copying the rows of those
/// `kept` from the earlier evaluation and computing the others from `files`, so that the files
/// equal a one-shot evaluation of them all. Returns the outputs (predictions first) and the
/// plots written.
fn evaluate(
    options: &EvalOptions,
    files: &WindowFiles,
    datasets: &[String],
    kept: &Kept,
    dir: &Path,
    config_json: &str,
) -> Result<(Vec<Output>, Vec<PathBuf>)> {
    let device = crate::device::device(&options.device)?;
    let plain = device.clone().without_autodiff();
    let mut model = EvalModel::load(options, &device, &plain)?;
    let n = files.neighbours;
    std::fs::create_dir_all(dir).map_err(|source| Error::io(dir.to_path_buf(), source))?;
    let write_options = WriteOptions {
        row_group_rows: 16 * 1024,
        config_json: config_json.to_string(),
        ..WriteOptions::default()
    };
    let pred_schema: SchemaRef = Arc::new(schema::predictions().schema());
    let metrics_schema: SchemaRef = Arc::new(schema::metrics().schema());
    let pred_path = dir.join("predictions.parquet");
    let metrics_path = dir.join("metrics.parquet");
    let mut acc = Accumulator {
        summary: Summary::default(),
        records: Vec::new(),
        samples: BTreeMap::new(),
        plot_capacity: if options.plots {
            options.plot_windows
        } else {
            0
        },
        seed: options.seed,
        rs_idx: step_feature_index("rs_total"),
        ro_idx: step_feature_index("ro_total"),
    };
    let columns: Vec<&str> = KEY_COLUMNS.iter().chain(&LOADER_COLUMNS).copied().collect();
    let store = rhp_schemas::store::Store::new(&options.store);
    let mut failure: Option<Error> = None;
    // Both files stream: a row group of windows at a time is in memory.
    let (pred_rows, metrics_rows) = write_stream(
        &pred_path,
        &pred_schema,
        &write_options,
        |p| p,
        |pred_sink| {
            let (m_rows, ()) = write_stream(
                &metrics_path,
                &metrics_schema,
                &write_options,
                |p| p,
                |metrics_sink| {
                    let mut step = || -> Result<()> {
                        for ds in datasets {
                            if kept.datasets.contains(ds) {
                                // Read before the rename: the earlier files are still in place.
                                copy_rows(
                                    &pred_path,
                                    &schema::predictions(),
                                    &pred_schema,
                                    ds,
                                    |b| pred_sink.write(b).map_err(Error::Store),
                                )?;
                                copy_rows(
                                    &metrics_path,
                                    &schema::metrics(),
                                    &metrics_schema,
                                    ds,
                                    |b| {
                                        add_metrics_rows(&mut acc.summary, b).map_err(|m| {
                                            Error::Read {
                                                path: metrics_path.clone(),
                                                message: m,
                                            }
                                        })?;
                                        metrics_sink.write(b).map_err(Error::Store)
                                    },
                                )?;
                                continue;
                            }
                            let ds_dir = store.windows_dir(ds);
                            let in_dir = |(_, p): &(usize, &PathBuf)| p.parent() == Some(&ds_dir);
                            for (k, path) in files.files.iter().enumerate().filter(in_dir) {
                                let read_err = |e: String| Error::Read {
                                    path: path.clone(),
                                    message: e,
                                };
                                let reader =
                                    files.read_columns(k, &columns, 4096, Some(&options.split))?;
                                for batch in reader {
                                    let batch = batch?;
                                    let keys = keys_of(&batch, &options.split).map_err(read_err)?;
                                    if keys.is_empty() {
                                        continue;
                                    }
                                    let chunk = Chunk::from_batch(&batch, &options.split, n)
                                        .map_err(read_err)?;
                                    let mut rows = Rows::default();
                                    for start in (0..chunk.rows).step_by(options.batch) {
                                        let end = (start + options.batch).min(chunk.rows);
                                        let model_preds = model.predict(
                                            &chunk,
                                            &keys[start..end],
                                            start..end,
                                            n,
                                            &options.run,
                                        )?;
                                        for (i, model_pred) in model_preds.into_iter().enumerate() {
                                            let r = start + i;
                                            let mut preds = vec![model_pred];
                                            preds.extend(options.baselines.iter().map(|bl| {
                                                MethodPrediction {
                                                    method: bl.name().to_string(),
                                                    modes: vec![ModePrediction {
                                                        mu: bl.predict(chunk.ego_hist(r)),
                                                        probability: 1.0,
                                                        spread: None,
                                                    }],
                                                    horizon_weights: None,
                                                }
                                            }));
                                            acc.add_window(
                                                &keys[r], &chunk, r, n, &preds, &mut rows,
                                            );
                                        }
                                    }
                                    pred_sink
                                        .write(&rows.predictions_batch(&keys, &pred_schema)?)?;
                                    metrics_sink
                                        .write(&rows.metrics_batch(&keys, &metrics_schema)?)?;
                                }
                            }
                        }
                        Ok(())
                    };
                    if let Err(e) = step() {
                        // Keep the stage's error (the schemas crate's closure type is its own).
                        let msg = e.to_string();
                        failure = Some(e);
                        return Err(rhp_schemas::Error::Usage(msg));
                    }
                    Ok(())
                },
            )?;
            Ok(m_rows)
        },
    )
    .map_err(|e| failure.take().unwrap_or(Error::Store(e)))?;
    let Accumulator {
        summary,
        records,
        samples,
        ..
    } = acc;
    if summary.cells.is_empty() {
        return Err(Error::Input(format!(
            "no `{}` windows in the windows files of run {}",
            options.split, options.run
        )));
    }
    let summary_rows = summary_rows(&summary);
    let summary_path = dir.join("summary.parquet");
    let s_rows = write_batches(
        &summary_path,
        &Arc::new(schema::summary().schema()),
        &[summary_batch(&summary_rows)?],
        &write_options,
    )?;
    let mut outputs = vec![
        Output {
            path: pred_path,
            rows: pred_rows,
        },
        Output {
            path: metrics_path,
            rows: metrics_rows,
        },
        Output {
            path: summary_path,
            rows: s_rows,
        },
    ];
    let windows: Vec<WindowPlot> = samples.into_values().flat_map(PlotSample::take).collect();
    let written = if options.plots {
        draw_plots(dir, &options.run, windows, &records, &kept.plots)?
    } else {
        Vec::new()
    };
    // The kept datasets' plots stay outputs of the unit (the runner removes unlisted ones).
    outputs.extend(kept.plots.iter().chain(&written).map(|p| Output {
        path: p.clone(),
        rows: 0,
    }));
    Ok((outputs, written))
}

/// Streams the rows of dataset `dataset` of an evaluation file `path` (checked against
/// `artifact` and its manifest record) to `each`, as batches of `schema`.
fn copy_rows(
    path: &Path,
    artifact: &rhp_schemas::artifact::Artifact,
    schema: &SchemaRef,
    dataset: &str,
    mut each: impl FnMut(&RecordBatch) -> Result<()>,
) -> Result<()> {
    let read_err = |e: String| Error::Read {
        path: path.to_path_buf(),
        message: e,
    };
    rhp_schemas::runtime::parquet_io::guard_decode(path, || -> Result<()> {
        let reader = rhp_schemas::runtime::parquet_io::open_checked(path, artifact)?
            .with_batch_size(16 * 1024)
            .build()
            .map_err(|e| read_err(e.to_string()))?;
        for batch in reader {
            let batch = batch.map_err(|e| read_err(e.to_string()))?;
            let ds = column::<StringArray>(&batch, "dataset").map_err(read_err)?;
            let mask = BooleanArray::from_iter(
                (0..batch.num_rows()).map(|r| Some(ds.value(r) == dataset)),
            );
            let rows = arrow::compute::filter_record_batch(&batch, &mask)
                .map_err(|e| read_err(e.to_string()))?;
            if rows.num_rows() == 0 {
                continue;
            }
            // The writer's schema (with its field metadata), the file's columns.
            let rows = RecordBatch::try_new(schema.clone(), rows.columns().to_vec())
                .map_err(|e| read_err(e.to_string()))?;
            each(&rows)?;
        }
        Ok(())
    })
}

/// Adds the windows of a `metrics` batch to the summary, as the evaluation that wrote them did.
fn add_metrics_rows(summary: &mut Summary, b: &RecordBatch) -> std::result::Result<(), String> {
    let s = |name: &str| column::<StringArray>(b, name);
    let f = |name: &str| column::<Float64Array>(b, name);
    let flag = |name: &str| column::<BooleanArray>(b, name);
    let i = |name: &str| column::<Int32Array>(b, name);
    let five = |names: [&str; 5]| -> std::result::Result<Vec<&Float64Array>, String> {
        names.iter().map(|n| f(n)).collect()
    };
    let (method, dataset, scenario) = (s("method")?, s("dataset")?, s("scenario")?);
    let (c5, c10) = (flag("collision_in_5s")?, flag("collision_in_10s")?);
    let (min_ade, min_fde) = (five(schema::MIN_ADE)?, five(schema::MIN_FDE)?);
    let (best_ade, best_fde) = (five(schema::BEST_MODE_ADE)?, five(schema::BEST_MODE_FDE)?);
    let top1 = five(schema::TOP1_ERROR)?;
    let (best_mode, top1_mode) = (i("best_mode")?, i("top1_mode")?);
    let at = |cols: &[&Float64Array], r: usize| -> [f64; 5] {
        std::array::from_fn(|h| cols[h].value(r))
    };
    for r in 0..b.num_rows() {
        let m = WindowMetrics {
            min_ade: at(&min_ade, r),
            min_fde: at(&min_fde, r),
            best_mode_ade: at(&best_ade, r),
            best_mode_fde: at(&best_fde, r),
            top1_error: at(&top1, r),
            best_mode: best_mode.value(r).max(0) as usize,
            top1_mode: top1_mode.value(r).max(0) as usize,
        };
        let g = groups(c5.value(r), c10.value(r), scenario.value(r));
        summary.add(method.value(r), dataset.value(r), &g, &m);
    }
    Ok(())
}

/// The summary cells as rows, sorted by method, dataset, group, horizon.
fn summary_rows(summary: &Summary) -> Vec<SummaryRow> {
    let mut rows = Vec::new();
    for ((method, dataset, group), cell) in &summary.cells {
        for convention in Convention::ALL {
            for (h, t) in HORIZONS_S.iter().enumerate() {
                rows.push(SummaryRow {
                    method: method.clone(),
                    dataset: dataset.clone(),
                    group: group.clone(),
                    convention,
                    windows: cell.windows,
                    horizon_s: *t,
                    min_ade_m: cell.min_ade(h, convention),
                    min_fde_m: cell.min_fde(h, convention),
                    rmse_m: cell.rmse(h),
                    rmse_best_mode_m: cell.rmse_best_mode(h),
                });
            }
        }
    }
    rows
}

fn summary_batch(rows: &[SummaryRow]) -> Result<RecordBatch> {
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| &r.method),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| &r.dataset),
        )),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.group))),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.convention.name()),
        )),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.windows as i64),
        )),
        Arc::new(Int32Array::from_iter_values(
            rows.iter().map(|r| r.horizon_s as i32),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.min_ade_m),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.min_fde_m),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.rmse_m),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.rmse_best_mode_m),
        )),
    ];
    RecordBatch::try_new(Arc::new(schema::summary().schema()), cols)
        .map_err(|e| Error::Internal(e.to_string()))
}

/// The summary rows of run `run`'s evaluation of `split` (an input error naming the file, and
/// the command that makes it, where there is none).
pub fn read_run_summary(store: &Path, run: &str, split: &str) -> Result<Vec<SummaryRow>> {
    let path = eval_dir(store, run, split).join("summary.parquet");
    let layout = rhp_schemas::store::Store::new(store);
    layout.require()?;
    if !layout.run(run).exists() && !path.exists() {
        return Err(layout.no_run(run).into());
    }
    if !path.exists() {
        return Err(Error::Input(format!(
            "{}: no evaluation (run rhp-eval --run {run} --split {split})",
            path.display()
        )));
    }
    read_summary(&path)
}

/// Reads `summary.parquet` back (schema checked).
pub fn read_summary(path: &Path) -> Result<Vec<SummaryRow>> {
    let mut rows = Vec::new();
    let bad = |m: String| Error::Read {
        path: path.to_path_buf(),
        message: m,
    };
    for b in rhp_schemas::runtime::parquet_io::read_checked(path, &schema::summary())? {
        let s = |name: &str| column::<StringArray>(&b, name).map_err(bad);
        let f = |name: &str| column::<Float64Array>(&b, name).map_err(bad);
        let (method, dataset, group) = (s("method")?, s("dataset")?, s("group")?);
        let convention = s("convention")?;
        let windows = column::<Int64Array>(&b, "windows").map_err(bad)?;
        let horizon = column::<Int32Array>(&b, "horizon_s").map_err(bad)?;
        let (ade, fde, rmse) = (f("min_ade_m")?, f("min_fde_m")?, f("rmse_m")?);
        let rmse_best = f("rmse_best_mode_m")?;
        for r in 0..b.num_rows() {
            let convention = Convention::parse(convention.value(r)).ok_or_else(|| {
                bad(format!(
                    "row {r}: unknown convention `{}`",
                    convention.value(r)
                ))
            })?;
            rows.push(SummaryRow {
                method: method.value(r).to_string(),
                dataset: dataset.value(r).to_string(),
                group: group.value(r).to_string(),
                convention,
                windows: windows.value(r).max(0) as u64,
                horizon_s: horizon.value(r).max(0) as usize,
                min_ade_m: ade.value(r),
                min_fde_m: fde.value(r),
                rmse_m: rmse.value(r),
                rmse_best_mode_m: rmse_best.value(r),
            });
        }
    }
    Ok(rows)
}

/// Draws the sampled windows, the weight box plots and one ego's profile into `dir/plots/`.
fn draw_plots(
    dir: &Path,
    run: &str,
    windows: Vec<WindowPlot>,
    records: &[ProfileRecord],
    kept: &[PathBuf],
) -> Result<Vec<PathBuf>> {
    let plots = dir.join("plots");
    // A new evaluation replaces the previous one's plots of the datasets it computed (its
    // window sample may differ) and keeps those of the datasets it kept.
    if plots.is_dir() {
        let entries =
            std::fs::read_dir(&plots).map_err(|source| Error::io(plots.clone(), source))?;
        for entry in entries {
            let path = entry
                .map_err(|source| Error::io(plots.clone(), source))?
                .path();
            if path.is_file() && !kept.contains(&path) {
                std::fs::remove_file(&path).map_err(|source| Error::io(path.clone(), source))?;
            }
        }
    }
    let mut written = Vec::new();
    for w in &windows {
        let stem = plots.join(format!("window-{}", w.key.replace('/', "_")));
        written.extend(plots::save(&stem, Figure::Window(w))?);
    }
    // Fig. 4: weights per group, one figure per dataset.
    if records.iter().any(|r| r.weights.is_some()) {
        let mut by_dataset: BTreeMap<&str, BTreeMap<&str, Vec<[f64; 5]>>> = BTreeMap::new();
        for r in records {
            if let Some(w) = r.weights {
                for g in r.groups.iter().filter(|g| *g != "all") {
                    by_dataset
                        .entry(r.ego.0.as_str())
                        .or_default()
                        .entry(g.as_str())
                        .or_default()
                        .push(w);
                }
            }
        }
        for (ds, groups) in by_dataset {
            let groups: Vec<WeightGroup> = groups
                .into_iter()
                .map(|(name, weights)| WeightGroup {
                    name: name.to_string(),
                    weights,
                })
                .collect();
            let title = format!("{run}: horizon-importance weights per group, {ds}");
            written.extend(plots::save(
                &plots.join(format!("horizon-weights-{ds}")),
                Figure::WeightBoxes(&title, &groups),
            )?);
        }
        // Fig. 5, one per dataset: the ego with the most windows among those with a collision
        // label (else any).
        // Per dataset: each ego's windows and whether one has a collision label.
        type Egos<'a> = BTreeMap<&'a (String, String, i64), (usize, bool)>;
        let mut egos: BTreeMap<&str, Egos> = BTreeMap::new();
        for r in records {
            let e = egos
                .entry(r.ego.0.as_str())
                .or_default()
                .entry(&r.ego)
                .or_default();
            e.0 += 1;
            e.1 |= r.groups.iter().any(|g| g == "collision_in_10s");
        }
        for (ds, egos) in egos {
            let Some((ego, _)) = egos
                .iter()
                .max_by_key(|(_, (count, collision))| (*collision, *count))
            else {
                continue;
            };
            let mut points: Vec<ProfilePoint> = records
                .iter()
                .filter(|r| &&r.ego == ego)
                .filter_map(|r| {
                    r.weights.map(|w| ProfilePoint {
                        t0_s: r.t0_s,
                        subjective_risk: r.subjective_risk,
                        objective_risk: r.objective_risk,
                        weights: w,
                    })
                })
                .collect();
            points.sort_by(|a, b| a.t0_s.total_cmp(&b.t0_s));
            let title = format!(
                "{run}: {}/{} ego {}: risk and horizon weights",
                ego.0, ego.1, ego.2
            );
            written.extend(plots::save(
                &plots.join(format!("ego-profile-{ds}")),
                Figure::Profile(&title, &points),
            )?);
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rhp_model::rhp::config::{OutputScales, RhpConfig};
    use rhp_model::rhp::form::{ModelForm, ModelKept};
    use rhp_schemas::risk::FieldParams;

    fn run_of(form: ModelForm) -> crate::run::TrainConfig {
        let model = RhpConfig::new(
            6,
            4,
            FieldParams::defaults_at(30.0, 1.9),
            OutputScales::ones(),
        )
        .with_form(form);
        crate::run::TrainConfig::new(
            model,
            rhp_model::loss::LossConfig::new(),
            vec!["highD".into()],
            "k".into(),
        )
    }

    /// An RHP run scores its best network unless its form keeps the last (the paper preset);
    /// `--checkpoint` overrides either.
    #[test]
    fn the_kept_model_of_the_form_is_the_default_checkpoint() {
        let options = EvalOptions::new(Path::new("store"), "r");
        let best = run_of(ModelForm::new());
        let last = run_of(ModelForm::new().with_model_kept(ModelKept::Last));
        assert_eq!(checkpoint_of(&options, &best), Checkpoint::Best);
        assert_eq!(checkpoint_of(&options, &last), Checkpoint::Last);
        let asked = EvalOptions {
            checkpoint: Some(Checkpoint::Best),
            ..options
        };
        assert_eq!(checkpoint_of(&asked, &last), Checkpoint::Best);
    }
}
