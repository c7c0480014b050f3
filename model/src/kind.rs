//! Which network a run trains: the RHP model or one of the learned baselines
//! ([`crate::baselines`] and the authors' network, [`crate::authors`]), and what the trainer and the evaluation need of each ([`Trainable`]).
//!
//! A run's `config.json` names its kind (`"kind": "rhp" | "cs-lstm" | "s-lstm"`; runs from
//! before the field read as `rhp`) and, for a baseline, its sizes (`"learned"`). Every kind is
//! built from the same training-split statistics (the `model` section: input normalisation and
//! output scales), trained by the same loop, checkpointed and resumed the same way, and
//! evaluated by the same code: only the network and its loss differ.
use crate::baselines::cs_lstm::CsLstm;
use crate::baselines::s_lstm::SLstm;
use crate::batch::{Batch, Prediction};
use crate::error::Result;
use crate::loss::{LossConfig, LossTerms};
use crate::rhp::RhpModel;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt;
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
    /// The authors' own network, trained their way ([`crate::authors::model`]; trained by `rhp_train::authors::train`).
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
    /// The position means of `out` [B, c, 25, 2] (m, the windows' agent frame), which the
    /// trainer's displacement metrics read.
    fn position_means(&self, out: &Self::Output, batch: &Batch) -> Tensor<4>;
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
    fn position_means(&self, pred: &Prediction, _batch: &Batch) -> Tensor<4> {
        pred.mu.clone()
    }
    fn horizon_weights(&self, pred: &Prediction) -> Option<Tensor<2>> {
        pred.horizon_weights.clone()
    }
    fn risk_gate(&self) -> Option<f64> {
        let gates = &self.decoder.risk_gate;
        (!gates.is_empty()).then(|| {
            gates
                .iter()
                .map(|g| f64::from(g.val().tanh().into_scalar::<f32>()))
                .sum::<f64>()
                / gates.len() as f64
        })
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
    fn position_means(&self, pred: &Prediction, _batch: &Batch) -> Tensor<4> {
        pred.mu.clone()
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
    fn position_means(&self, pred: &Prediction, _batch: &Batch) -> Tensor<4> {
        pred.mu.clone()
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
