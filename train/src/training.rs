//! The training loop: Adam, per-epoch learning-rate decay, gradient clipping, validation
//! after each epoch, checkpoints (model, optimiser, scheduler and data position) and resume;
//! the run folder it writes is [`crate::run`].
use crate::data::{StreamOptions, WindowFiles};
use crate::error::Error;

/// The crate's result (named so that `#[derive(Config)]`, which says `Result`, keeps serde's).
type Res<T> = crate::error::Result<T>;
use crate::run::{
    LogRow, ProfilerStats, RunDir, TrainConfig, TrainState, io, read_log, record_err,
    save_checkpoint, write_log,
};
use burn::optim::{GradientsParams, ModuleOptimizer, MultiGradientsParams};
use burn::prelude::*;
use rhp_model::Batch;
use rhp_model::kind::{LossContext, Trainable};
use rhp_model::loss::LossConfig;
use rhp_schemas::runtime::atomic::write_bytes_atomic;
use serde::Serialize;
use std::time::Instant;

/// What one optimisation step needs besides the model, the optimiser and the batch.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// Learning rate.
    pub lr: f64,
    /// Loss weights.
    pub loss: &'a LossConfig,
    /// Epoch (0-based) the step belongs to.
    pub epoch: usize,
    /// Clip the gradients to this global L2 norm ([`Trainable::clip_gradients`]); `None`
    /// for no clipping here (none at all, or Burn's per-tensor clipping inside the optimiser).
    pub clip: Option<f64>,
}

impl<'a> Step<'a> {
    /// A step at `lr` with `loss` in epoch 0, without clipping.
    pub fn new(lr: f64, loss: &'a LossConfig) -> Self {
        Self {
            lr,
            loss,
            epoch: 0,
            clip: None,
        }
    }

    /// The step of a run of `cfg` in `epoch` (its learning rate, weights and clipping).
    pub fn of(cfg: &'a TrainConfig, epoch: usize) -> Self {
        Self {
            lr: cfg.lr_at(epoch),
            loss: &cfg.loss,
            epoch,
            clip: cfg.global_clip(),
        }
    }

    fn context(&self) -> LossContext<'a> {
        LossContext {
            weights: self.loss,
            epoch: self.epoch,
        }
    }
}

/// One optimisation step on `batch`: returns the updated model and the loss terms before the
/// step (total, coarse, nll, vel, ce).
pub fn train_step<M: Trainable>(
    model: M,
    optim: &mut ModuleOptimizer,
    batch: &Batch,
    step: &Step<'_>,
) -> (M, [f64; 5]) {
    // The whole step (forward, backward, optimiser) on a pool thread on Flex: see
    // `fused::in_pool`.
    rhp_model::rhp::layers::in_pool_on_flex(&batch.hist, move || {
        let out = model.predict(batch);
        let terms = model.loss(&out, batch, step.context());
        let values = terms.values();
        let mut grads = GradientsParams::from_grads(terms.total.backward(), &model);
        if let Some(max) = step.clip {
            model.clip_gradients(&mut grads, max);
        }
        (optim.step(step.lr, model, grads), values)
    })
}

/// Valid (agent, horizon) pairs of a batch: the count [`rhp_model::loss::coarse_loss`] averages
/// over (ego and neighbours present at t0, with a ground-truth endpoint).
fn coarse_pairs(batch: &Batch) -> f64 {
    let valid = batch.endpoints_valid.clone().bool_and(
        batch
            .agent_valid()
            .unsqueeze_dim::<3>(2)
            .expand(batch.endpoints_valid.dims()),
    );
    valid.float().sum().into_scalar::<f32>() as f64
}

/// One data-parallel optimisation step: `shards[i]`, a part of one batch, on `devices[i]`, each
/// on its own thread with a replica of `model`; the gradients meet in Burn's multi-device
/// optimiser step ([`ModuleOptimizer::step_multi`], which sums them and updates each parameter
/// on one of the devices), and the updated model returns to `devices[0]`. Returns the model and
/// the loss terms of the whole batch, as [`train_step`] does.
///
/// Each shard's loss is weighted by its share of what the batch's loss averages over, the
/// windows for the per-window terms and the valid (agent, horizon) pairs for the coarse term,
/// so that the summed gradients are those of the whole batch on one device.
pub fn train_step_multi<M: Trainable>(
    model: M,
    optim: &mut ModuleOptimizer,
    shards: &[Batch],
    devices: &[Device],
    step: &Step<'_>,
) -> Res<(M, [f64; 5])> {
    if shards.is_empty() || shards.len() > devices.len() {
        return Err(Error::Internal(format!(
            "{} shards for {} devices",
            shards.len(),
            devices.len()
        )));
    }
    let windows: usize = shards.iter().map(Batch::len).sum();
    let pairs: Vec<f64> = shards.iter().map(coarse_pairs).collect();
    let all_pairs: f64 = pairs.iter().sum();
    let g1 = step.loss.g1;
    let ctx = step.context();
    let results = std::thread::scope(|scope| {
        let handles: Vec<_> = shards
            .iter()
            .zip(devices)
            .zip(&pairs)
            .map(|((shard, device), p)| {
                let replica = model.clone().fork(device);
                let w = shard.len() as f64 / windows as f64;
                let c = if all_pairs > 0.0 { p / all_pairs } else { 0.0 };
                scope.spawn(move || {
                    rhp_model::rhp::layers::in_pool_on_flex(&shard.hist, move || {
                        let pred = replica.predict(shard);
                        let terms = replica.loss(&pred, shard, ctx);
                        let values = terms.values();
                        // total = g1 coarse + (the per-window terms).
                        let coarse = terms.coarse.mul_scalar(g1);
                        let weighted =
                            coarse.clone().mul_scalar(c) + (terms.total - coarse).mul_scalar(w);
                        let grads = GradientsParams::from_grads(weighted.backward(), &replica);
                        (grads, device.clone(), values, w, c)
                    })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join()).collect::<Vec<_>>()
    });
    let mut grads = MultiGradientsParams::default();
    let mut terms = [0.0; 5];
    for r in results {
        let (g, device, v, w, c) =
            r.map_err(|_| Error::Internal("a data-parallel shard's step panicked".into()))?;
        terms[0] += g1 * v[1] * c + (v[0] - g1 * v[1]) * w;
        terms[1] += v[1] * c;
        for k in 2..5 {
            terms[k] += v[k] * w;
        }
        grads.grads.push((g, device));
    }
    let model = match step.clip {
        // A global norm is that of the whole batch's gradient: the shards' gradients are
        // added on the first device, clipped, and applied there.
        Some(max) => {
            let parts = grads.grads.into_iter().map(|(g, _)| g).collect();
            let home = devices[0].clone().without_autodiff();
            let mut sum = rhp_model::clip::sum_on(parts, &model, &home);
            model.clip_gradients(&mut sum, max);
            optim.step(step.lr, model, sum)
        }
        None => optim.step_multi(step.lr, model, grads).fork(&devices[0]),
    };
    Ok((model, terms))
}

/// Running sums of the horizon weights of a split, for [`ProfilerStats`].
#[derive(Debug, Clone, Default)]
struct WeightSums {
    windows: usize,
    entropy: f64,
    sum: [f64; 5],
    sum_sq: [f64; 5],
}

impl WeightSums {
    /// Adds the weights [B, 5] of one batch (row-major host values).
    fn add(&mut self, weights: &[f32]) {
        for w in weights.chunks_exact(5) {
            self.windows += 1;
            for (h, v) in w.iter().enumerate() {
                let v = f64::from(*v);
                if v > 0.0 {
                    self.entropy -= v * v.ln();
                }
                self.sum[h] += v;
                self.sum_sq[h] += v * v;
            }
        }
    }

    /// (mean entropy, mean over horizons of the standard deviation across windows).
    fn finish(&self) -> Option<(f64, f64)> {
        (self.windows > 0).then(|| {
            let n = self.windows as f64;
            let spread = (0..5)
                .map(|h| {
                    let mean = self.sum[h] / n;
                    (self.sum_sq[h] / n - mean * mean).max(0.0).sqrt()
                })
                .sum::<f64>()
                / 5.0;
            (self.entropy / n, spread)
        })
    }
}

/// Validation of a model on a split: mean loss terms and minADE / minFDE over its windows.
#[derive(Debug, Clone, PartialEq)]
pub struct Validation {
    /// Windows.
    pub windows: usize,
    /// Mean loss terms.
    pub terms: [f64; 5],
    /// minADE over 5 s (m).
    pub min_ade_m: f64,
    /// minFDE at 5 s (m).
    pub min_fde_m: f64,
    /// What the profiler did on the split.
    pub profiler: ProfilerStats,
}

/// Evaluates `model` (its inference copy) on `split` with the loss of `epoch`; `None` when
/// the split has no window.
pub fn validate<M: Trainable>(
    model: &M,
    files: &WindowFiles,
    cfg: &TrainConfig,
    split: &str,
    epoch: usize,
    device: &Device,
) -> Res<Option<Validation>> {
    let model = model.valid();
    let device = device.clone().without_autodiff();
    let mut stream = files.stream(StreamOptions {
        split: split.into(),
        batch: cfg.batch,
        shuffle_buffer: cfg.batch,
        seed: cfg.seed,
        epoch: 0,
        prefetch: 2,
        shuffle: false,
        keep_last: true,
    });
    let (mut n, mut terms, mut ade, mut fde) = (0usize, [0.0; 5], 0.0, 0.0);
    let mut weights = WeightSums::default();
    let ctx = LossContext {
        weights: &cfg.loss,
        epoch,
    };
    while let Some(batch) = stream.next_batch(&device)? {
        model.check_batch(&batch)?;
        let b = batch.len() as f64;
        let pred = model.predict(&batch);
        if let Some(w) = model.horizon_weights(&pred) {
            let host = w
                .to_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .map_err(|e| Error::Internal(format!("horizon weights off the device: {e:?}")))?;
            weights.add(&host);
        }
        let t = model.loss(&pred, &batch, ctx).values();
        let (a, f) =
            crate::metrics::min_ade_fde_of(&model.position_means(&pred, &batch), &batch.ego_future);
        for k in 0..5 {
            terms[k] += t[k] * b;
        }
        ade += a * b;
        fde += f * b;
        n += batch.len();
    }
    if n == 0 {
        return Ok(None);
    }
    let w = n as f64;
    let spread = weights.finish();
    Ok(Some(Validation {
        windows: n,
        terms: terms.map(|t| t / w),
        min_ade_m: ade / w,
        min_fde_m: fde / w,
        profiler: ProfilerStats {
            risk_gate: model.risk_gate(),
            weight_entropy: spread.map(|s| s.0),
            weight_spread: spread.map(|s| s.1),
        },
    }))
}

/// What a finished `train` call reports.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Steps done in total.
    pub steps: u64,
    /// Epochs completed.
    pub epochs: usize,
    /// Steps done by this call.
    pub steps_this_call: u64,
    /// Best validation loss and its epoch.
    pub best_val: Option<f64>,
    /// Epoch of the best validation loss.
    pub best_epoch: Option<usize>,
    /// Last validation minADE (m).
    pub last_min_ade_m: Option<f64>,
    /// Mean training throughput of this call (windows/s).
    pub samples_per_s: f64,
    /// Seconds.
    pub seconds: f64,
}

/// How training shows its progress on stderr, beside the line after each epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Progress {
    /// Nothing between the epochs' lines (library use, tests).
    #[default]
    Off,
    /// A progress bar with the epoch's steps, its total and an ETA (for a terminal).
    Bar,
    /// A line every tenth of an epoch or every [`PROGRESS_EVERY_S`] seconds, whichever comes
    /// first, with the step, the total, windows/s and the ETA (for a log file or a pipe).
    Lines,
}

/// The longest wait between two progress lines ([`Progress::Lines`]), in seconds.
pub const PROGRESS_EVERY_S: f64 = 30.0;

/// Options of [`train`] that are not part of the saved configuration.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Stop after this many steps of this call (a test's stand-in for a killed run).
    pub max_steps: Option<u64>,
    /// How progress shows on stderr.
    pub progress: Progress,
}

/// `seconds` as `H:MM:SS` (one width for any duration below 10 hours, so that lines align).
///
/// ```
/// use rhp_train::training::clock;
/// assert_eq!(clock(0.4), "0:00:00");
/// assert_eq!(clock(3725.6), "1:02:06");
/// ```
pub fn clock(seconds: f64) -> String {
    let s = if seconds.is_finite() {
        seconds.max(0.0).round() as u64
    } else {
        0
    };
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// Where an epoch stands, for its progress line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochProgress {
    /// The epoch (0-based).
    pub epoch: usize,
    /// The run's epochs.
    pub epochs: usize,
    /// Steps done in this epoch (a resumed epoch's earlier steps included).
    pub step: u64,
    /// Steps of an epoch.
    pub total: u64,
    /// Steps of this epoch done by this call (those timed).
    pub steps_timed: u64,
    /// Windows of the timed steps.
    pub windows_timed: usize,
    /// Wall seconds of the timed steps (data loading included).
    pub seconds: f64,
}

impl EpochProgress {
    /// Whether a progress line is due after this step: at every tenth of the epoch (and its
    /// end), or when `since_last_s` seconds passed since the last line.
    pub fn line_due(&self, since_last_s: f64) -> bool {
        let tenth = self.total.div_ceil(10).max(1);
        self.step == self.total
            || self.step.is_multiple_of(tenth)
            || since_last_s >= PROGRESS_EVERY_S
    }

    /// The progress line: step of total, windows/s and the ETA of the epoch and of the run
    /// (training steps at this epoch's pace; validation passes not counted).
    ///
    /// ```
    /// use rhp_train::training::EpochProgress;
    /// let p = EpochProgress {
    ///     epoch: 0, epochs: 3, step: 25, total: 100,
    ///     steps_timed: 25, windows_timed: 400, seconds: 10.0,
    /// };
    /// assert_eq!(
    ///     p.line(),
    ///     "train: epoch 1/3 step 25/100, 40.0 windows/s, ETA 0:00:30 (epoch), 0:01:50 (run)"
    /// );
    /// ```
    pub fn line(&self) -> String {
        let per_step = self.seconds / self.steps_timed.max(1) as f64;
        let left = self.total.saturating_sub(self.step);
        let later = self.total * self.epochs.saturating_sub(self.epoch + 1) as u64;
        format!(
            "train: epoch {}/{} step {}/{}, {:.1} windows/s, ETA {} (epoch), {} (run)",
            self.epoch + 1,
            self.epochs,
            self.step,
            self.total,
            self.windows_timed as f64 / self.seconds.max(1e-9),
            clock(left as f64 * per_step),
            clock((left + later) as f64 * per_step)
        )
    }
}

/// Trains (or resumes) the run in `run` on `files` from `start` (a fresh model and optimiser,
/// or a loaded checkpoint) and returns the final model with a summary.
pub fn train<M: Trainable>(
    run: &RunDir,
    cfg: &TrainConfig,
    files: &WindowFiles,
    start: (M, ModuleOptimizer, TrainState),
    device: &Device,
    opts: &TrainOptions,
) -> Res<(M, TrainSummary)> {
    train_on(run, cfg, files, start, std::slice::from_ref(device), opts)
}

/// [`train`] data-parallel on `devices` (the model on `devices[0]`, where validation and
/// checkpoints happen): each batch is split into one shard per device
/// ([`train_step_multi`]). The batches, their order and the checkpoints are those of a run on
/// one device, so a run resumes on any number of devices.
pub fn train_on<M: Trainable>(
    run: &RunDir,
    cfg: &TrainConfig,
    files: &WindowFiles,
    start: (M, ModuleOptimizer, TrainState),
    devices: &[Device],
    opts: &TrainOptions,
) -> Res<(M, TrainSummary)> {
    let Some(device) = devices.first() else {
        return Err(Error::Input("no training device".into()));
    };
    let (mut model, mut optim, mut state) = start;
    let mut log = if state.step > 0 && run.log().exists() {
        let mut rows = read_log(&run.log())?;
        rows.retain(|r| r.step <= state.step && !(r.kind == "val" && r.epoch >= state.epoch));
        rows
    } else {
        Vec::new()
    };
    // Constant velocity on the validation windows, for the warning on a model that does worse
    // than extrapolating the history (measured once: the windows do not change).
    let cv = if state.epoch < cfg.epochs {
        crate::kinematic::constant_velocity_ade(files, "val")?
    } else {
        None
    };
    // Steps of an epoch (the loader drops a last partial batch), for the progress's total.
    let steps_per_epoch = if opts.progress == Progress::Off || state.epoch >= cfg.epochs {
        0
    } else {
        (files.split_rows("train")? / cfg.batch.max(1)) as u64
    };
    let t0 = Instant::now();
    let mut steps_this_call = 0u64;
    let mut samples = 0usize;
    let mut train_secs = 0.0;
    let mut last_ade = None;
    while state.epoch < cfg.epochs {
        let epoch = state.epoch;
        let lr = cfg.lr_at(epoch);
        state.lr = lr;
        let mut stream = files.stream(StreamOptions {
            split: "train".into(),
            batch: cfg.batch,
            shuffle_buffer: cfg.shuffle_buffer,
            seed: cfg.seed,
            epoch,
            prefetch: 4,
            shuffle: true,
            keep_last: false,
        });
        stream.skip(state.batch_in_epoch)?;
        let bar = if opts.progress == Progress::Bar {
            indicatif::ProgressBar::new(steps_per_epoch)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "epoch {prefix} [{bar:30}] {pos}/{len} steps, ETA {eta} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_prefix(format!("{}/{}", epoch + 1, cfg.epochs));
        bar.set_position(state.batch_in_epoch as u64);
        let mut running = None::<f64>;
        let epoch_start = Instant::now();
        let mut last_line = Instant::now();
        let (mut epoch_steps, mut epoch_windows) = (0u64, 0usize);
        loop {
            if opts.max_steps.is_some_and(|m| steps_this_call >= m) {
                bar.finish_and_clear();
                return finish(
                    model,
                    state,
                    steps_this_call,
                    samples,
                    train_secs,
                    t0,
                    last_ade,
                );
            }
            let Some(shards) = stream.next_shards(devices)? else {
                break;
            };
            let windows: usize = shards.iter().map(Batch::len).sum();
            let ts = Instant::now();
            let step = Step::of(cfg, epoch);
            for shard in &shards {
                model.check_batch(shard)?;
            }
            // A network that draws at random in training (the authors' dropout) draws from the
            // run's seed and the step alone, so a resumed run draws what the uninterrupted one
            // draws. (Only then: the device's generator is shared by the process, and other
            // networks draw their lazily initialised parameters from it.)
            if model.draws_in_training() {
                let draw = cfg.seed
                    ^ state
                        .step
                        .wrapping_add(1)
                        .wrapping_mul(0x9E37_79B9_7F4A_7C15);
                for d in devices {
                    d.seed(draw);
                }
            }
            let (m, terms) = match shards.as_slice() {
                [batch] => train_step(model, &mut optim, batch, &step),
                _ => train_step_multi(model, &mut optim, &shards, devices, &step)?,
            };
            model = m;
            if !terms[0].is_finite() {
                return Err(Error::Internal(format!(
                    "non-finite loss at step {} (epoch {epoch}): {terms:?}; lower --lr",
                    state.step
                )));
            }
            let secs = ts.elapsed().as_secs_f64();
            train_secs += secs;
            samples += windows;
            state.step += 1;
            state.batch_in_epoch += 1;
            steps_this_call += 1;
            running = Some(running.map_or(terms[0], |r| 0.98 * r + 0.02 * terms[0]));
            epoch_steps += 1;
            epoch_windows += windows;
            let wall = epoch_start.elapsed().as_secs_f64();
            bar.inc(1);
            bar.set_message(format!(
                "loss {:.4}, lr {lr:.2e}, {:.1} windows/s",
                running.unwrap_or(0.0),
                epoch_windows as f64 / wall.max(1e-9)
            ));
            if opts.progress == Progress::Lines {
                let progress = EpochProgress {
                    epoch,
                    epochs: cfg.epochs,
                    step: state.batch_in_epoch as u64,
                    total: steps_per_epoch,
                    steps_timed: epoch_steps,
                    windows_timed: epoch_windows,
                    seconds: wall,
                };
                if progress.line_due(last_line.elapsed().as_secs_f64()) {
                    eprintln!("{}", progress.line());
                    last_line = Instant::now();
                }
            }
            log.push(LogRow {
                kind: "train",
                step: state.step,
                epoch,
                terms,
                lr,
                samples_per_s: Some(windows as f64 / secs.max(1e-9)),
                min_ade_m: None,
                min_fde_m: None,
                profiler: None,
            });
            if cfg.checkpoint_every > 0 && state.batch_in_epoch.is_multiple_of(cfg.checkpoint_every)
            {
                // The log first: a checkpoint is never ahead of the log (a resume drops log
                // rows beyond its checkpoint's step, but cannot restore missing ones).
                write_log(&run.log(), &log)?;
                save_checkpoint(run, &model, &optim, &state)?;
            }
        }
        bar.finish_and_clear();
        let val = validate(&model, files, cfg, "val", epoch, device)?;
        if let Some(v) = &val {
            last_ade = Some(v.min_ade_m);
            log.push(LogRow {
                kind: "val",
                step: state.step,
                epoch,
                terms: v.terms,
                lr,
                samples_per_s: None,
                min_ade_m: Some(v.min_ade_m),
                min_fde_m: Some(v.min_fde_m),
                profiler: Some(v.profiler),
            });
        }
        let score = val.as_ref().map(|v| v.terms[0]);
        let improved = match (score, state.best_val) {
            (Some(s), Some(b)) => s < b,
            (Some(_), None) => true,
            (None, _) => true, // no validation split: the last model is the best one
        };
        if improved {
            state.best_val = score.or(state.best_val);
            state.best_epoch = Some(epoch);
            let dir = run.best();
            io(&dir, std::fs::create_dir_all(&dir))?;
            let m = dir.join("model.bpk");
            model.clone().save_file(&m).map_err(|e| record_err(&m, e))?;
            let json =
                serde_json::to_vec_pretty(&state).map_err(|e| Error::Internal(e.to_string()))?;
            write_bytes_atomic(&dir.join("state.json"), &json)?;
        }
        if opts.progress != Progress::Off || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            match &val {
                Some(v) => eprintln!(
                    "epoch {}/{}: {} steps, val loss {:.4}, minADE {:.3} m, minFDE {:.3} m{}{}",
                    epoch + 1,
                    cfg.epochs,
                    state.step,
                    v.terms[0],
                    v.min_ade_m,
                    v.min_fde_m,
                    match (v.profiler.weight_entropy, v.profiler.weight_spread) {
                        (Some(e), Some(s)) =>
                            format!(", horizon weights entropy {e:.4} spread {s:.5}"),
                        _ => String::new(),
                    },
                    if improved { " (best)" } else { "" }
                ),
                None => eprintln!(
                    "epoch {}/{}: {} steps (no validation windows)",
                    epoch + 1,
                    cfg.epochs,
                    state.step
                ),
            }
        }
        if let (Some(v), Some((cv_ade, cv_windows))) = (&val, cv)
            && v.min_ade_m > cv_ade
        {
            eprintln!(
                "warning: epoch {}/{}: validation minADE {:.3} m is above constant velocity's {cv_ade:.3} m on the same {cv_windows} windows: the model does worse than extrapolating the history",
                epoch + 1,
                cfg.epochs,
                v.min_ade_m
            );
        }
        state.epoch += 1;
        state.batch_in_epoch = 0;
        state.lr = cfg.lr_at(state.epoch);
        write_log(&run.log(), &log)?;
        save_checkpoint(run, &model, &optim, &state)?;
    }
    finish(
        model,
        state,
        steps_this_call,
        samples,
        train_secs,
        t0,
        last_ade,
    )
}

fn finish<M>(
    model: M,
    state: TrainState,
    steps_this_call: u64,
    samples: usize,
    train_secs: f64,
    t0: Instant,
    last_ade: Option<f64>,
) -> Res<(M, TrainSummary)> {
    Ok((
        model,
        TrainSummary {
            steps: state.step,
            epochs: state.epoch,
            steps_this_call,
            best_val: state.best_val,
            best_epoch: state.best_epoch,
            last_min_ade_m: last_ade,
            samples_per_s: samples as f64 / train_secs.max(1e-9),
            seconds: t0.elapsed().as_secs_f64(),
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lines come at every tenth of an epoch and at its end, or after 30 s without one.
    #[test]
    fn progress_lines_come_every_tenth_of_an_epoch_or_half_minute() {
        let at = |step: u64, total: u64| EpochProgress {
            epoch: 1,
            epochs: 2,
            step,
            total,
            steps_timed: step,
            windows_timed: 16 * step as usize,
            seconds: step as f64,
        };
        let due: Vec<u64> = (1..=125).filter(|s| at(*s, 125).line_due(1.0)).collect();
        assert_eq!(due, [13, 26, 39, 52, 65, 78, 91, 104, 117, 125]);
        assert!(at(7, 125).line_due(PROGRESS_EVERY_S));
        // A short epoch: every step.
        let due: Vec<u64> = (1..=4).filter(|s| at(*s, 4).line_due(0.0)).collect();
        assert_eq!(due, [1, 2, 3, 4]);
        // The last epoch: the run's ETA is the epoch's.
        assert_eq!(
            at(50, 100).line(),
            "train: epoch 2/2 step 50/100, 16.0 windows/s, ETA 0:00:50 (epoch), 0:00:50 (run)"
        );
    }
}
