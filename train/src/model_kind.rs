//! Which network a run trains: the RHP model or one of the learned baselines
//! ([`crate::baselines`]), and what the trainer and the evaluation need of each ([`Trainable`]).
//!
//! A run's `config.json` names its kind (`"kind": "rhp" | "cs-lstm" | "s-lstm"`; runs from
//! before the field read as `rhp`) and, for a baseline, its sizes (`"learned"`). Every kind is
//! built from the same training-split statistics (the `model` section: input normalisation and
//! output scales), trained by the same loop, checkpointed and resumed the same way, and
//! evaluated by the same code: only the network and its loss differ.
use crate::baselines::cs_lstm::CsLstm;
use crate::baselines::s_lstm::SLstm;
use crate::baselines::{LearnedConfig, RunStatistics};
use crate::data::WindowFiles;
use crate::error::{Error, Result};
use crate::inference::{Checkpoint, min_ade_fde};
use crate::loss::{LossConfig, LossTerms};
use crate::model::{Batch, Prediction, RhpModel};
use crate::run::{RunDir, TrainConfig, TrainState, load_checkpoint_into};
use crate::training::{TrainOptions, TrainSummary, train_on};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// The network of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// The RHP model (with its ablation variant).
    Rhp,
    /// CS-LSTM, convolutional social pooling with six manoeuvre modes.
    CsLstm,
    /// S-LSTM, social pooling, one mode.
    SLstm,
    /// The authors' own network, trained their way ([`crate::authors::train`]).
    Authors,
}

impl ModelKind {
    /// Every kind, in the order of `--model`'s help.
    pub const ALL: [ModelKind; 4] = [
        ModelKind::Rhp,
        ModelKind::CsLstm,
        ModelKind::SLstm,
        ModelKind::Authors,
    ];

    /// The name on the command line and in `config.json` (`rhp`, `cs-lstm`, `s-lstm`).
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Rhp => "rhp",
            ModelKind::CsLstm => "cs-lstm",
            ModelKind::SLstm => "s-lstm",
            ModelKind::Authors => "authors",
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ModelKind {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        let lower = s.to_ascii_lowercase();
        ModelKind::ALL
            .into_iter()
            .find(|k| k.name() == lower)
            .ok_or_else(|| {
                format!("unknown model `{s}` (expected rhp, cs-lstm, s-lstm or authors)")
            })
    }
}

/// What one loss evaluation needs besides the network's output and the batch.
#[derive(Debug, Clone, Copy)]
pub struct LossContext<'a> {
    /// The run's loss weights.
    pub weights: &'a LossConfig,
    /// The epoch being trained (0-based; the authors' NLL weights depend on it).
    pub epoch: usize,
}

/// What the trainer and the evaluation need of a network.
pub trait Trainable: Module + 'static {
    /// What the network returns for a batch (the loss and the metrics read it).
    type Output;
    /// The network's output for a batch.
    fn predict(&self, batch: &Batch) -> Self::Output;
    /// Whether `batch` holds what this network reads (the authors' network reads inputs that
    /// the loader builds only when asked; every other network reads any batch).
    fn check_batch(&self, _batch: &Batch) -> Result<()> {
        Ok(())
    }
    /// The training loss of `out` (this network's output for `batch`).
    fn loss(&self, out: &Self::Output, batch: &Batch, ctx: LossContext<'_>) -> LossTerms;
    /// minADE over 5 s and minFDE at 5 s of `out` against the batch's ego future (mean over
    /// windows, metres, agent frame).
    fn displacement(&self, out: &Self::Output, batch: &Batch) -> (f64, f64);
    /// Horizon-importance weights [B, 5] of `out` (networks with a horizon attention).
    fn horizon_weights(&self, _out: &Self::Output) -> Option<Tensor<2>> {
        None
    }
    /// `tanh(g)` of the decoder's gate on the risk features, mean over layers (None without one).
    fn risk_gate(&self) -> Option<f64> {
        None
    }
    /// Whether a training step draws at random (dropout); the trainer then seeds each step's
    /// draws from the run's seed and the step.
    fn draws_in_training(&self) -> bool {
        false
    }
    /// Clips `grads` (this network's gradients) to a global L2 norm of `max_norm` and returns
    /// the norm before clipping: over the whole network by default, as
    /// `torch.nn.utils.clip_grad_norm_(model.parameters(), max_norm)`.
    fn clip_gradients(&self, grads: &mut GradientsParams, max_norm: f64) -> Vec<f64> {
        vec![crate::clip::clip_global_norm(grads, self, max_norm, None)]
    }
}

impl Trainable for RhpModel {
    type Output = Prediction;
    fn predict(&self, batch: &Batch) -> Prediction {
        self.forward(batch)
    }
    fn loss(&self, pred: &Prediction, batch: &Batch, ctx: LossContext<'_>) -> LossTerms {
        ctx.weights.forward(self, pred, batch)
    }
    fn displacement(&self, pred: &Prediction, batch: &Batch) -> (f64, f64) {
        min_ade_fde(pred, &batch.ego_future)
    }
    fn horizon_weights(&self, pred: &Prediction) -> Option<Tensor<2>> {
        pred.horizon_weights.clone()
    }
    fn risk_gate(&self) -> Option<f64> {
        crate::training::risk_gate(self)
    }
}

impl Trainable for CsLstm {
    type Output = Prediction;
    fn predict(&self, batch: &Batch) -> Prediction {
        self.forward(batch)
    }
    fn loss(&self, pred: &Prediction, batch: &Batch, ctx: LossContext<'_>) -> LossTerms {
        CsLstm::loss(self, pred, batch, ctx.weights.g0)
    }
    fn displacement(&self, pred: &Prediction, batch: &Batch) -> (f64, f64) {
        min_ade_fde(pred, &batch.ego_future)
    }
}

impl Trainable for SLstm {
    type Output = Prediction;
    fn predict(&self, batch: &Batch) -> Prediction {
        self.forward(batch)
    }
    fn loss(&self, pred: &Prediction, batch: &Batch, ctx: LossContext<'_>) -> LossTerms {
        SLstm::loss(self, pred, batch, ctx.weights.g0)
    }
    fn displacement(&self, pred: &Prediction, batch: &Batch) -> (f64, f64) {
        min_ade_fde(pred, &batch.ego_future)
    }
}

/// A loaded network of any kind.
// One per evaluation or test: the size of its largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum AnyModel {
    /// The RHP model.
    Rhp(RhpModel),
    /// CS-LSTM.
    CsLstm(CsLstm),
    /// S-LSTM.
    SLstm(SLstm),
}

impl AnyModel {
    /// The predicted modes of a batch.
    pub fn forward(&self, batch: &Batch) -> Prediction {
        match self {
            AnyModel::Rhp(m) => m.forward(batch),
            AnyModel::CsLstm(m) => m.forward(batch),
            AnyModel::SLstm(m) => m.forward(batch),
        }
    }

    /// The kind.
    pub fn kind(&self) -> ModelKind {
        match self {
            AnyModel::Rhp(_) => ModelKind::Rhp,
            AnyModel::CsLstm(_) => ModelKind::CsLstm,
            AnyModel::SLstm(_) => ModelKind::SLstm,
        }
    }
}

/// The baseline sizes of a run of `kind` (an error for RHP runs and for baselines without).
fn learned(cfg: &TrainConfig) -> Result<&LearnedConfig> {
    cfg.learned.as_ref().ok_or_else(|| {
        Error::Input(format!(
            "run of kind {} without its `learned` configuration",
            cfg.kind
        ))
    })
}

/// A freshly initialised network of the run's kind (seeded by the caller); `intentions`
/// [J, 5, 4] for the RHP model.
pub fn init_model(cfg: &TrainConfig, intentions: Tensor<3>, device: &Device) -> Result<AnyModel> {
    let stats = || RunStatistics::of(&cfg.model);
    Ok(match cfg.kind {
        ModelKind::Rhp => AnyModel::Rhp(cfg.model.init(intentions, device)),
        ModelKind::CsLstm => AnyModel::CsLstm(learned(cfg)?.init_cs_lstm(&stats(), device)),
        ModelKind::SLstm => AnyModel::SLstm(learned(cfg)?.init_s_lstm(&stats(), device)),
        ModelKind::Authors => {
            return Err(Error::Internal(
                "the authors' network is built by crate::authors::train, not init_model".into(),
            ));
        }
    })
}

/// Trains the run from a fresh network (`checkpoint` `None`, the optimiser and state fresh) or
/// from a checkpoint folder, whatever its kind: the one training loop, [`train`].
pub fn train_run(
    run: &RunDir,
    cfg: &TrainConfig,
    files: &WindowFiles,
    checkpoint: Option<&Path>,
    intentions: Tensor<3>,
    devices: &[Device],
    opts: &TrainOptions,
) -> Result<TrainSummary> {
    let Some(device) = devices.first() else {
        return Err(Error::Input("no training device".into()));
    };
    if cfg.kind == ModelKind::Authors {
        return crate::authors::train::train_run(run, cfg, files, checkpoint, devices, opts);
    }
    fn go<M: Trainable>(
        run: &RunDir,
        cfg: &TrainConfig,
        files: &WindowFiles,
        checkpoint: Option<&Path>,
        model: M,
        devices: &[Device],
        opts: &TrainOptions,
    ) -> Result<TrainSummary> {
        let start = match checkpoint {
            Some(dir) => load_checkpoint_into(dir, cfg, model)?,
            None => (model, cfg.optimizer(), TrainState::start(cfg)),
        };
        Ok(train_on(run, cfg, files, start, devices, opts)?.1)
    }
    if checkpoint.is_none() && cfg.kind == ModelKind::Rhp {
        // A fresh RHP model draws its weights on Flex, the same on every backend.
        let host = intentions
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .map_err(|e| Error::Internal(format!("intentions off the device: {e:?}")))?;
        let (model, optim, state) = crate::cli::fresh(cfg, &host, device);
        return Ok(train_on(run, cfg, files, (model, optim, state), devices, opts)?.1);
    }
    if checkpoint.is_none() {
        device.seed(cfg.seed);
    }
    let model = init_model(cfg, intentions, device)?;
    match model {
        AnyModel::Rhp(m) => go(run, cfg, files, checkpoint, m, devices, opts),
        AnyModel::CsLstm(m) => go(run, cfg, files, checkpoint, m, devices, opts),
        AnyModel::SLstm(m) => go(run, cfg, files, checkpoint, m, devices, opts),
    }
}

/// Loads a run's configuration and saved network of any kind (for evaluation) on `device`.
pub fn load_any_run(
    store: &Path,
    run: &str,
    which: Checkpoint,
    device: &Device,
) -> Result<(TrainConfig, AnyModel)> {
    let dir = RunDir::new(store, run);
    let cfg = dir.read_config()?;
    let intentions = crate::run::load_intentions(&dir.intentions(), device)?;
    let path = crate::inference::model_file(&dir, which)?;
    // The trainer saves the network itself (not this enum, whose records name the variant).
    let built =
        crate::run::build_from_config(&dir.config(), || init_model(&cfg, intentions, device))?;
    let model = match built? {
        AnyModel::Rhp(m) => AnyModel::Rhp(crate::run::load_model_record(m, &path)?),
        AnyModel::CsLstm(m) => AnyModel::CsLstm(crate::run::load_model_record(m, &path)?),
        AnyModel::SLstm(m) => AnyModel::SLstm(crate::run::load_model_record(m, &path)?),
    };
    Ok((cfg, model))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_parse_and_print_their_names() {
        for k in ModelKind::ALL {
            assert_eq!(k.name().parse::<ModelKind>().unwrap(), k);
            assert_eq!(
                serde_json::to_string(&k).unwrap(),
                format!("\"{}\"", k.name())
            );
        }
        assert_eq!("CS-LSTM".parse::<ModelKind>().unwrap(), ModelKind::CsLstm);
        assert!("lstm".parse::<ModelKind>().unwrap_err().contains("cs-lstm"));
    }
}
