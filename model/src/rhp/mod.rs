//! The RHP model (METHOD.md, "Model"): spatial-temporal encoder, coarse-endpoint head,
//! risk-horizon profiler, AutoBots-style decoder and mode head, one Burn module per part.
//!
//! Conventions:
//! - Agents: axis `A = N + 1`, the ego first, then the N neighbour slots (padding masked).
//! - All positions and velocities are in the window's agent-centric frame (m, m/s).
//! - By default trajectory outputs and coarse endpoints are residuals over the constant-velocity
//!   extrapolation of each agent's state at t0, scaled by per-step scales measured on the
//!   training split ([`config::OutputScales`]); this keeps the network's outputs of order one. The
//!   paper's direct outputs, and every other deviation, are chosen by [`ModelForm`].
//!
//! Rooms: [`config`] (sizes, scales, [`RhpConfig::init`](config::RhpConfig::init)),
//! [`variant`] (the paper's ablations A and B), [`form`] (every declared deviation and the
//! paper preset), [`encoder`], [`heads`] (coarse endpoints), [`risk_field`] (the learnable
//! risk field), [`profiler`] (risk-horizon profiler), [`decoder`] (decoder and mode head),
//! [`layers`] (the building blocks they share with the baselines); this file holds the
//! whole forward pass ([`RhpModel`]); its inputs and outputs are [`crate::batch`]'s.

pub mod config;
pub mod decoder;
pub mod encoder;
pub mod form;
pub mod heads;
pub mod layers;
pub mod profiler;
pub mod risk_field;
#[cfg(test)]
mod tests;
pub mod variant;

use crate::batch::{Batch, Prediction, RHO_MAX, SIGMA_FLOOR};
use crate::rhp::form::{ModelForm, OutputForm, SigmaForm};
use crate::rhp::risk_field::RiskField;
use crate::rhp::variant::{RiskSource, Variant};
use burn::module::Module;
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, softplus};
use decoder::Decoder;
use encoder::Encoder;
use heads::CoarseHead;
use layers::narrow;
use profiler::Profiler;
use profiler::RiskFields;
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZON_INDEX, HORIZONS};

/// Bounds of `ln sigma` (sigma in m) in [`SigmaForm::ExpClip`] (the authors' bounds).
const LOG_SIGMA_MIN: f64 = -1.609;
const LOG_SIGMA_MAX: f64 = 5.0;
/// Largest |rho| in [`SigmaForm::ExpClip`] (the authors' hard clip).
const RHO_CLIP: f64 = 0.5;

/// The RHP model.
#[derive(Module, Debug)]
pub struct RhpModel {
    /// Input feature means [F] (constant).
    pub feature_mean: Tensor<1>,
    /// Input feature standard deviations [F] (constant).
    pub feature_std: Tensor<1>,
    /// Learnable risk field.
    pub risk: RiskField,
    /// Spatial-temporal encoder.
    pub encoder: Encoder,
    /// Coarse-endpoint head (variants with coarse endpoints).
    pub coarse: Option<CoarseHead>,
    /// Risk-horizon profiler (variants with endpoint risk).
    pub profiler: Option<Profiler>,
    /// Decoder and mode head.
    pub decoder: Decoder,
    /// Position scales [25, 2] (constant).
    pub pos_scale: Tensor<2>,
    /// Velocity scales [25, 2] (constant).
    pub vel_scale: Tensor<2>,
    /// Time of each future step after t0 [25] (s, constant).
    pub future_t: Tensor<1>,
    /// Ablation variant.
    #[module(skip)]
    pub variant: Variant,
    /// Fields used for the endpoint risks.
    #[module(skip)]
    pub risk_fields: RiskFields,
    /// The choices where the project and the paper differ.
    #[module(skip)]
    pub form: ModelForm,
}

impl RhpModel {
    /// Forward pass (on Flex on a thread of rayon's pool: [`layers::in_pool_on_flex`]).
    pub fn forward(&self, batch: &Batch) -> Prediction {
        layers::in_pool_on_flex(&batch.hist, || self.forward_here(batch))
    }

    /// [`Self::forward`] on the calling thread.
    fn forward_here(&self, batch: &Batch) -> Prediction {
        let [b, a, _, f] = batch.hist.dims();
        let hist = (batch.hist.clone() - self.feature_mean.clone().reshape([1, 1, 1, f]))
            / self.feature_std.clone().reshape([1, 1, 1, f]);
        let ctx = self.encoder.forward(hist, batch.hist_valid.clone());
        let d = ctx.dims()[3];
        let last = narrow(ctx.clone(), 2, HISTORY_STEPS - 1, 1).reshape([b, a, d]);

        let horizon_t = self.future_t.clone().select(0, self.index(&HORIZON_INDEX));
        let cv = |state: Tensor<3>, t: Tensor<1>, n: usize| -> Tensor<4> {
            // [B, A, 4] -> constant-velocity states at times t [n]: [B, A, n, 4].
            let k = state.dims()[1];
            let pos = state.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(2);
            let vel = state.narrow(2, 2, 2).unsqueeze_dim::<4>(2);
            let tt = t.reshape([1, 1, n, 1]);
            let p = pos + vel.clone() * tt;
            let v = vel.expand([b as i64, k as i64, n as i64, 2]);
            Tensor::cat(vec![p, v], 3)
        };
        let cv_end = cv(batch.last_state.clone(), horizon_t, HORIZONS);
        let end_scale = Tensor::cat(
            vec![
                self.pos_scale.clone().select(0, self.index(&HORIZON_INDEX)),
                self.vel_scale.clone().select(0, self.index(&HORIZON_INDEX)),
            ],
            1,
        )
        .reshape([1, 1, HORIZONS, 4]);
        let coarse = self.coarse.as_ref().map(|h| {
            let raw = h.forward(last);
            match self.form.output {
                OutputForm::Residual => cv_end.clone() + raw * end_scale,
                OutputForm::Direct => {
                    // Positions relative to each agent's position at t0; velocities as they are.
                    let pos = batch
                        .last_state
                        .clone()
                        .narrow(2, 0, 2)
                        .unsqueeze_dim::<4>(2);
                    let zeros = Tensor::zeros([b, a, 1, 2], &pos.device());
                    raw + Tensor::cat(vec![pos, zeros], 3)
                }
            }
        });

        let agent_valid = batch.agent_valid();
        let (memory, endpoint_risk, horizon_weights) = match &self.profiler {
            None => (None, None, None),
            Some(profiler) => {
                let (ends, ends_valid) = match self.variant.risk_source() {
                    RiskSource::Predicted => (
                        {
                            let c = coarse
                                .clone()
                                .expect("variants with predicted endpoints have the coarse head");
                            if self.form.detach_coarse {
                                c.detach()
                            } else {
                                c
                            }
                        },
                        agent_valid.clone().unsqueeze_dim::<3>(2).expand([
                            b as i64,
                            a as i64,
                            HORIZONS as i64,
                        ]),
                    ),
                    RiskSource::ConstantVelocity => (
                        cv_end.clone(),
                        agent_valid.clone().unsqueeze_dim::<3>(2).expand([
                            b as i64,
                            a as i64,
                            HORIZONS as i64,
                        ]),
                    ),
                    RiskSource::GroundTruth => (
                        batch.endpoints.clone(),
                        batch.endpoints_valid.clone().bool_and(
                            agent_valid.clone().unsqueeze_dim::<3>(2).expand([
                                b as i64,
                                a as i64,
                                HORIZONS as i64,
                            ]),
                        ),
                    ),
                    RiskSource::None => unreachable!("no profiler without endpoint risk"),
                };
                // Neighbours only (the ego is the intention).
                let nbr = ends.slice([0..b, 1..a, 0..HORIZONS, 0..4]);
                let nbr_valid = ends_valid.slice([0..b, 1..a, 0..HORIZONS]);
                let risk = profiler.endpoint_risk(
                    &self.risk,
                    nbr,
                    nbr_valid,
                    self.risk_fields,
                    self.form.endpoint_risk,
                );
                let (p, w) = profiler.forward(risk.clone());
                (Some(p), Some(risk), w)
            }
        };

        let ego_ctx = narrow(ctx, 1, 0, 1).reshape([b, HISTORY_STEPS, d]);
        let (raw, logits) = self.decoder.forward(ego_ctx, memory);
        let c = logits.dims()[1];
        // raw: [B, c, 25, 7] = mu (2), sigma (2), rho, v (2).
        let ego_state = batch.last_state.clone().slice([0..b, 0..1, 0..4]);
        let cv_ego =
            cv(ego_state, self.future_t.clone(), FUTURE_STEPS).reshape([b, 1, FUTURE_STEPS, 4]);
        let pos_scale = self.pos_scale.clone().reshape([1, 1, FUTURE_STEPS, 2]);
        let vel_scale = self.vel_scale.clone().reshape([1, 1, FUTURE_STEPS, 2]);
        let (raw_mu, raw_sigma) = (narrow(raw.clone(), 3, 0, 2), narrow(raw.clone(), 3, 2, 2));
        let (raw_rho, raw_vel) = (narrow(raw.clone(), 3, 4, 1), narrow(raw, 3, 5, 2));
        let (mu, vel) = match self.form.output {
            OutputForm::Residual => (
                cv_ego.clone().narrow(3, 0, 2) + raw_mu * pos_scale.clone(),
                cv_ego.narrow(3, 2, 2) + raw_vel * vel_scale,
            ),
            // The ego is at the origin at t0.
            OutputForm::Direct => (raw_mu, raw_vel),
        };
        let (sigma, rho) = match self.form.sigma {
            SigmaForm::Softplus => (
                (softplus(raw_sigma, 1.0) + SIGMA_FLOOR) * pos_scale,
                raw_rho.tanh().mul_scalar(RHO_MAX),
            ),
            SigmaForm::ExpClip => (
                raw_sigma.clamp(LOG_SIGMA_MIN, LOG_SIGMA_MAX).exp(),
                raw_rho.clamp(-RHO_CLIP, RHO_CLIP),
            ),
        };
        let rho = rho.reshape([b, c, FUTURE_STEPS]);
        Prediction {
            mu,
            sigma,
            rho,
            vel,
            log_probs: log_softmax(logits, 1),
            coarse,
            endpoint_risk,
            horizon_weights,
        }
    }

    fn index(&self, idx: &[usize]) -> Tensor<1, Int> {
        let v: Vec<i64> = idx.iter().map(|i| *i as i64).collect();
        Tensor::from_data(TensorData::new(v, [idx.len()]), &self.future_t.device())
    }
}
