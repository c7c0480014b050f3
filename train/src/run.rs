//! A run's folder, `store/runs/RUN/`, apart from the loop that fills it: what is saved there,
//! how it is written (atomically) and read back (with the migrations of older runs).
//!
//! - `config.json`: the [`TrainConfig`] (model configuration with the training split's
//!   statistics, loss weights, optimiser settings, seed);
//! - `intentions.json`: the J x 5 x 4 intention endpoints the model was built with;
//! - `checkpoints/step-<S>/{model.bpk, optim.bpk, state.json}` and `checkpoints/latest.json`
//!   (the newest complete checkpoint; written last, atomically);
//! - `best/{model.bpk, state.json}`: the model with the lowest validation loss;
//! - `train_log.parquet`: one row per step (`kind = train`) and per validation (`kind = val`),
//!   schema [`rhp_schemas::runs::train_log`].
use crate::error::Error;

/// The crate's result (named so that `#[derive(Config)]`, which says `Result`, keeps serde's).
type Res<T> = crate::error::Result<T>;
use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use burn::config::Config;
use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::prelude::*;
use rhp_model::kind::{AnyModel, ModelKind};
use rhp_model::loss::LossConfig;
use rhp_model::rhp::RhpModel;
use rhp_model::rhp::config::RhpConfig;
use rhp_schemas::runtime::atomic::write_bytes_atomic;
use rhp_schemas::runtime::parquet_io::{WriteOptions, read_checked, write_batches};
use rhp_schemas::store::RunPaths;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Everything a run is configured with (saved as `config.json`).
#[derive(Config, Debug)]
pub struct TrainConfig {
    /// The RHP model (with the training split's statistics in it); for the other kinds, the
    /// statistics they are built from (input normalisation, output scales).
    pub model: RhpConfig,
    /// Loss weights.
    pub loss: LossConfig,
    /// Datasets whose windows the run trains on.
    pub datasets: Vec<String>,
    /// Name of the intentions (`store/intentions/<name>.parquet`).
    pub intentions: String,
    /// Epochs.
    #[config(default = 12)]
    pub epochs: usize,
    /// Windows per batch.
    #[config(default = 128)]
    pub batch: usize,
    /// Initial learning rate.
    #[config(default = 5e-4)]
    pub lr: f64,
    /// Factor applied to the learning rate after each epoch.
    #[config(default = 0.4)]
    pub lr_decay: f64,
    /// Gradient clipping bound (0 = off), applied as `grad_clip_scope` says.
    #[config(default = 5.0)]
    pub grad_clip: f32,
    /// What the clipping bound applies to: the global norm (PyTorch's `clip_grad_norm_`; over
    /// each clipping group of the authors' network), or each tensor on its own (Burn's
    /// clipping; runs from before the field read as this).
    #[config(default = "rhp_model::clip::ClipScope::Global")]
    pub grad_clip_scope: rhp_model::clip::ClipScope,
    /// Adam epsilon.
    #[config(default = 1e-8)]
    pub adam_epsilon: f32,
    /// Seed of the initialisation and the data order.
    #[config(default = 0)]
    pub seed: u64,
    /// A checkpoint every this many steps inside an epoch (0 = at epoch ends only).
    #[config(default = 0)]
    pub checkpoint_every: usize,
    /// Shuffle-buffer capacity (windows).
    #[config(default = 8192)]
    pub shuffle_buffer: usize,
    /// Windows the statistics were measured on at most.
    #[config(default = 200000)]
    pub stats_windows: usize,
    /// The network: `rhp`, or a learned baseline (`cs-lstm`, `s-lstm`). Runs from before the
    /// field read as `rhp`.
    #[config(default = "ModelKind::Rhp")]
    pub kind: ModelKind,
    /// The learned baseline's sizes (kinds `cs-lstm` and `s-lstm`).
    pub learned: Option<rhp_model::baselines::LearnedConfig>,
    /// The authors' network's settings (kind `authors`).
    pub authors: Option<rhp_model::authors::model::AuthorsTrainConfig>,
}

impl TrainConfig {
    /// Learning rate during `epoch` (0-based): `lr * lr_decay^epoch`.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr * self.lr_decay.powi(epoch as i32)
    }

    /// Checks the training settings and the model configuration.
    pub fn validate(&self) -> Res<()> {
        if self.epochs == 0 || self.batch == 0 {
            return Err(Error::Input("--epochs and --batch must be >= 1".into()));
        }
        if !(self.lr > 0.0 && self.lr.is_finite() && self.lr_decay > 0.0 && self.lr_decay <= 1.0) {
            return Err(Error::Input(format!(
                "--lr must be > 0 and --lr-decay in (0, 1] (got {} and {})",
                self.lr, self.lr_decay
            )));
        }
        if let Some(learned) = &self.learned {
            learned.validate().map_err(Error::Input)?;
        }
        let baseline = matches!(self.kind, ModelKind::CsLstm | ModelKind::SLstm);
        if baseline != self.learned.is_some() {
            return Err(Error::Input(format!(
                "a {} run needs `learned` sizes exactly when it is a learned baseline's",
                self.kind
            )));
        }
        if (self.kind == ModelKind::Authors) != self.authors.is_some() {
            return Err(Error::Input(format!(
                "a {} run needs the `authors` section exactly when it is an authors run",
                self.kind
            )));
        }
        self.model.validate().map_err(Error::Input)
    }

    /// The global clipping bound of a training step (None: no clipping, or per-tensor clipping
    /// inside the optimiser).
    pub fn global_clip(&self) -> Option<f64> {
        (self.grad_clip > 0.0 && self.grad_clip_scope == rhp_model::clip::ClipScope::Global)
            .then_some(f64::from(self.grad_clip))
    }

    /// The optimiser (Adam; with Burn's per-tensor clipping for runs of that scope).
    pub fn optimizer(&self) -> ModuleOptimizer {
        let clip = (self.grad_clip > 0.0
            && self.grad_clip_scope == rhp_model::clip::ClipScope::PerTensor)
            .then_some(GradientClippingConfig::Norm(self.grad_clip));
        AdamConfig::new()
            .with_epsilon(self.adam_epsilon)
            .with_grad_clipping(clip)
            .init()
    }
}

/// Where a run stands (`state.json` of a checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Epoch to continue in (0-based).
    pub epoch: usize,
    /// Batches of that epoch already trained on.
    pub batch_in_epoch: usize,
    /// Optimisation steps so far.
    pub step: u64,
    /// Learning rate of the epoch (the scheduler's state: `lr * lr_decay^epoch`).
    pub lr: f64,
    /// Best validation loss so far.
    pub best_val: Option<f64>,
    /// Epoch of the best validation loss.
    pub best_epoch: Option<usize>,
}

impl TrainState {
    /// The state of a run that has not trained yet.
    pub fn start(cfg: &TrainConfig) -> Self {
        Self {
            epoch: 0,
            batch_in_epoch: 0,
            step: 0,
            lr: cfg.lr,
            best_val: None,
            best_epoch: None,
        }
    }
}

/// Whether the risk-horizon profiler responds to the window, measured on a split: its
/// horizon-importance weights (per window, averaged over intentions and heads) and the
/// decoder's risk gate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProfilerStats {
    /// Mean over the decoder's layers of `tanh(g)`, the gate on the risk cross-attention
    /// (None without a gate).
    pub risk_gate: Option<f64>,
    /// Mean over windows of the entropy of the 5 horizon weights (nats; ln 5 = 1.609 is uniform).
    pub weight_entropy: Option<f64>,
    /// Standard deviation of each horizon's weight across windows, averaged over the horizons
    /// (0: every window gets the same weights).
    pub weight_spread: Option<f64>,
}

/// One row of `train_log.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    /// `train` (one step) or `val` (one validation pass).
    pub kind: &'static str,
    /// Step after which the row was taken.
    pub step: u64,
    /// Epoch (0-based).
    pub epoch: usize,
    /// Loss terms: total, coarse, nll, vel, ce.
    pub terms: [f64; 5],
    /// Learning rate.
    pub lr: f64,
    /// Training throughput of the step (windows/s; null for validation).
    pub samples_per_s: Option<f64>,
    /// Validation minADE over 5 s (m; null for training rows).
    pub min_ade_m: Option<f64>,
    /// Validation minFDE at 5 s (m; null for training rows).
    pub min_fde_m: Option<f64>,
    /// What the profiler did on the validation split (null for training rows and models
    /// without it).
    pub profiler: Option<ProfilerStats>,
}

pub(crate) fn write_log(path: &Path, rows: &[LogRow]) -> Res<()> {
    let schema = Arc::new(rhp_schemas::runs::train_log().schema());
    let fcol = |k: usize| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.terms[k]),
        ))
    };
    let opt = |f: fn(&LogRow) -> Option<f64>| -> ArrayRef {
        Arc::new(rows.iter().map(f).collect::<Float64Array>())
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.kind))),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.step as i64),
        )),
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.epoch as i64),
        )),
        fcol(0),
        fcol(1),
        fcol(2),
        fcol(3),
        fcol(4),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.lr))),
        opt(|r| r.samples_per_s),
        opt(|r| r.min_ade_m),
        opt(|r| r.min_fde_m),
        opt(|r| r.profiler.and_then(|p| p.risk_gate)),
        opt(|r| r.profiler.and_then(|p| p.weight_entropy)),
        opt(|r| r.profiler.and_then(|p| p.weight_spread)),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::Internal(e.to_string()))?;
    write_batches(path, &schema, &[batch], &WriteOptions::default())?;
    Ok(())
}

/// Reads `train_log.parquet` back (for resuming).
pub fn read_log(path: &Path) -> Res<Vec<LogRow>> {
    let mut rows = Vec::new();
    for b in read_checked(path, &rhp_schemas::runs::train_log())? {
        let s = |name: &str| {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<StringArray>().cloned())
        };
        let i = |name: &str| {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
        };
        let f = |name: &str| {
            b.column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned())
        };
        let bad = || Error::Read {
            path: path.to_path_buf(),
            message: "unexpected column types".into(),
        };
        let kind = s("kind").ok_or_else(bad)?;
        let step = i("step").ok_or_else(bad)?;
        let epoch = i("epoch").ok_or_else(bad)?;
        let names = [
            "loss",
            "loss_coarse",
            "loss_nll",
            "loss_vel",
            "loss_ce",
            "lr",
            "samples_per_s",
            "min_ade_m",
            "min_fde_m",
            "risk_gate",
            "weight_entropy",
            "weight_spread",
        ];
        let cols: Vec<Float64Array> = names
            .iter()
            .map(|n| f(n).ok_or_else(bad))
            .collect::<Res<_>>()?;
        let get = |c: &Float64Array, r: usize| (!c.is_null(r)).then(|| c.value(r));
        use arrow::array::Array;
        for r in 0..b.num_rows() {
            rows.push(LogRow {
                kind: if kind.value(r) == "val" {
                    "val"
                } else {
                    "train"
                },
                step: step.value(r) as u64,
                epoch: epoch.value(r) as usize,
                terms: [
                    cols[0].value(r),
                    cols[1].value(r),
                    cols[2].value(r),
                    cols[3].value(r),
                    cols[4].value(r),
                ],
                lr: cols[5].value(r),
                samples_per_s: get(&cols[6], r),
                min_ade_m: get(&cols[7], r),
                min_fde_m: get(&cols[8], r),
                profiler: (kind.value(r) == "val").then(|| ProfilerStats {
                    risk_gate: get(&cols[9], r),
                    weight_entropy: get(&cols[10], r),
                    weight_spread: get(&cols[11], r),
                }),
            });
        }
    }
    Ok(rows)
}

/// The files of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// `store/runs/RUN`.
    pub root: PathBuf,
}

impl RunDir {
    /// `store/runs/<run>`.
    pub fn new(store: &Path, run: &str) -> Self {
        Self {
            root: rhp_schemas::store::Store::new(store)
                .run_files(run)
                .root()
                .to_path_buf(),
        }
    }
    /// The run folder's file names, the contract's (`rhp_schemas::store::RunPaths`, which
    /// rhp-check reads too).
    fn files(&self) -> RunPaths {
        RunPaths::at(self.root.clone())
    }

    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.files().config()
    }

    /// Reads `config.json`. Model options added after a run was trained read with the value
    /// that run was trained with (not today's default), so older runs keep loading:
    /// `model.gated_risk_memory` is `false` where absent, `kind` is `rhp`, `grad_clip_scope`
    /// is `per-tensor`.
    pub fn read_config(&self) -> Res<TrainConfig> {
        let path = self.config();
        let bad = |e: String| Error::Input(format!("{}: {e}", path.display()));
        let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
        let mut value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if let Some(model) = value.get_mut("model").and_then(|m| m.as_object_mut()) {
            model
                .entry("gated_risk_memory")
                .or_insert(serde_json::Value::Bool(false));
            // Runs from before the model's form existed have the project's form.
            if !model.contains_key("form") {
                let form = serde_json::to_value(
                    rhp_model::rhp::form::ModelForm::new().with_horizon_norm(false),
                )
                .map_err(|e| bad(e.to_string()))?;
                model.insert("form".into(), form);
            }
            // Runs from before the horizon attention's LayerNorm existed have none, nor the
            // position MSE.
            if let Some(form) = model.get_mut("form").and_then(|f| f.as_object_mut()) {
                form.entry("horizon_norm")
                    .or_insert(serde_json::Value::Bool(false));
                form.entry("position_mse")
                    .or_insert(serde_json::Value::Bool(false));
                form.entry("risk_scale")
                    .or_insert(serde_json::Value::from("Linear"));
                form.entry("risk_bias")
                    .or_insert(serde_json::Value::Bool(false));
                form.entry("risk_entry")
                    .or_insert(serde_json::Value::from("Attention"));
                form.entry("mode_loss")
                    .or_insert(serde_json::Value::from("Best"));
                form.entry("padding_mask")
                    .or_insert(serde_json::Value::Bool(true));
                form.entry("input_scale")
                    .or_insert(serde_json::Value::from("ZScore"));
                form.entry("model_kept")
                    .or_insert(serde_json::Value::from("Best"));
            }
        }
        if let Some(loss) = value.get_mut("loss").and_then(|l| l.as_object_mut()) {
            loss.entry("ce_offset")
                .or_insert(serde_json::Value::from(0.0));
        }
        if let Some(run) = value.as_object_mut() {
            run.entry("kind").or_insert(serde_json::Value::from("rhp"));
            // Runs from before global-norm clipping were clipped per tensor (Burn's).
            run.entry("grad_clip_scope")
                .or_insert(serde_json::Value::from("per-tensor"));
        }
        serde_json::from_value(value).map_err(|e| bad(e.to_string()))
    }
    /// `intentions.json`.
    pub fn intentions(&self) -> PathBuf {
        self.files().intentions()
    }
    /// `train_log.parquet`.
    pub fn log(&self) -> PathBuf {
        self.files().log()
    }
    /// `checkpoints/`.
    pub fn checkpoints(&self) -> PathBuf {
        self.files().checkpoints()
    }
    /// `checkpoints/latest.json`.
    pub fn latest(&self) -> PathBuf {
        self.files().latest()
    }
    /// `best/`.
    pub fn best(&self) -> PathBuf {
        self.files().best()
    }
    /// `.lock`, the run's lock file.
    pub fn lock(&self) -> PathBuf {
        self.files().lock()
    }

    /// The newest complete checkpoint's folder, if any.
    pub fn latest_checkpoint(&self) -> Res<Option<PathBuf>> {
        let p = self.latest();
        if !p.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&p).map_err(|source| Error::io(p.clone(), source))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Checkpoint {
            path: p.clone(),
            message: e.to_string(),
        })?;
        let dir = v["dir"].as_str().ok_or_else(|| Error::Checkpoint {
            path: p.clone(),
            message: "no `dir`".into(),
        })?;
        // A folder of `checkpoints/` itself: a corrupted or hand-edited pointer is an error
        // naming this file, not a missing model somewhere else.
        let folder = self.checkpoints().join(dir);
        if !rhp_schemas::runs::is_checkpoint_name(dir) || !folder.is_dir() {
            return Err(Error::Checkpoint {
                path: p.clone(),
                message: format!("`dir` is `{dir}`, which is not a checkpoint folder of the run"),
            });
        }
        Ok(Some(folder))
    }
}

pub(crate) fn io<T>(path: &Path, r: std::io::Result<T>) -> Res<T> {
    r.map_err(|source| Error::io(path.to_path_buf(), source))
}

pub(crate) fn record_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Saves the intention endpoints [J, 5, 4] as JSON.
pub fn save_intentions(path: &Path, values: &[f32]) -> Res<()> {
    let json = serde_json::to_vec(values).map_err(|e| Error::Internal(e.to_string()))?;
    Ok(write_bytes_atomic(path, &json)?)
}

/// Loads the intention endpoints saved by [`save_intentions`] as a tensor [J, 5, 4].
pub fn load_intentions(path: &Path, device: &Device) -> Res<Tensor<3>> {
    let text = io(path, std::fs::read_to_string(path))?;
    let v: Vec<f32> = serde_json::from_str(&text).map_err(|e| record_err(path, e))?;
    let per = rhp_schemas::intentions::ENDPOINT_LEN;
    if !v.len().is_multiple_of(per) {
        return Err(record_err(path, "intentions must hold J x 5 x 4 values"));
    }
    let j = v.len() / per;
    Ok(Tensor::from_data(TensorData::new(v, [j, 5, 4]), device))
}

/// Writes one checkpoint (model, optimiser, state) and points `latest.json` at it; removes
/// older step checkpoints.
pub fn save_checkpoint<M: Module>(
    run: &RunDir,
    model: &M,
    optim: &ModuleOptimizer,
    state: &TrainState,
) -> Res<()> {
    let name = format!("step-{:09}", state.step);
    let dir = run.checkpoints().join(&name);
    io(&dir, std::fs::create_dir_all(&dir))?;
    let m = dir.join("model.bpk");
    model.clone().save_file(&m).map_err(|e| record_err(&m, e))?;
    let o = dir.join("optim.bpk");
    optim.save(&o).map_err(|e| record_err(&o, e))?;
    let s = dir.join("state.json");
    let json = serde_json::to_vec_pretty(state).map_err(|e| Error::Internal(e.to_string()))?;
    write_bytes_atomic(&s, &json)?;
    write_bytes_atomic(&run.latest(), format!("{{\"dir\": \"{name}\"}}").as_bytes())?;
    // Only the newest checkpoint is kept.
    for e in io(&run.checkpoints(), std::fs::read_dir(run.checkpoints()))?.flatten() {
        let p = e.path();
        if p.is_dir() && p.file_name().is_some_and(|f| f != name.as_str()) {
            let _ = std::fs::remove_dir_all(&p);
        }
    }
    Ok(())
}

/// Runs `f` (a read of the Burn record or configuration at `path`) and turns a panic into an
/// error naming `path`: Burn's constructors and record loaders panic on some corrupt input (an
/// odd `d_model` or sizes that do not fit the intentions in a hand-edited `config.json`; an
/// optimiser record whose tensors lost their parameter ids), found by the checkpoint fuzz
/// driver. `what` says what was being done.
pub fn guard_record<T>(path: &Path, what: &str, f: impl FnOnce() -> Res<T>) -> Res<T> {
    rhp_schemas::runtime::guard::catch_panic(f).unwrap_or_else(|message| {
        Err(Error::Checkpoint {
            path: path.to_path_buf(),
            message: format!("{what}: {message}"),
        })
    })
}

/// Builds a model from a run's configuration; a panic of the module constructors is an error
/// naming the configuration file ([`guard_record`]).
pub fn build_from_config<M>(config: &Path, build: impl FnOnce() -> M) -> Res<M> {
    guard_record(config, "the configuration does not build a model", || {
        Ok(build())
    })
}

/// `model` loaded from the Burn record at `path`; a corrupt record is an error naming it,
/// whether Burn returns one or panics.
pub fn load_model_record<M: Module>(model: M, path: &Path) -> Res<M> {
    guard_record(path, "not a readable model record", || {
        model.try_load_file(path).map_err(|e| record_err(path, e))
    })
}

/// Loads a checkpoint folder into a freshly built model and optimiser (`config` is the run's
/// configuration file, named by the error when `cfg` builds no model).
pub fn load_checkpoint(
    dir: &Path,
    cfg: &TrainConfig,
    intentions: Tensor<3>,
    device: &Device,
) -> Res<(RhpModel, ModuleOptimizer, TrainState)> {
    let config = dir.parent().and_then(Path::parent).map_or_else(
        || dir.join(rhp_schemas::store::RUN_CONFIG),
        |run| RunPaths::at(run).config(),
    );
    let model = build_from_config(&config, || cfg.model.init(intentions, device))?;
    load_checkpoint_into(dir, cfg, model)
}

/// Loads a checkpoint folder into `model` (freshly built, of the run's kind) and a fresh
/// optimiser.
pub fn load_checkpoint_into<M: Module>(
    dir: &Path,
    cfg: &TrainConfig,
    model: M,
) -> Res<(M, ModuleOptimizer, TrainState)> {
    let m = dir.join("model.bpk");
    let model = load_model_record(model, &m)?;
    let o = dir.join("optim.bpk");
    let optim = guard_record(&o, "not a readable optimiser record", || {
        cfg.optimizer().load(&o).map_err(|e| record_err(&o, e))
    })?;
    let s = dir.join("state.json");
    let text = io(&s, std::fs::read_to_string(&s))?;
    let state = serde_json::from_str(&text).map_err(|e| record_err(&s, e))?;
    Ok((model, optim, state))
}

/// The baseline sizes of a run of `kind` (an error for RHP runs and for baselines without).
fn learned(cfg: &TrainConfig) -> Res<&rhp_model::baselines::LearnedConfig> {
    cfg.learned.as_ref().ok_or_else(|| {
        Error::Input(format!(
            "run of kind {} without its `learned` configuration",
            cfg.kind
        ))
    })
}

/// A freshly initialised network of the run's kind (seeded by the caller); `intentions`
/// [J, 5, 4] for the RHP model.
pub fn init_model(cfg: &TrainConfig, intentions: Tensor<3>, device: &Device) -> Res<AnyModel> {
    let stats = || rhp_model::baselines::RunStatistics::of(&cfg.model);
    Ok(match cfg.kind {
        ModelKind::Rhp => AnyModel::Rhp(cfg.model.init(intentions, device)),
        ModelKind::CsLstm => AnyModel::CsLstm(learned(cfg)?.init_cs_lstm(&stats(), device)),
        ModelKind::SLstm => AnyModel::SLstm(learned(cfg)?.init_s_lstm(&stats(), device)),
        ModelKind::Authors => {
            return Err(Error::Internal(
                "the authors' network is built by rhp_train::authors::train, not init_model".into(),
            ));
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A panic inside a record read (Burn's loaders panic on some corrupt records) is an
    /// error naming the file and saying what was being read.
    #[test]
    fn a_panicking_record_read_is_an_error_naming_the_file() {
        let path = Path::new("runs/r/checkpoints/step-1/optim.bpk");
        let err = guard_record::<()>(path, "not a readable optimiser record", || {
            panic!("Optimizer record tensors should carry a parameter id.")
        })
        .unwrap_err();
        let text = err.to_string();
        assert!(text.contains("optim.bpk"), "{text}");
        assert!(
            text.contains("not a readable optimiser record: Optimizer record"),
            "{text}"
        );
        assert_eq!(guard_record(path, "x", || Ok(3)).unwrap(), 3);
    }
    use rhp_model::rhp::config::{OutputScales, RhpConfig};
    use rhp_schemas::risk::FieldParams;

    #[test]
    fn latest_checkpoint_pointing_elsewhere_is_an_error_naming_latest_json() {
        // A regression of the checkpoint fuzz driver (docs/fuzz.md): `{"dir": "NaN"}` gave an
        // error naming only `checkpoints/NaN/model.bpk`, a file the user never had.
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path(), "r");
        std::fs::create_dir_all(run.checkpoints().join("step-000000002")).unwrap();
        std::fs::write(dir.path().join("runs/outside"), b"").unwrap();
        for bad in ["NaN", "../outside", "step-000000002/..", "/tmp", ""] {
            std::fs::write(run.latest(), format!("{{\"dir\": \"{bad}\"}}")).unwrap();
            let err = run.latest_checkpoint().unwrap_err().to_string();
            assert!(
                err.contains(&run.latest().display().to_string())
                    && err.contains("not a checkpoint folder"),
                "{bad}: {err}"
            );
        }
        std::fs::write(run.latest(), r#"{"dir": "step-000000002"}"#).unwrap();
        assert_eq!(
            run.latest_checkpoint().unwrap(),
            Some(run.checkpoints().join("step-000000002"))
        );
    }

    #[test]
    fn run_configs_from_before_the_risk_gate_read_as_ungated() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path(), "r");
        std::fs::create_dir_all(&run.root).unwrap();
        let model = RhpConfig::new(
            6,
            4,
            FieldParams::defaults_at(30.0, 1.9),
            OutputScales::ones(),
        );
        assert!(model.gated_risk_memory, "new runs are gated");
        let cfg = TrainConfig::new(model, LossConfig::new(), vec!["highD".into()], "k".into());
        cfg.save(run.config()).unwrap();
        assert!(run.read_config().unwrap().model.gated_risk_memory);

        let mut old: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.config()).unwrap()).unwrap();
        old["model"]
            .as_object_mut()
            .unwrap()
            .remove("gated_risk_memory");
        old["model"].as_object_mut().unwrap().remove("form");
        // Nor a model kind: those were RHP runs; nor a clipping scope, nor the loss's offset.
        assert!(old.as_object_mut().unwrap().remove("kind").is_some());
        assert!(
            old.as_object_mut()
                .unwrap()
                .remove("grad_clip_scope")
                .is_some()
        );
        assert!(
            old["loss"]
                .as_object_mut()
                .unwrap()
                .remove("ce_offset")
                .is_some()
        );
        std::fs::write(run.config(), old.to_string()).unwrap();
        let read = run.read_config().unwrap();
        assert!(!read.model.gated_risk_memory);
        let old_form = rhp_model::rhp::form::ModelForm::new().with_horizon_norm(false);
        assert_eq!(read.model.form, old_form);
        assert_eq!(read.kind, ModelKind::Rhp);
        assert_eq!(read.grad_clip_scope, rhp_model::clip::ClipScope::PerTensor);
        assert_eq!(read.loss.ce_offset, 0.0);
        assert_eq!(cfg.grad_clip_scope, rhp_model::clip::ClipScope::Global);
        assert_eq!(read.epochs, cfg.epochs);
        // A form from before the horizon attention's LayerNorm: the rest kept, the norm off.
        let mut form =
            serde_json::to_value(rhp_model::rhp::form::ModelForm::new().with_causal_decoder(true))
                .unwrap();
        form.as_object_mut().unwrap().remove("horizon_norm");
        // Nor the padding mask, input scale and kept model switches: those runs had the
        // project's side of each.
        for key in ["padding_mask", "input_scale", "model_kept"] {
            assert!(form.as_object_mut().unwrap().remove(key).is_some(), "{key}");
        }
        old["model"]["form"] = form;
        std::fs::write(run.config(), old.to_string()).unwrap();
        let read = run.read_config().unwrap();
        assert_eq!(
            read.model.form,
            rhp_model::rhp::form::ModelForm::new()
                .with_causal_decoder(true)
                .with_horizon_norm(false)
        );

        std::fs::write(run.config(), "{ not json").unwrap();
        let err = run.read_config().unwrap_err().to_string();
        assert!(err.contains("config.json"), "{err}");
    }
}
