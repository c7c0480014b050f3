//! The authors' training loss, term by term (AUTHORS-CODE.md section 3, checked against their
//! `train_highD.py` and `train_shrp2.py`), in their units (feet for the trajectory, metres for
//! the coarse endpoints):
//!
//! `L = L_nll + 100 (L_cls - 1.2) + L_mse + L_goal / g`, with `g` = 5 on highD and 2 on SHRP2:
//! - the best mode `k*` minimises the masked sum over the 25 steps of the L2 error;
//! - `L_nll`: the bivariate Gaussian NLL of every mode (no `log 2 pi`), summed over the steps,
//!   weighted by the mode's probability plus a warm-up offset (0.005 in highD's epoch 0, 0.01
//!   in SHRP2's epochs 0 to 9), the probability not detached; over the windows' count;
//! - `L_cls`: the cross-entropy of `k*` with the already-softmaxed probabilities taken as
//!   logits (a second softmax; its minimum is `ln(1 + 5/e)`, about 1.044);
//! - `L_mse`: squared errors of the best mode's positions and velocities, over the masked steps;
//! - `L_goal`: squared errors of the coarse endpoints of every filled row (ego included) at
//!   1..5 s, over the filled rows' count.
use super::AuthorsDataset;
use super::batch::AuthorsBatch;
use super::net::AuthorsOutput;
use crate::loss::LossTerms;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// Their clip of the log-standard deviation in the loss.
const LOG_STD_RANGE: (f64, f64) = (-1.609, 5.0);
/// Their clip of the correlation in the loss.
const RHO_LIMIT: f64 = 0.5;

/// How the loss reads the network's sigma channel (already `exp(clip(raw, -1.609, 5))`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SigmaReading {
    /// Theirs: the channel is read as a log-std again, `std = exp(min(channel, 5))`, so the
    /// effective standard deviation is an exponential of an exponential (at least 1.22 ft).
    Twice,
    /// One exponential: the channel is the standard deviation itself.
    Once,
}

impl SigmaReading {
    /// The names, as `--form sigma_reading=` takes them.
    pub const NAMES: [&str; 2] = ["twice", "once"];
}

impl std::str::FromStr for SigmaReading {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "twice" => Ok(SigmaReading::Twice),
            "once" => Ok(SigmaReading::Once),
            other => Err(format!(
                "sigma reading `{other}`: expected {}",
                SigmaReading::NAMES.join(" or ")
            )),
        }
    }
}

/// The weights and switches of their loss.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AuthorsLoss {
    /// The configuration (the goal-loss divisor and the warm-up of the NLL weights).
    pub dataset: AuthorsDataset,
    /// How the sigma channel is read.
    pub sigma: SigmaReading,
}

impl AuthorsLoss {
    /// Their loss of `dataset`'s training script.
    pub fn of(dataset: AuthorsDataset) -> Self {
        Self {
            dataset,
            sigma: SigmaReading::Twice,
        }
    }

    /// The offset added to the mode probabilities weighting the NLL in `epoch`.
    pub fn warmup_offset(&self, epoch: usize) -> f64 {
        match self.dataset {
            AuthorsDataset::HighD if epoch < 1 => 0.005,
            AuthorsDataset::Shrp2 if epoch < 10 => 0.01,
            _ => 0.0,
        }
    }

    /// The divisor of the coarse-endpoint loss in the total.
    pub fn goal_divisor(&self) -> f64 {
        match self.dataset {
            AuthorsDataset::HighD => 5.0,
            AuthorsDataset::Shrp2 => 2.0,
        }
    }

    /// The loss terms of `out` on `batch` in `epoch`: total, coarse (`L_goal`), nll, vel
    /// (`L_mse`, positions and velocities), ce (`L_cls`).
    pub fn terms(&self, out: &AuthorsOutput, batch: &AuthorsBatch, epoch: usize) -> LossTerms {
        let traj = &out.trajectory; // [B, 6, 25, 7]
        let [b, c, t, _] = traj.dims();
        let dev = traj.device();
        let mask = batch.mask.clone(); // [B, 25]
        let windows = mask.clone().narrow(1, 0, 1).sum(); // their sum(mask[:, 0])
        let fut = batch.fut.clone().unsqueeze_dim::<4>(1); // [B, 1, 25, 2]
        let mu = traj.clone().narrow(3, 0, 2);
        let m4 = mask.clone().reshape([b, 1, t, 1]);
        // Best mode: masked sum of the L2 errors over the steps (no gradient through argmin).
        let dist = (mu.clone().detach() - fut.clone())
            .square()
            .sum_dim(3)
            .sqrt()
            .mul(m4.clone())
            .sum_dim(2)
            .reshape([b, c]);
        let best = dist.argmin(1); // [B, 1]
        let modes = Tensor::<1, Int>::arange(0..c as i64, &dev)
            .reshape([1, c])
            .expand([b, c]);
        let onehot = modes.equal(best.clone().expand([b, c])).float(); // [B, 6]

        // NLL of every mode.
        let d = fut - mu.clone(); // [B, 6, 25, 2]
        let (dx, dy) = (d.clone().narrow(3, 0, 1), d.narrow(3, 1, 1));
        let sig = traj.clone().narrow(3, 2, 2);
        let (log_std, std) = match self.sigma {
            SigmaReading::Twice => {
                let l = sig.clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
                (l.clone(), l.exp())
            }
            SigmaReading::Once => (sig.clone().log(), sig),
        };
        let (l1, l2) = (log_std.clone().narrow(3, 0, 1), log_std.narrow(3, 1, 1));
        let (s1, s2) = (std.clone().narrow(3, 0, 1), std.narrow(3, 1, 1));
        let rho = traj.clone().narrow(3, 4, 1).clamp(-RHO_LIMIT, RHO_LIMIT);
        let one_minus = rho.clone().square().neg() + 1.0;
        let quad = dx.clone().square() / s1.clone().square()
            + dy.clone().square() / s2.clone().square()
            - rho * dx * dy * 2.0 / (s1 * s2);
        let nll = l1 + l2 + one_minus.clone().log() * 0.5 + quad / (one_minus * 2.0);
        let per_mode = nll.mul(m4.clone()).sum_dim(2).reshape([b, c]); // [B, 6]
        let weight = out.probability.clone() + self.warmup_offset(epoch);
        let l_nll = (per_mode * weight).sum() / windows.clone();

        // Cross-entropy with the probabilities as logits.
        let p = out.probability.clone();
        let lse = p.clone().exp().sum_dim(1).log().reshape([b]);
        let picked = (p * onehot.clone()).sum_dim(1).reshape([b]);
        let l_cls = (lse - picked).sum() / windows;

        // Positions and velocities of the best mode.
        let pick = |x: Tensor<4>| (x * onehot.clone().reshape([b, c, 1, 1])).sum_dim(1);
        let best_traj = pick(traj.clone()).reshape([b, t, 7]);
        let pos_err = (best_traj.clone().narrow(2, 0, 2) - batch.fut.clone())
            .square()
            .sum_dim(2);
        let vel_err = (best_traj.narrow(2, 5, 2) - batch.v_fut.clone())
            .square()
            .sum_dim(2);
        let m3 = mask.clone().reshape([b, t, 1]);
        let l_mse = ((pos_err + vel_err) * m3).sum() / mask.clone().sum();

        // Coarse endpoints of every filled row.
        let sq = (out.endpoints.clone() - batch.foe_future.clone()).square();
        let sq = match self.dataset {
            AuthorsDataset::HighD => sq * mask.narrow(1, 0, 1).reshape([b, 1, 1, 1]),
            AuthorsDataset::Shrp2 => sq,
        };
        let l_goal = sq.sum() / batch.input.adj.clone().sum();

        let total = l_nll.clone()
            + (l_cls.clone() - 1.2) * 100.0
            + l_mse.clone()
            + l_goal.clone() / self.goal_divisor();
        LossTerms {
            total,
            coarse: l_goal,
            nll: l_nll,
            vel: l_mse,
            ce: l_cls,
        }
    }
}
