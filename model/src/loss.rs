//! The losses (METHOD.md, "Loss"):
//! `a = argmin_c mean_t ||mu_t^c - u_t||`,
//! `L_traj = mean_t (MSE(v^a_t, v_t) + NLL(Y^a_t, u_t)) + g0 * CE(p, a)`,
//! `L = g1 * L_coarse + g2 * L_traj`.
//!
//! By default the velocity MSE and the coarse MSE are taken in units of the training split's
//! output scales ([`crate::rhp::config::OutputScales`]), so the terms are of comparable size whatever
//! the dataset; with [`LossUnits::Metres`] (the paper) they are plain MSE in m and m/s. The
//! NLL is that of the bivariate Gaussian in metres.
use crate::batch::{Batch, Prediction};
use crate::rhp::RhpModel;
use crate::rhp::form::{LossUnits, ModeLoss, Preset, RELAXED_MODE_WEIGHT};
use burn::config::Config;
use burn::prelude::*;
use rhp_schemas::features::{FUTURE_STEPS, HORIZON_INDEX, HORIZONS};

/// Weights of the loss terms.
#[derive(Config, Debug)]
pub struct LossConfig {
    /// g0: weight of the mode cross-entropy.
    #[config(default = 1.0)]
    pub g0: f64,
    /// g1: weight of the coarse-endpoint loss.
    #[config(default = 1.0)]
    pub g1: f64,
    /// g2: weight of the trajectory loss.
    #[config(default = 1.0)]
    pub g2: f64,
    /// Taken off the cross-entropy before its weight (the authors' `100 (L_cls - 1.2)`): it
    /// moves the reported loss, not its gradient. Runs from before it read as 0.
    #[config(default = 0.0)]
    pub ce_offset: f64,
}

/// The loss and its terms, each a tensor of shape [1].
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// The total loss L.
    pub total: Tensor<1>,
    /// L_coarse (0 for variants without the coarse head).
    pub coarse: Tensor<1>,
    /// Mean Gaussian NLL of the best mode.
    pub nll: Tensor<1>,
    /// Mean (scaled) velocity MSE of the best mode (plus its position MSE with the form's
    /// `position_mse`; the authors' network: positions and velocities, in feet).
    pub vel: Tensor<1>,
    /// Mode cross-entropy.
    pub ce: Tensor<1>,
}

impl LossTerms {
    /// The five terms as f64 (total, coarse, nll, vel, ce); reads them off the device.
    pub fn values(&self) -> [f64; 5] {
        let v = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        [
            v(&self.total),
            v(&self.coarse),
            v(&self.nll),
            v(&self.vel),
            v(&self.ce),
        ]
    }
}

/// Index of the best mode per sample [B] (argmin over modes of the mean L2 error); no gradient.
pub fn best_mode(pred: &Prediction, ego_future: &Tensor<3>) -> Tensor<1, Int> {
    let [b, c, t, _] = pred.mu.dims();
    let u = ego_future.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(1);
    let err = (pred.mu.clone().detach() - u).square().sum_dim(3).sqrt(); // [B, c, T, 1]
    err.reshape([b, c, t])
        .mean_dim(2)
        .reshape([b, c])
        .argmin(1)
        .reshape([b])
}

/// Negative log-likelihood of `u` under bivariate Gaussians, element-wise:
/// `mu, sigma, u` [.., 2], `rho` [..] -> [..].
pub fn bivariate_nll<const D: usize, const E: usize>(
    mu: Tensor<D>,
    sigma: Tensor<D>,
    rho: Tensor<E>,
    u: Tensor<D>,
) -> Tensor<E> {
    let dims = rho.dims();
    let z = (u - mu) / sigma.clone();
    let zx: Tensor<E> = z.clone().narrow(D - 1, 0, 1).reshape(dims);
    let zy: Tensor<E> = z.narrow(D - 1, 1, 1).reshape(dims);
    let log_sigma: Tensor<E> = sigma.log().sum_dim(D - 1).reshape(dims);
    let one_m = rho.clone().square().neg().add_scalar(1.0);
    let quad = (zx.clone().square() + zy.clone().square() - zx * zy * rho.mul_scalar(2.0))
        / one_m.clone().mul_scalar(2.0);
    log_sigma + one_m.log().mul_scalar(0.5) + quad + (2.0 * std::f64::consts::PI).ln()
}

impl LossConfig {
    /// The loss weights of `preset` for a run on `datasets`: the project's (all 1), or the
    /// paper's terms with the authors' values where the paper leaves them open: 100 on the
    /// mode cross-entropy with their offset of 1.2 taken off it, and 1/5 on the coarse
    /// endpoints (1/2 for a run on SHRP2 alone, as their `train_shrp2.py`).
    pub fn of_preset(preset: Preset, datasets: &[String]) -> Self {
        match preset {
            Preset::Project => LossConfig::new(),
            Preset::Paper => {
                let shrp2_alone = datasets.len() == 1 && datasets[0] == "SHRP2";
                LossConfig::new()
                    .with_g0(100.0)
                    .with_ce_offset(1.2)
                    .with_g1(if shrp2_alone { 0.5 } else { 0.2 })
            }
        }
    }

    /// The loss of `pred` on `batch` for `model` (whose variant decides whether the coarse
    /// term counts and whose scales normalise the MSE terms).
    pub fn forward(&self, model: &RhpModel, pred: &Prediction, batch: &Batch) -> LossTerms {
        let [b, c, _, _] = pred.mu.dims();
        let device = pred.mu.device();
        let a = best_mode(pred, &batch.ego_future);
        let onehot = a.clone().one_hot::<2>(c).float(); // [B, c]
        let pick4 = |x: Tensor<4>| -> Tensor<3> {
            let [_, _, t, k] = x.dims();
            (x * onehot.clone().reshape([b, c, 1, 1]))
                .sum_dim(1)
                .reshape([b, t, k])
        };
        let mu = pick4(pred.mu.clone());
        let sigma = pick4(pred.sigma.clone());
        let vel = pick4(pred.vel.clone());
        let rho = (pred.rho.clone() * onehot.clone().reshape([b, c, 1]))
            .sum_dim(1)
            .reshape([b, FUTURE_STEPS]);
        let u = batch.ego_future.clone().narrow(2, 0, 2);
        let v = batch.ego_future.clone().narrow(2, 2, 2);
        let nll = match model.form.mode_loss {
            ModeLoss::Best => bivariate_nll(mu.clone(), sigma, rho, u.clone())
                .mean()
                .reshape([1]),
            ModeLoss::Relaxed => {
                // Every mode's NLL [B, c], weighted 1 - eps on the best, eps / (c - 1) on each
                // other (all on the best where c = 1).
                let per_mode = bivariate_nll(
                    pred.mu.clone(),
                    pred.sigma.clone(),
                    pred.rho.clone(),
                    u.clone().unsqueeze_dim::<4>(1).expand([
                        b as i64,
                        c as i64,
                        FUTURE_STEPS as i64,
                        2,
                    ]),
                )
                .mean_dim(2)
                .reshape([b, c]);
                let eps = if c > 1 { RELAXED_MODE_WEIGHT } else { 0.0 };
                let others = (c.max(2) - 1) as f64;
                let weights = onehot.clone().mul_scalar(1.0 - eps)
                    + onehot
                        .clone()
                        .neg()
                        .add_scalar(1.0)
                        .mul_scalar(eps / others);
                (per_mode * weights).sum_dim(1).mean().reshape([1])
            }
        };
        let vel_err = match model.form.loss_units {
            LossUnits::Scales => (vel - v) / model.vel_scale.clone().reshape([1, FUTURE_STEPS, 2]),
            LossUnits::Metres => vel - v,
        };
        let mut vel_mse = vel_err.square().sum_dim(2).mean().reshape([1]);
        if model.form.position_mse {
            let pos_err = match model.form.loss_units {
                LossUnits::Scales => {
                    (mu.clone() - u.clone()) / model.pos_scale.clone().reshape([1, FUTURE_STEPS, 2])
                }
                LossUnits::Metres => mu.clone() - u.clone(),
            };
            vel_mse = vel_mse + pos_err.square().sum_dim(2).mean().reshape([1]);
        }
        let ce = -(pred.log_probs.clone() * onehot)
            .sum_dim(1)
            .mean()
            .reshape([1]);
        let traj =
            nll.clone() + vel_mse.clone() + (ce.clone() - self.ce_offset).mul_scalar(self.g0);
        let coarse = match (&pred.coarse, model.variant.coarse_endpoints()) {
            (Some(coarse), true) => coarse_loss(model, coarse.clone(), batch),
            _ => Tensor::zeros([1], &device),
        };
        let total = coarse.clone().mul_scalar(self.g1) + traj.mul_scalar(self.g2);
        LossTerms {
            total,
            coarse,
            nll,
            vel: vel_mse,
            ce,
        }
    }
}

/// Masked MSE of the coarse endpoints [B, A, 5, 4] in output-scale units (or m and m/s with
/// [`LossUnits::Metres`]), averaged over the (agent, horizon) pairs that have a ground truth
/// and over the 4 components.
pub fn coarse_loss(model: &RhpModel, coarse: Tensor<4>, batch: &Batch) -> Tensor<1> {
    let device = coarse.device();
    let idx: Vec<i64> = HORIZON_INDEX.iter().map(|i| *i as i64).collect();
    let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [HORIZONS]), &device);
    let scale = Tensor::cat(
        vec![
            model.pos_scale.clone().select(0, idx.clone()),
            model.vel_scale.clone().select(0, idx),
        ],
        1,
    )
    .reshape([1, 1, HORIZONS, 4]);
    let valid = batch.endpoints_valid.clone().bool_and(
        batch
            .agent_valid()
            .unsqueeze_dim::<3>(2)
            .expand(batch.endpoints_valid.dims()),
    );
    let w = valid.float().unsqueeze_dim::<4>(3); // [B, A, 5, 1]
    let err = coarse - batch.endpoints.clone();
    let err = match model.form.loss_units {
        LossUnits::Scales => err / scale,
        LossUnits::Metres => err,
    };
    let se = err.square() * w.clone();
    let n = w.sum().mul_scalar(4.0).clamp_min(1.0);
    se.sum() / n
}
