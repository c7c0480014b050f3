//! The authors' network with what it is trained with ([`AuthorsModel`]: their loss and
//! dropout), the `authors` section of a run's configuration ([`AuthorsTrainConfig`]) and what
//! the trainer needs of it ([`Trainable`]); the training itself is `rhp_train::authors::train`.
use super::AuthorsDataset;
use super::batch::AuthorsBatch;
use super::loss::{AuthorsLoss, SigmaReading};
use super::net::{AuthorsNet, AuthorsOutput, RISK_DROPOUT};
use crate::batch::Batch;
use crate::error::{Error, Result};
use crate::kind::{LossContext, Trainable};
use crate::loss::LossTerms;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// Their gradient-norm bound per module.
pub const CLIP_NORM: f32 = 10.0;

/// The `authors` section of an authors run's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuthorsTrainConfig {
    /// The network's configuration (agent rows, blocks, layers, loss constants).
    pub dataset: AuthorsDataset,
    /// How the loss reads the sigma channel (theirs: twice).
    pub sigma: SigmaReading,
    /// Dropout of the risk cross-attention's weights in training (theirs: 0.3).
    pub risk_dropout: f64,
    /// The run the network started from (an imported run of their checkpoints or another
    /// authors run), `None` for their initialisation.
    pub init_from: Option<String>,
}

impl AuthorsTrainConfig {
    /// Their settings for `dataset`, from their initialisation.
    pub fn new(dataset: AuthorsDataset) -> Self {
        Self {
            dataset,
            sigma: SigmaReading::Twice,
            risk_dropout: RISK_DROPOUT,
            init_from: None,
        }
    }

    /// The learning-rate factor per epoch of their schedule.
    pub fn lr_decay(&self) -> f64 {
        match self.dataset {
            AuthorsDataset::HighD => 0.4,
            AuthorsDataset::Shrp2 => 0.6,
        }
    }

    /// The loss.
    pub fn loss(&self) -> AuthorsLoss {
        AuthorsLoss {
            dataset: self.dataset,
            sigma: self.sigma,
        }
    }
}

/// The authors' network with what it is trained with.
#[derive(Module, Debug)]
pub struct AuthorsModel {
    /// The network.
    pub net: AuthorsNet,
    #[module(skip)]
    loss: LossSettings,
}

/// The loss of an [`AuthorsModel`], a module constant.
#[derive(Debug, Clone, Copy)]
struct LossSettings(AuthorsLoss);

impl AuthorsModel {
    /// `net` trained as `cfg` says (its loss and its dropout).
    pub fn new(net: AuthorsNet, cfg: &AuthorsTrainConfig) -> Self {
        Self {
            net: net.with_risk_dropout(cfg.risk_dropout),
            loss: LossSettings(cfg.loss()),
        }
    }

    /// The loss.
    pub fn loss_of(&self) -> AuthorsLoss {
        self.loss.0
    }
}

/// The authors' inputs of a batch that [`Trainable::check_batch`] accepted.
fn checked(batch: &Batch) -> &AuthorsBatch {
    match &batch.authors {
        Some(a) => a,
        // `check_batch` refuses such batches before any forward pass; an empty output here
        // would only hide the bug, so it fails loudly.
        None => unreachable!("check_batch refuses batches without the authors' inputs"),
    }
}

fn authors_of(batch: &Batch) -> Result<&AuthorsBatch> {
    batch.authors.as_ref().ok_or_else(|| {
        Error::Internal(
            "a batch without the authors' inputs reached their network (the loader builds them with WindowFiles::with_authors)".into(),
        )
    })
}

impl Trainable for AuthorsModel {
    type Output = AuthorsOutput;

    fn predict(&self, batch: &Batch) -> AuthorsOutput {
        self.net.forward(&checked(batch).input)
    }

    fn check_batch(&self, batch: &Batch) -> Result<()> {
        let a = authors_of(batch)?;
        if a.input.grid.dims()[1] != self.net.dataset().agents() {
            return Err(Error::Internal(format!(
                "the batch's authors' inputs have {} agent rows, the {} network takes {}",
                a.input.grid.dims()[1],
                self.net.dataset(),
                self.net.dataset().agents()
            )));
        }
        Ok(())
    }

    fn loss(&self, out: &AuthorsOutput, batch: &Batch, ctx: LossContext<'_>) -> LossTerms {
        self.loss.0.terms(out, checked(batch), ctx.epoch)
    }

    fn position_means(&self, out: &AuthorsOutput, batch: &Batch) -> Tensor<4> {
        checked(batch).agent_frame_mu(&out.trajectory)
    }

    fn draws_in_training(&self) -> bool {
        self.net.risk_dropout() > 0.0
    }

    fn clip_gradients(&self, grads: &mut GradientsParams, max_norm: f64) -> Vec<f64> {
        self.net
            .clip_groups()
            .iter()
            .map(|group| crate::clip::clip_global_norm(grads, self, max_norm, Some(group)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn their_schedules_and_warmups() {
        let h = AuthorsTrainConfig::new(AuthorsDataset::HighD);
        let s = AuthorsTrainConfig::new(AuthorsDataset::Shrp2);
        assert_eq!((h.lr_decay(), s.lr_decay()), (0.4, 0.6));
        assert_eq!(h.loss().warmup_offset(0), 0.005);
        assert_eq!(h.loss().warmup_offset(1), 0.0);
        assert_eq!(s.loss().warmup_offset(9), 0.01);
        assert_eq!(s.loss().warmup_offset(10), 0.0);
        assert_eq!(
            (h.loss().goal_divisor(), s.loss().goal_divisor()),
            (5.0, 2.0)
        );
        assert_eq!(h.risk_dropout, 0.3);
    }
}
