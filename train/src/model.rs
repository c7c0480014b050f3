//! The RHP model (METHOD.md, "Model"): spatial-temporal encoder, coarse-endpoint head,
//! risk-horizon profiler, AutoBots-style decoder and mode head, one Burn module per part.
//!
//! Conventions:
//! - Agents: axis `A = N + 1`, the ego first, then the N neighbour slots (padding masked).
//! - All positions and velocities are in the window's agent-centric frame (m, m/s).
//! - By default trajectory outputs and coarse endpoints are residuals over the constant-velocity
//!   extrapolation of each agent's state at t0, scaled by per-step scales measured on the
//!   training split ([`OutputScales`]); this keeps the network's outputs of order one. The
//!   paper's direct outputs, and every other deviation, are chosen by [`ModelForm`].
use crate::form::{EndpointRiskForm, ModelForm, OutputForm, RiskResidual, SigmaForm};
use crate::fused::norm::{add_norm, layer_norm};
use crate::fused::slice::narrow;
use crate::risk::RiskField;
use crate::variant::{RiskQuery, RiskSource, Variant};
use burn::config::Config;
use burn::module::{Initializer, Module, Param};
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::transformer::{
    TransformerDecoder, TransformerDecoderConfig, TransformerDecoderLayer,
};
use burn::nn::{
    LayerNorm, LayerNormConfig, Linear, LinearConfig, Lstm, LstmConfig, PositionalEncoding,
    PositionalEncodingConfig,
};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu, softplus};
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZON_INDEX, HORIZONS, STEP_S};
use rhp_schemas::risk::FieldParams;

/// Smallest sigma relative to its scale (keeps the Gaussian NLL finite).
pub const SIGMA_FLOOR: f64 = 1e-3;
/// Largest |rho| (keeps `1 - rho^2` away from 0 in f32).
pub const RHO_MAX: f64 = 0.99;
/// Bounds of `ln sigma` (sigma in m) in [`SigmaForm::ExpClip`] (the authors' bounds).
const LOG_SIGMA_MIN: f64 = -1.609;
const LOG_SIGMA_MAX: f64 = 5.0;
/// Largest |rho| in [`SigmaForm::ExpClip`] (the authors' hard clip).
const RHO_CLIP: f64 = 0.5;

/// Which of the two fields enter the endpoint risks of the profiler.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum RiskFields {
    /// Subjective and objective (two risk values per intention and horizon).
    Both,
    /// Subjective only.
    Subjective,
    /// Objective only.
    Objective,
}

/// Per-step output scales measured on the training split: RMS of the ego's future minus its
/// constant-velocity extrapolation, per future step and component.
#[derive(Config, Debug, PartialEq)]
pub struct OutputScales {
    /// Position scale (m), [FUTURE_STEPS * 2] row-major (step, x/y).
    pub pos: Vec<f32>,
    /// Velocity scale (m/s), [FUTURE_STEPS * 2] row-major (step, vx/vy).
    pub vel: Vec<f32>,
}

impl OutputScales {
    /// Unit scales (1 m, 1 m/s) everywhere.
    pub fn ones() -> Self {
        Self::new(vec![1.0; FUTURE_STEPS * 2], vec![1.0; FUTURE_STEPS * 2])
    }
}

/// Normalisation of the per-step input features: `(x - mean) / std`, measured on the
/// training split. Empty vectors mean no normalisation.
#[derive(Config, Debug, PartialEq)]
pub struct InputNorm {
    /// Mean per feature.
    pub mean: Vec<f32>,
    /// Standard deviation per feature (> 0).
    pub std: Vec<f32>,
}

impl InputNorm {
    /// No normalisation.
    pub fn identity() -> Self {
        Self::new(Vec::new(), Vec::new())
    }
}

/// Configuration of the whole model.
#[derive(Config, Debug)]
pub struct RhpConfig {
    /// Per-step input features F (the windows' `STEP_FEATURES`).
    pub n_features: usize,
    /// Intention trajectories J.
    pub n_intentions: usize,
    /// Risk field initial parameters.
    pub risk: FieldParams,
    /// Output scales from the training split.
    pub scales: OutputScales,
    /// Ablation variant.
    #[config(default = "Variant::Rhp")]
    pub variant: Variant,
    /// Hidden size D.
    #[config(default = 64)]
    pub d_model: usize,
    /// Attention heads.
    #[config(default = 4)]
    pub n_heads: usize,
    /// Feed-forward size of the decoder's transformer layers.
    #[config(default = 128)]
    pub d_ff: usize,
    /// Encoder blocks N_enc (spatial + temporal).
    #[config(default = 1)]
    pub encoder_layers: usize,
    /// Decoder layers M.
    #[config(default = 1)]
    pub decoder_layers: usize,
    /// Modes c.
    #[config(default = 6)]
    pub modes: usize,
    /// Dropout in attention and the decoder (0 keeps training deterministic).
    #[config(default = 0.0)]
    pub dropout: f64,
    /// Fields used for the endpoint risks.
    #[config(default = "RiskFields::Both")]
    pub risk_fields: RiskFields,
    /// Input normalisation.
    #[config(default = "InputNorm::identity()")]
    pub input_norm: InputNorm,
    /// Whether the decoder's cross-attention over P enters its residual through a learnable
    /// tanh gate that starts at 0 (see [`DecoderConfig::gated_risk_memory`]). Runs trained
    /// before the gate existed have no such field in `config.json` and read as `false`.
    #[config(default = true)]
    pub gated_risk_memory: bool,
    /// The choices where the project and the paper differ ([`crate::form`]). Runs trained
    /// before it existed read as the project's defaults.
    #[config(default = "ModelForm::new()")]
    pub form: ModelForm,
}

impl RhpConfig {
    /// Checks sizes (D divisible by the heads, at least one mode, ...).
    pub fn validate(&self) -> Result<(), String> {
        if self.d_model == 0 || self.n_heads == 0 || !self.d_model.is_multiple_of(self.n_heads) {
            return Err(format!(
                "d_model {} must be a positive multiple of n_heads {}",
                self.d_model, self.n_heads
            ));
        }
        if self.modes == 0 || self.n_features == 0 || self.decoder_layers == 0 {
            return Err("modes, n_features and decoder_layers must be >= 1".into());
        }
        if self.variant.risk_source() != RiskSource::None && self.n_intentions == 0 {
            return Err(format!(
                "variant {} needs intentions (J >= 1)",
                self.variant
            ));
        }
        if self.scales.pos.len() != FUTURE_STEPS * 2 || self.scales.vel.len() != FUTURE_STEPS * 2 {
            return Err("output scales must hold 25 x 2 values each".into());
        }
        if self
            .scales
            .pos
            .iter()
            .chain(&self.scales.vel)
            .any(|s| s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !s.is_finite())
        {
            return Err("output scales must be finite and > 0".into());
        }
        let norm = &self.input_norm;
        if !(norm.mean.is_empty() && norm.std.is_empty())
            && (norm.mean.len() != self.n_features
                || norm.std.len() != self.n_features
                || norm
                    .std
                    .iter()
                    .any(|s| s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)))
        {
            return Err(format!(
                "input normalisation must hold {} means and positive stds",
                self.n_features
            ));
        }
        self.risk.validate().map_err(|e| e.to_string())
    }

    /// Builds the model. `intentions` is [J, 5, 4] (x, y, vx, vy at the horizon ends 1..5 s,
    /// agent-centric frame); ignored (may be empty, J = 0) by variants without endpoint risk.
    pub fn init(&self, intentions: Tensor<3>, device: &Device) -> RhpModel {
        let d = self.d_model;
        let encoder = EncoderConfig::new(self.n_features, d, self.n_heads, self.encoder_layers)
            .with_dropout(self.dropout)
            .init(device);
        let coarse = self
            .variant
            .coarse_endpoints()
            .then(|| CoarseHeadConfig::new(d).init(device));
        let profiler = (self.variant.risk_source() != RiskSource::None).then(|| {
            ProfilerConfig::new(d, self.n_heads, self.n_risk_values())
                .with_query(self.variant.query())
                .with_dropout(self.dropout)
                .with_horizon_norm(self.form.horizon_norm)
                .init(intentions.clone(), device)
        });
        let decoder =
            DecoderConfig::new(d, self.n_heads, self.d_ff, self.decoder_layers, self.modes)
                .with_dropout(self.dropout)
                .with_risk_memory(profiler.is_some())
                .with_gated_risk_memory(self.gated_risk_memory)
                .with_risk_residual(self.form.risk_residual)
                .with_causal(self.form.causal_decoder)
                .init(device);
        let scale = |v: &Vec<f32>| {
            Tensor::<2>::from_data(TensorData::new(v.clone(), [FUTURE_STEPS, 2]), device)
        };
        let steps: Vec<f32> = (1..=FUTURE_STEPS)
            .map(|k| (k as f64 * STEP_S) as f32)
            .collect();
        let (mean, std) = if self.input_norm.mean.is_empty() {
            (vec![0.0; self.n_features], vec![1.0; self.n_features])
        } else {
            (self.input_norm.mean.clone(), self.input_norm.std.clone())
        };
        let feat =
            |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [self.n_features]), device);
        RhpModel {
            feature_mean: feat(mean),
            feature_std: feat(std),
            risk: RiskField::init(&self.risk, device),
            encoder,
            coarse,
            profiler,
            decoder,
            pos_scale: scale(&self.scales.pos),
            vel_scale: scale(&self.scales.vel),
            future_t: Tensor::from_data(TensorData::new(steps, [FUTURE_STEPS]), device),
            variant: self.variant,
            risk_fields: self.risk_fields,
            form: self.form.clone(),
        }
    }

    /// Risk values per intention and horizon: per field 1 total or 4 directional components.
    pub fn n_risk_values(&self) -> usize {
        let fields = match self.risk_fields {
            RiskFields::Both => 2,
            _ => 1,
        };
        fields * self.form.risk_values_per_field()
    }
}

/// One batch of windows as tensors, every agent axis `A = N + 1` with the ego first.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Raw per-step features [B, A, 16, F] (the model normalises them); values at missing
    /// steps are ignored.
    pub hist: Tensor<4>,
    /// Presence of each agent at each history step [B, A, 16] (ego always present).
    pub hist_valid: Tensor<3, Bool>,
    /// Raw state (x, y, vx, vy) of each agent at t0 [B, A, 4] (m, m/s), zero for padding.
    pub last_state: Tensor<3>,
    /// Ego future (x, y, vx, vy) [B, 25, 4] (m, m/s).
    pub ego_future: Tensor<3>,
    /// Ground-truth states at the horizon ends [B, A, 5, 4] (the ego's from its future).
    pub endpoints: Tensor<4>,
    /// Where `endpoints` exist [B, A, 5].
    pub endpoints_valid: Tensor<3, Bool>,
}

impl Batch {
    /// Batch size.
    pub fn len(&self) -> usize {
        self.hist.dims()[0]
    }

    /// Whether the batch holds no window.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Presence of each agent at t0 [B, A] (a filled slot).
    pub fn agent_valid(&self) -> Tensor<2, Bool> {
        let [b, a, t] = self.hist_valid.dims();
        self.hist_valid
            .clone()
            .slice([0..b, 0..a, t - 1..t])
            .reshape([b, a])
    }

    /// Moves every tensor to `device`.
    pub fn to_device(self, device: &Device) -> Self {
        Self {
            hist: self.hist.to_device(device),
            hist_valid: self.hist_valid.to_device(device),
            last_state: self.last_state.to_device(device),
            ego_future: self.ego_future.to_device(device),
            endpoints: self.endpoints.to_device(device),
            endpoints_valid: self.endpoints_valid.to_device(device),
        }
    }
}

/// The model's outputs for a batch.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Position means [B, c, 25, 2] (m).
    pub mu: Tensor<4>,
    /// Position standard deviations [B, c, 25, 2] (m), > 0.
    pub sigma: Tensor<4>,
    /// Correlation of x and y [B, c, 25], |rho| < 1.
    pub rho: Tensor<3>,
    /// Velocities [B, c, 25, 2] (m/s).
    pub vel: Tensor<4>,
    /// Log mode probabilities [B, c] (log-softmax).
    pub log_probs: Tensor<2>,
    /// Coarse endpoints of every agent [B, A, 5, 4] (variants with the coarse head).
    pub coarse: Option<Tensor<4>>,
    /// Endpoint risks [B, J, 5, R] (R = 1 or 2 fields; variants with endpoint risk).
    pub endpoint_risk: Option<Tensor<4>>,
    /// Horizon-importance weights [B, 5], averaged over intentions and heads (variants with
    /// the horizon attention).
    pub horizon_weights: Option<Tensor<2>>,
}

impl Prediction {
    /// Mode probabilities [B, c] (sum to 1).
    pub fn probs(&self) -> Tensor<2> {
        self.log_probs.clone().exp()
    }
}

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
    /// Forward pass (on Flex on a thread of rayon's pool: [`crate::fused::in_pool_on_flex`]).
    pub fn forward(&self, batch: &Batch) -> Prediction {
        crate::fused::in_pool_on_flex(&batch.hist, || self.forward_here(batch))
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

/// `layer.forward(x)` as one `[rows, D_in] x [D_in, D_out]` product over all leading axes.
///
/// Burn's `linear` keeps a batched product of one small matrix per leading index whenever the
/// second-to-last axis is a multiple of 32 or folding it would make the product "less square"
/// (e.g. `[1152, 16, 64]` or `[128, 100, 5, 6]` inputs): thousands of tiny products, each
/// paying the matmul kernel's set-up, forward and backward. Folding is always right here: the
/// weight is shared by every row. On Flex the product and the bias are one fused operation
/// ([`crate::fused::dense::linear`]).
pub fn dense<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    dense_then(layer, x, false)
}

/// `relu(layer.forward(x))`, as [`dense`] with the ReLU fused into the product on Flex
/// ([`crate::fused::dense::linear_relu`]).
pub fn dense_relu<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    dense_then(layer, x, true)
}

/// [`dense`], then the ReLU where `relu`, on `x` folded to `[rows, D_in]` over all its leading
/// axes and unfolded back.
fn dense_then<const D: usize>(layer: &Linear, x: Tensor<D>, relu: bool) -> Tensor<D> {
    let mut dims = x.dims();
    let d_in = dims[D - 1];
    let rows = x.reshape([dims[..D - 1].iter().product::<usize>(), d_in]);
    let (weight, bias) = (layer.weight.val(), layer.bias.as_ref().map(|b| b.val()));
    let y = if relu {
        crate::fused::dense::linear_relu(rows, weight, bias)
    } else {
        crate::fused::dense::linear(rows, weight, bias)
    };
    dims[D - 1] = y.dims()[1];
    y.reshape(dims)
}

/// `attn.forward(MhaInput::new(query, key, value).mask_pad(pad)).context`, the same maths with
/// the projections as [`dense`] products and, without attention dropout or quiet softmax, the
/// core as [`crate::fused::attention::attention`] (one fused operation on Flex).
pub fn mha(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    key: Tensor<3>,
    value: Tensor<3>,
    pad: Option<Tensor<2, Bool>>,
) -> Tensor<3> {
    if attn.dropout.prob != 0.0 || attn.quiet_softmax {
        let input = MhaInput::new(query, key, value);
        let input = match pad {
            Some(pad) => input.mask_pad(pad),
            None => input,
        };
        return attn.forward(input).context;
    }
    let ctx = crate::fused::attention::attention(
        dense(&attn.query, query),
        dense(&attn.key, key),
        dense(&attn.value, value),
        pad,
        attn.n_heads,
        1.0 / (attn.d_k as f32).sqrt(),
        attn.min_float as f32,
    );
    dense(&attn.output, ctx)
}

/// The epsilon of every LayerNorm in the model (Burn's default), set where each is built and
/// passed to the fused residual norms ([`crate::fused::norm`]; Burn's `LayerNorm` keeps it
/// private).
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// Configuration of one attention + GLU + residual LayerNorm block.
#[derive(Config, Debug)]
pub struct AttnGluConfig {
    /// Hidden size.
    pub d_model: usize,
    /// Heads.
    pub n_heads: usize,
    /// Attention dropout.
    #[config(default = 0.0)]
    pub dropout: f64,
}

impl AttnGluConfig {
    /// Builds the block.
    pub fn init(&self, device: &Device) -> AttnGlu {
        AttnGlu {
            attn: MultiHeadAttentionConfig::new(self.d_model, self.n_heads)
                .with_dropout(self.dropout)
                .init(device),
            gate: LinearConfig::new(self.d_model, 2 * self.d_model).init(device),
            norm: LayerNormConfig::new(self.d_model)
                .with_epsilon(LAYER_NORM_EPS)
                .init(device),
        }
    }
}

/// Multi-head self-attention, then a GLU, then a residual connection and LayerNorm.
#[derive(Module, Debug)]
pub struct AttnGlu {
    /// Self-attention.
    pub attn: MultiHeadAttention,
    /// Linear layer feeding the GLU (D -> 2D).
    pub gate: Linear,
    /// Residual LayerNorm.
    pub norm: LayerNorm,
}

impl AttnGlu {
    /// `x` [S, L, D] with `pad` [S, L] (true = missing, never attended to).
    pub fn forward(&self, x: Tensor<3>, pad: Tensor<2, Bool>) -> Tensor<3> {
        let att = mha(&self.attn, x.clone(), x.clone(), x.clone(), Some(pad));
        crate::fused::norm::glu_add_norm(x, dense(&self.gate, att), &self.norm, LAYER_NORM_EPS)
    }
}

/// Configuration of the spatial-temporal encoder.
#[derive(Config, Debug)]
pub struct EncoderConfig {
    /// Input features F.
    pub n_features: usize,
    /// Hidden size D.
    pub d_model: usize,
    /// Heads.
    pub n_heads: usize,
    /// Spatial + temporal blocks.
    pub n_layers: usize,
    /// Attention dropout.
    #[config(default = 0.0)]
    pub dropout: f64,
}

impl EncoderConfig {
    /// Builds the encoder.
    pub fn init(&self, device: &Device) -> Encoder {
        let block = || AttnGluConfig::new(self.d_model, self.n_heads).with_dropout(self.dropout);
        Encoder {
            embed: LinearConfig::new(self.n_features, self.d_model).init(device),
            lstm: LstmConfig::new(self.d_model, self.d_model, true).init(device),
            spatial: (0..self.n_layers).map(|_| block().init(device)).collect(),
            temporal: (0..self.n_layers).map(|_| block().init(device)).collect(),
            pos: PositionalEncodingConfig::new(self.d_model)
                .with_max_sequence_size(HISTORY_STEPS)
                .init(device),
        }
    }
}

/// Per-agent MLP + LSTM, then blocks of spatial (across agents, per step) and temporal
/// (across steps, per agent, with positional encoding) attention.
#[derive(Module, Debug)]
pub struct Encoder {
    /// Per-agent, per-step embedding (F -> D, ReLU).
    pub embed: Linear,
    /// LSTM over the history of each agent.
    pub lstm: Lstm,
    /// Spatial blocks.
    pub spatial: Vec<AttnGlu>,
    /// Temporal blocks.
    pub temporal: Vec<AttnGlu>,
    /// Sinusoidal positional encoding of the history steps.
    pub pos: PositionalEncoding,
}

impl Encoder {
    /// `hist` [B, A, T, F], `valid` [B, A, T] -> context [B, A, T, D].
    pub fn forward(&self, hist: Tensor<4>, valid: Tensor<3, Bool>) -> Tensor<4> {
        let [b, a, t, f] = hist.dims();
        let mask = valid.clone().float().unsqueeze_dim::<4>(3);
        // Whatever a missing step holds never enters the network.
        let missing = valid
            .clone()
            .bool_not()
            .unsqueeze_dim::<4>(3)
            .expand([b, a, t, f]);
        let hist = hist.mask_fill(missing, 0.0);
        let x = lstm_over_embedding(&self.embed, &self.lstm, hist.reshape([b * a, t, f]));
        let d = x.dims()[2];
        // Missing steps carry no information forward.
        let mut x = x.reshape([b, a, t, d]) * mask.clone();
        let pad = valid.bool_not(); // [B, A, T]
        let pad_spatial = pad.clone().swap_dims(1, 2).reshape([b * t, a]);
        let pad_temporal = pad.reshape([b * a, t]);
        for (sp, tp) in self.spatial.iter().zip(&self.temporal) {
            let s = x.swap_dims(1, 2).reshape([b * t, a, d]);
            let s = sp.forward(s, pad_spatial.clone());
            let s = s
                .reshape([b, t, a, d])
                .swap_dims(1, 2)
                .reshape([b * a, t, d]);
            let s = tp.forward(self.pos.forward(s), pad_temporal.clone());
            x = s.reshape([b, a, t, d]) * mask.clone();
        }
        x
    }
}

/// `lstm(relu(embed(x)))` for `x` [R, T, F] -> hidden states [R, T, H], the same maths as
/// `lstm.forward(relu(embed.forward(x)), None)` (zero initial state, sigmoid gates, tanh cell
/// and hidden activations, no clipping) in far fewer and larger tensor operations.
///
/// Burn's `Lstm::forward` runs eight `[R, D] x [D, H]` products per step and slices every step
/// out of (and assigns it back into) the full `[R, T, *]` tensors, whose backward passes each
/// allocate a zero tensor of the full size. Here the four gates' weights are concatenated
/// ([`lstm_weights`]). On Flex, the embedding and the input projections of all steps are two
/// large products and the recurrence is one fused operation ([`crate::fused::lstm`]); elsewhere
/// [`lstm_steps`] composes it step by step.
pub fn lstm_over_embedding(embed: &Linear, lstm: &Lstm, x: Tensor<3>) -> Tensor<3> {
    let [r, t, f] = x.dims();
    let (w_x, w_h, bias) = lstm_weights(lstm);
    if crate::fused::flex_input(&x).is_some() {
        let h = lstm.d_hidden;
        // Step-major rows ([T, R]) for the recurrence: in the model `x` is the (untracked)
        // input, so the reordering copies F values a row and costs nothing backward.
        let steps = x.clone().swap_dims(0, 1).reshape([t * r, f]);
        let xe = dense_relu(embed, steps);
        let zx = crate::fused::dense::linear(xe, w_x.clone(), bias.clone());
        if let Some(hidden) = crate::fused::lstm::recurrence(&zx.reshape([t, r, 4 * h]), &w_h) {
            return hidden;
        }
    }
    lstm_steps(embed, w_x, w_h, bias, x)
}

/// The LSTM's gate weights concatenated in the order input, forget, output, cell candidate:
/// input weights [D, 4H], recurrent weights [H, 4H], and the summed biases [4H] where there are
/// any.
pub fn lstm_weights(lstm: &Lstm) -> (Tensor<2>, Tensor<2>, Option<Tensor<1>>) {
    let forget = lstm
        .forget_gate
        .as_ref()
        .expect("the encoder's LSTM has a forget gate");
    // Gate order i, f, o (sigmoid), then the cell candidate g (tanh): one sigmoid over 3H.
    let gates = [&lstm.input_gate, forget, &lstm.output_gate, &lstm.cell_gate];
    let w_x = Tensor::cat(
        gates
            .iter()
            .map(|g| g.input_transform.weight.val())
            .collect(),
        1,
    );
    let w_h = Tensor::cat(
        gates
            .iter()
            .map(|g| g.hidden_transform.weight.val())
            .collect(),
        1,
    );
    let bias_of = |l: &Linear| l.bias.as_ref().map(|p| p.val());
    let biases: Vec<Tensor<1>> = gates
        .iter()
        .filter_map(
            |g| match (bias_of(&g.input_transform), bias_of(&g.hidden_transform)) {
                (Some(a), Some(b)) => Some(a + b),
                (Some(a), None) | (None, Some(a)) => Some(a),
                (None, None) => None,
            },
        )
        .collect();
    let bias = (biases.len() == 4).then(|| Tensor::cat(biases, 0));
    (w_x, w_h, bias)
}

/// `lstm(relu(embed(x)))` composed from Burn's operations step by step, from the weights of
/// [`lstm_weights`]: one `[x_t, h_{t-1}] [w_x; w_h]` product per step, the steps taken from the
/// input before it is tracked (the embedding applied per step), the hidden states stacked once
/// at the end.
pub fn lstm_steps(
    embed: &Linear,
    w_x: Tensor<2>,
    w_h: Tensor<2>,
    bias: Option<Tensor<1>>,
    x: Tensor<3>,
) -> Tensor<3> {
    let [r, t, f] = x.dims();
    let h = w_h.dims()[0];
    let w = Tensor::cat(vec![w_x.clone(), w_h], 0); // [D + H, 4H]
    let mut hidden: Option<Tensor<2>> = None;
    let mut cell: Option<Tensor<2>> = None;
    let mut outputs = Vec::with_capacity(t);
    for s in 0..t {
        // `x` is an input (not tracked): slicing it costs nothing in the backward pass.
        let xs = x.clone().narrow(1, s, 1).reshape([r, f]);
        let xs = relu(embed.forward(xs));
        // At t = 0 the state is zero: its products vanish, so only the input part is computed.
        let z = match &hidden {
            None => xs.matmul(w_x.clone()),
            Some(hp) => Tensor::cat(vec![xs, hp.clone()], 1).matmul(w.clone()),
        };
        let z = match &bias {
            Some(bias) => z + bias.clone().unsqueeze_dim::<2>(0),
            None => z,
        };
        let ifo = burn::tensor::activation::sigmoid(z.clone().narrow(1, 0, 3 * h));
        let g = z.narrow(1, 3 * h, h).tanh();
        let i = ifo.clone().narrow(1, 0, h);
        let o = ifo.clone().narrow(1, 2 * h, h);
        let c = match cell {
            None => i * g,
            Some(cp) => ifo.narrow(1, h, h) * cp + i * g,
        };
        let hs = o * c.clone().tanh();
        outputs.push(hs.clone());
        hidden = Some(hs);
        cell = Some(c);
    }
    Tensor::stack(outputs, 1)
}

/// Configuration of the coarse-endpoint head.
#[derive(Config, Debug)]
pub struct CoarseHeadConfig {
    /// Hidden size D.
    pub d_model: usize,
}

impl CoarseHeadConfig {
    /// Builds the head.
    pub fn init(&self, device: &Device) -> CoarseHead {
        CoarseHead {
            hidden: LinearConfig::new(self.d_model, self.d_model).init(device),
            out: LinearConfig::new(self.d_model, HORIZONS * 4).init(device),
        }
    }
}

/// A light MLP predicting every agent's (x, y, vx, vy) at the 5 horizon ends, as scaled
/// residuals over constant velocity.
#[derive(Module, Debug)]
pub struct CoarseHead {
    /// Hidden layer.
    pub hidden: Linear,
    /// Output layer (D -> 5 * 4).
    pub out: Linear,
}

impl CoarseHead {
    /// `ctx` [B, A, D] (the context at t0) -> scaled residuals [B, A, 5, 4].
    pub fn forward(&self, ctx: Tensor<3>) -> Tensor<4> {
        let [b, a, _] = ctx.dims();
        dense(&self.out, dense_relu(&self.hidden, ctx)).reshape([b, a, HORIZONS, 4])
    }
}

/// Configuration of the risk-horizon profiler.
#[derive(Config, Debug)]
pub struct ProfilerConfig {
    /// Hidden size D.
    pub d_model: usize,
    /// Heads of the horizon attention.
    pub n_heads: usize,
    /// Risk values per intention and horizon (1 or 2).
    pub n_risk: usize,
    /// How the horizon attention is queried (or bypassed).
    #[config(default = "RiskQuery::Horizon(0)")]
    pub query: RiskQuery,
    /// Attention dropout.
    #[config(default = 0.0)]
    pub dropout: f64,
    /// LayerNorm over the embeddings before the horizon attention ([`ModelForm::horizon_norm`]).
    #[config(default = false)]
    pub horizon_norm: bool,
}

impl ProfilerConfig {
    /// Builds the profiler around the intentions [J, 5, 4].
    pub fn init(&self, intentions: Tensor<3>, device: &Device) -> Profiler {
        let d = self.d_model;
        // Fixed per-component scale of the intention states: the largest magnitude (>= 1).
        let scale = intentions
            .clone()
            .abs()
            .max_dims(&[0, 1])
            .clamp_min(1.0)
            .reshape([1, 1, 4]);
        Profiler {
            embed_in: LinearConfig::new(4 + self.n_risk, d).init(device),
            embed_out: LinearConfig::new(d, d).init(device),
            horizon: Initializer::Normal {
                mean: 0.0,
                std: 0.1,
            }
            .init([HORIZONS, d], device),
            learned_query: matches!(self.query, RiskQuery::Learned).then(|| {
                Initializer::Normal {
                    mean: 0.0,
                    std: 1.0,
                }
                .init([1, d], device)
            }),
            attn: MultiHeadAttentionConfig::new(d, self.n_heads)
                .with_dropout(self.dropout)
                .init(device),
            norm: LayerNormConfig::new(d)
                .with_epsilon(LAYER_NORM_EPS)
                .init(device),
            horizon_norm: self.horizon_norm.then(|| {
                LayerNormConfig::new(d)
                    .with_epsilon(LAYER_NORM_EPS)
                    .init(device)
            }),
            intentions_scaled: intentions.clone() / scale,
            intentions,
            query: self.query,
        }
    }
}

/// Endpoint risks of the J intentions, risk embeddings, and the horizon attention.
#[derive(Module, Debug)]
pub struct Profiler {
    /// Embedding MLP input layer ((x, y, vx, vy) scaled + risks -> D).
    pub embed_in: Linear,
    /// Embedding MLP output layer.
    pub embed_out: Linear,
    /// Learned horizon embedding [5, D].
    pub horizon: Param<Tensor<2>>,
    /// Learned query [1, D] (variant E).
    pub learned_query: Option<Param<Tensor<2>>>,
    /// Horizon cross-attention.
    pub attn: MultiHeadAttention,
    /// LayerNorm of the aggregated risk features.
    pub norm: LayerNorm,
    /// LayerNorm of the embeddings before the horizon attention (where the form has it).
    pub horizon_norm: Option<LayerNorm>,
    /// Intentions [J, 5, 4] (m, m/s; constant).
    pub intentions: Tensor<3>,
    /// Intentions scaled per component for the embedding [J, 5, 4] (constant).
    pub intentions_scaled: Tensor<3>,
    /// Query mode.
    #[module(skip)]
    pub query: RiskQuery,
}

impl Profiler {
    /// `R_t^j = sum_i F(I_t^j, G_t^i)` over valid neighbours: `nbr` [B, N, 5, 4] with
    /// `valid` [B, N, 5] -> [B, J, 5, R].
    pub fn endpoint_risk(
        &self,
        field: &RiskField,
        nbr: Tensor<4>,
        valid: Tensor<3, Bool>,
        fields: RiskFields,
        form: EndpointRiskForm,
    ) -> Tensor<4> {
        let [b, n, e, _] = nbr.dims();
        let j = self.intentions.dims()[0];
        let per_field = match form {
            EndpointRiskForm::Totals => 1,
            EndpointRiskForm::Directional => 4,
        };
        let r = match fields {
            RiskFields::Both => 2,
            _ => 1,
        } * per_field;
        if n == 0 {
            // No neighbour slot at all: no risk (zero-sized tensors are avoided on purpose).
            return Tensor::zeros([b, j, e, r], &nbr.device());
        }
        let values = field.values();
        let both = match form {
            EndpointRiskForm::Totals => {
                crate::fused::risk::endpoint_risk(&values, &self.intentions, &nbr, &valid)
                    .unwrap_or_else(|| {
                        crate::fused::risk::endpoint_risk_composed(
                            &values,
                            &self.intentions,
                            &nbr,
                            &valid,
                        )
                    })
            }
            // The fused kernel sums totals only; the components take the composed path.
            EndpointRiskForm::Directional => crate::fused::risk::endpoint_risk_directional(
                &values,
                &self.intentions,
                &nbr,
                &valid,
            ),
        };
        match fields {
            RiskFields::Both => both,
            RiskFields::Subjective => both.narrow(3, 0, per_field),
            RiskFields::Objective => both.narrow(3, per_field, per_field),
        }
    }

    /// Risk embeddings and the horizon attention: `risk` [B, J, 5, R] -> (P [B, L, D] memory for
    /// the decoder, horizon-importance weights [B, 5] where the attention is used).
    pub fn forward(&self, risk: Tensor<4>) -> (Tensor<3>, Option<Tensor<2>>) {
        let (p, w) = self.forward_per_intention(risk);
        (
            p,
            w.map(|w| {
                let [b, _, e] = w.dims();
                w.mean_dim(1).reshape([b, e])
            }),
        )
    }

    /// [`Self::forward`] with the horizon-importance weights of each intention [B, J, 5]
    /// (averaged over heads only), before their average over the intentions.
    pub fn forward_per_intention(&self, risk: Tensor<4>) -> (Tensor<3>, Option<Tensor<3>>) {
        let [b, j, e, _] = risk.dims();
        let inten = self
            .intentions_scaled
            .clone()
            .unsqueeze_dim::<4>(0)
            .expand([b as i64, j as i64, e as i64, 4]);
        let x = Tensor::cat(vec![inten, risk], 3);
        let emb = dense(&self.embed_out, dense_relu(&self.embed_in, x));
        let d = emb.dims()[3];
        let emb = emb + self.horizon.val().reshape([1, 1, e, d]);
        let emb = match &self.horizon_norm {
            Some(norm) => layer_norm(emb, norm, LAYER_NORM_EPS),
            None => emb,
        };
        let keys = emb.clone().reshape([b * j, e, d]);
        let query = match self.query {
            RiskQuery::Direct => {
                let p = keys.reshape([b, j * e, d]);
                return (layer_norm(p, &self.norm, LAYER_NORM_EPS), None);
            }
            RiskQuery::LastOnly => {
                let p = narrow(keys, 1, e - 1, 1).reshape([b, j, d]);
                return (layer_norm(p, &self.norm, LAYER_NORM_EPS), None);
            }
            RiskQuery::Horizon(k) => narrow(keys.clone(), 1, k, 1),
            RiskQuery::Mean => keys.clone().mean_dim(1),
            RiskQuery::Learned => self
                .learned_query
                .as_ref()
                .expect("learned query exists for RiskQuery::Learned")
                .val()
                .reshape([1, 1, d])
                .expand([(b * j) as i64, 1, d as i64]),
        };
        let (context, weights) = attend_one(&self.attn, query, keys);
        let p = layer_norm(context.reshape([b, j, d]), &self.norm, LAYER_NORM_EPS);
        // weights [B*J, 5, H] -> mean over heads -> [B, J, 5].
        let h = weights.dims()[2];
        let w = weights.reshape([b, j, e, h]).mean_dim(3).reshape([b, j, e]);
        (p, Some(w))
    }
}

/// `attn` with a single query per sequence: `query` [S, 1, D] over `kv` [S, L, D] (keys and
/// values) -> (context [S, 1, D], attention weights [S, L, H]), the same maths as
/// `attn.forward(MhaInput::new(query, kv.clone(), kv))` (whose weights are [S, H, 1, L]).
///
/// With one query per sequence the key and value projections of the L tokens need not be
/// computed: per head h, `(kv_l W_k + b_k)_h . q_h = kv_l . (W_k,h q_h) + b_k,h . q_h`, and
/// `sum_l w_lh (kv_l W_v + b_v)_h = (sum_l w_lh kv_l) W_v,h + (sum_l w_lh) b_v,h`. This turns
/// the two [S * L, D] x [D, D] projections into products of the size of one query.
pub fn attend_one(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    kv: Tensor<3>,
) -> (Tensor<3>, Tensor<3>) {
    attend_one_with(attn, query, kv, true)
}

/// [`attend_one`], through the fused kernel on Flex where `fusable` and the attention has no
/// dropout and a plain softmax, composed from Burn's operations otherwise.
fn attend_one_with(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    kv: Tensor<3>,
    fusable: bool,
) -> (Tensor<3>, Tensor<3>) {
    let [s, _, d] = kv.dims();
    let (h, dk) = (attn.n_heads, attn.d_k);
    let l = kv.dims()[1];
    let q = dense(&attn.query, query).reshape([s, h, dk]);
    let wk = attn.key.weight.val().reshape([d, h, dk]).swap_dims(0, 1); // [H, D, dk]
    let scale = 1.0 / (dk as f32).sqrt();
    let fused = fusable && attn.dropout.prob == 0.0 && !attn.quiet_softmax;
    // u[s, h, :] = W_k,h q_h: [H, D, dk] x [H, dk, S] -> [H, D, S] -> [S, H, D]. The key
    // bias adds b_k,h . q_h to every token's score of a head, which the softmax cancels: the
    // fused path leaves it out, the composed one keeps the literal maths.
    let u = wk.matmul(q.clone().permute([1, 2, 0])).permute([2, 0, 1]);
    let fused = fused
        .then(|| crate::fused::single_query::pooled_and_weights(&u, &kv, scale))
        .flatten();
    let (weights, pooled) = match fused {
        Some(out) => {
            let pooled = narrow(out.clone(), 2, 0, d); // [S, H, D]
            (narrow(out, 2, d, l).swap_dims(1, 2), pooled)
        }
        None => {
            let mut scores = kv.clone().matmul(u.swap_dims(1, 2)); // [S, L, H]
            if let Some(bk) = &attn.key.bias {
                let qb = (q * bk.val().reshape([1, h, dk]))
                    .sum_dim(2)
                    .reshape([s, 1, h]);
                scores = scores + qb;
            }
            let scores = scores.mul_scalar(scale);
            let weights = if attn.quiet_softmax {
                burn::tensor::activation::quiet_softmax(scores, 1)
            } else {
                burn::tensor::activation::softmax(scores, 1)
            };
            let weights = attn.dropout.forward(weights);
            // Weighted sums of the raw tokens per head [S, H, D].
            let pooled = weights.clone().swap_dims(1, 2).matmul(kv);
            (weights, pooled)
        }
    };
    // The value projection per head.
    let wv = attn.value.weight.val().reshape([d, h, dk]).swap_dims(0, 1); // [H, D, dk]
    let mut ctx = pooled.swap_dims(0, 1).matmul(wv).swap_dims(0, 1); // [S, H, dk]
    if let Some(bv) = &attn.value.bias {
        // The weights sum to 1 without dropout; with it, their sum scales the bias as there.
        let wsum = weights.clone().sum_dim(1).reshape([s, h, 1]);
        ctx = ctx + wsum * bv.val().reshape([1, h, dk]);
    }
    (dense(&attn.output, ctx.reshape([s, 1, d])), weights)
}

/// Configuration of the decoder and mode head.
#[derive(Config, Debug)]
pub struct DecoderConfig {
    /// Hidden size D.
    pub d_model: usize,
    /// Heads.
    pub n_heads: usize,
    /// Feed-forward size.
    pub d_ff: usize,
    /// Layers M.
    pub n_layers: usize,
    /// Modes c.
    pub modes: usize,
    /// Whether each layer first cross-attends over the risk features P.
    #[config(default = true)]
    pub risk_memory: bool,
    /// Whether that cross-attention's output is scaled by `tanh(g)` with a learnable `g`
    /// initialised to 0 before it joins the residual. Why: P is dominated by the intentions,
    /// which every sample shares, so at initialisation the attention adds nearly the same
    /// vector to all c x 25 query tokens and, being much larger than the Xavier-initialised
    /// queries, the LayerNorm after it washes out which mode and step a token is. With the
    /// gate the decoder starts as the risk-free one and lets P in as it learns to use it.
    #[config(default = true)]
    pub gated_risk_memory: bool,
    /// The residual around that cross-attention.
    #[config(default = "RiskResidual::Norm")]
    pub risk_residual: RiskResidual,
    /// Whether each mode's self-attention over its 25 steps is causal.
    #[config(default = false)]
    pub causal: bool,
    /// Dropout.
    #[config(default = 0.0)]
    pub dropout: f64,
}

impl DecoderConfig {
    /// Builds the decoder.
    pub fn init(&self, device: &Device) -> Decoder {
        let d = self.d_model;
        Decoder {
            queries: Initializer::XavierUniform { gain: 1.0 }.init_with(
                [self.modes, FUTURE_STEPS, d],
                Some(FUTURE_STEPS * d),
                Some(self.modes * d),
                device,
            ),
            risk_attn: if self.risk_memory {
                (0..self.n_layers)
                    .map(|_| {
                        MultiHeadAttentionConfig::new(d, self.n_heads)
                            .with_dropout(self.dropout)
                            .init(device)
                    })
                    .collect()
            } else {
                Vec::new()
            },
            risk_gate: if self.risk_memory && self.gated_risk_memory {
                (0..self.n_layers)
                    .map(|_| Initializer::Zeros.init([1], device))
                    .collect()
            } else {
                Vec::new()
            },
            risk_norm: if self.risk_memory && self.risk_residual == RiskResidual::Norm {
                (0..self.n_layers)
                    .map(|_| {
                        LayerNormConfig::new(d)
                            .with_epsilon(LAYER_NORM_EPS)
                            .init(device)
                    })
                    .collect()
            } else {
                Vec::new()
            },
            layers: (0..self.n_layers)
                .map(|_| {
                    TransformerDecoderConfig::new(d, self.d_ff, self.n_heads, 1)
                        .with_dropout(self.dropout)
                        .with_layer_norm_eps(LAYER_NORM_EPS)
                        .init(device)
                })
                .collect(),
            out_hidden: LinearConfig::new(d, d).init(device),
            out: LinearConfig::new(d, 7).init(device),
            mode_hidden: LinearConfig::new(d, d).init(device),
            mode_out: LinearConfig::new(d, 1).init(device),
            causal: self.causal,
        }
    }
}

/// AutoBots-style decoder: c learnable queries [c, 25, D]; each layer cross-attends over the
/// risk features P, then a transformer decoder layer (self-attention over the steps of a mode,
/// cross-attention over the ego's encoded history, feed-forward). An MLP maps the queries to
/// 7 values per mode and step; another MLP + softmax gives the mode probabilities.
#[derive(Module, Debug)]
pub struct Decoder {
    /// Learnable trajectory queries [c, 25, D] (Xavier uniform).
    pub queries: Param<Tensor<3>>,
    /// Cross-attention over P, one per layer (empty without risk features).
    pub risk_attn: Vec<MultiHeadAttention>,
    /// Gates `g` of the risk cross-attention, one [1] per layer (empty when ungated):
    /// its output is scaled by `tanh(g)`.
    pub risk_gate: Vec<Param<Tensor<1>>>,
    /// Residual LayerNorm after the risk cross-attention (empty with a plain residual).
    pub risk_norm: Vec<LayerNorm>,
    /// Transformer decoder layers.
    pub layers: Vec<TransformerDecoder>,
    /// Output MLP hidden layer.
    pub out_hidden: Linear,
    /// Output layer (D -> 7).
    pub out: Linear,
    /// Mode head hidden layer.
    pub mode_hidden: Linear,
    /// Mode head output (D -> 1 logit per mode).
    pub mode_out: Linear,
    /// Whether the self-attention over the steps is causal.
    #[module(skip)]
    pub causal: bool,
}

impl Decoder {
    /// `ego_ctx` [B, 16, D], `memory` P [B, L, D] -> (raw outputs [B, c, 25, 7], logits [B, c]).
    pub fn forward(&self, ego_ctx: Tensor<3>, memory: Option<Tensor<3>>) -> (Tensor<4>, Tensor<2>) {
        let [b, _, d] = ego_ctx.dims();
        let q0 = self.queries.val();
        let c = q0.dims()[0];
        let mut q =
            q0.unsqueeze_dim::<4>(0)
                .expand([b as i64, c as i64, FUTURE_STEPS as i64, d as i64]);
        for (m, layer) in self.layers.iter().enumerate() {
            if let (Some(p), Some(attn)) = (&memory, self.risk_attn.get(m)) {
                // Cross-attention is independent per query token, so the c * 25 queries of a
                // sample attend over its P at once (the same as copying P per mode).
                let flat = q.clone().reshape([b, c * FUTURE_STEPS, d]);
                let att = mha(attn, flat.clone(), p.clone(), p.clone(), None);
                let att = match self.risk_gate.get(m) {
                    Some(g) => att * g.val().tanh().reshape([1, 1, 1]),
                    None => att,
                };
                let sum = match self.risk_norm.get(m) {
                    Some(norm) => add_norm(flat, att, norm, LAYER_NORM_EPS),
                    None => flat + att,
                };
                q = sum.reshape([b, c, FUTURE_STEPS, d]);
            }
            for sub in &layer.layers {
                q = decoder_layer(sub, q, &ego_ctx, self.causal);
            }
        }
        let raw = dense(&self.out, dense_relu(&self.out_hidden, q.clone()));
        let pooled = q.mean_dim(2).reshape([b, c, d]);
        let logits = dense(&self.mode_out, dense_relu(&self.mode_hidden, pooled)).reshape([b, c]);
        (raw, logits)
    }
}

/// One transformer decoder layer over the queries `q` [B, c, 25, D] of every mode, with the
/// ego context `ctx` [B, 16, D] as its memory: `layer.forward` on the targets [B * c, 25, D]
/// and the memory copied per mode, computed without the copies.
///
/// The self-attention runs per mode, as there. The cross-attention is independent per query
/// token and every mode of a sample attends over the same memory, so the c * 25 queries of a
/// sample attend at once: the keys and values are projected once per sample, not c times.
///
/// With `causal`, step t of a mode attends to steps 0..=t only (Burn's attention with an
/// autoregressive mask: the fused core takes padding masks only).
pub fn decoder_layer(
    layer: &TransformerDecoderLayer,
    q: Tensor<4>,
    ctx: &Tensor<3>,
    causal: bool,
) -> Tensor<4> {
    let [b, c, t, d] = q.dims();
    let x = q.reshape([b * c, t, d]);
    // `x + branch`, normalised by `norm` where the layer normalises after the sum (post-norm).
    let add = |x: Tensor<3>, branch: Tensor<3>, norm: &LayerNorm| {
        if layer.norm_first {
            x + branch
        } else {
            add_norm(x, branch, norm, LAYER_NORM_EPS)
        }
    };
    let residual = if layer.norm_first {
        layer.norm_3.forward(x.clone())
    } else {
        x.clone()
    };
    let att = if causal {
        let mask = burn::nn::attention::generate_autoregressive_mask(b * c, t, &residual.device());
        layer
            .self_attn
            .forward(MhaInput::self_attn(residual).mask_attn(mask))
            .context
    } else {
        mha(
            &layer.self_attn,
            residual.clone(),
            residual.clone(),
            residual,
            None,
        )
    };
    let x = add(x, layer.dropout.forward(att), &layer.norm_1).reshape([b, c * t, d]);
    let residual = if layer.norm_first {
        layer.norm_1.forward(x.clone())
    } else {
        x.clone()
    };
    let att = mha(&layer.cross_attn, residual, ctx.clone(), ctx.clone(), None);
    let x = add(x, layer.dropout.forward(att), &layer.norm_2);
    let residual = if layer.norm_first {
        layer.norm_2.forward(x.clone())
    } else {
        x.clone()
    };
    let ff = &layer.pwff;
    let inner = dense(&ff.linear_inner, residual);
    let inner = match &ff.activation {
        burn::nn::activation::Activation::Gelu(g) if !g.approximate => {
            crate::fused::activation::gelu(inner)
        }
        other => other.forward(inner),
    };
    let ff_out = dense(&ff.linear_outer, ff.dropout.forward(inner));
    let x = add(x, layer.dropout.forward(ff_out), &layer.norm_3);
    x.reshape([b, c, t, d])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::LossConfig;
    use crate::synthetic;

    const F: usize = 6;

    fn config(variant: Variant, j: usize) -> RhpConfig {
        RhpConfig::new(
            F,
            j,
            FieldParams::defaults_at(28.0, 1.9),
            OutputScales::ones(),
        )
        .with_variant(variant)
        .with_d_model(16)
        .with_n_heads(2)
        .with_d_ff(32)
        .with_modes(3)
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn max_abs_diff(a: &Prediction, b: &Prediction) -> f32 {
        let d = |x: Tensor<4>, y: Tensor<4>| values((x - y).abs().max());
        [
            d(a.mu.clone(), b.mu.clone()),
            d(a.sigma.clone(), b.sigma.clone()),
            d(a.vel.clone(), b.vel.clone()),
            values((a.rho.clone() - b.rho.clone()).abs().max()),
            values((a.log_probs.clone() - b.log_probs.clone()).abs().max()),
        ]
        .iter()
        .flatten()
        .fold(0.0f32, |m, v| m.max(*v))
    }

    #[test]
    fn shapes_probabilities_and_ranges() {
        let device = Device::flex();
        device.seed(1);
        let cfg = config(Variant::Rhp, 7);
        cfg.validate().unwrap();
        let model = cfg.init(synthetic::intentions(7, 1, &device), &device);
        let batch = synthetic::batch(3, 4, F, 2, &device);
        let p = model.forward(&batch);
        assert_eq!(p.mu.dims(), [3, 3, FUTURE_STEPS, 2]);
        assert_eq!(p.sigma.dims(), [3, 3, FUTURE_STEPS, 2]);
        assert_eq!(p.rho.dims(), [3, 3, FUTURE_STEPS]);
        assert_eq!(p.vel.dims(), [3, 3, FUTURE_STEPS, 2]);
        assert_eq!(p.coarse.as_ref().unwrap().dims(), [3, 5, HORIZONS, 4]);
        assert_eq!(
            p.endpoint_risk.as_ref().unwrap().dims(),
            [3, 7, HORIZONS, 2]
        );
        let probs = values(p.probs().sum_dim(1));
        assert!(probs.iter().all(|s| (s - 1.0).abs() < 1e-5), "{probs:?}");
        let w = values(p.horizon_weights.clone().unwrap().sum_dim(1));
        assert!(w.iter().all(|s| (s - 1.0).abs() < 1e-5), "{w:?}");
        assert!(values(p.sigma.clone()).iter().all(|s| *s > 0.0));
        assert!(values(p.rho.clone()).iter().all(|r| r.abs() < 1.0));
        assert!(values(p.mu.clone()).iter().all(|m| m.is_finite()));
    }

    #[test]
    fn the_closed_risk_gate_keeps_p_out_until_it_opens() {
        let device = Device::flex();
        device.seed(5);
        let ego_ctx = Tensor::<3>::random(
            [2, HISTORY_STEPS, 16],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let p1 = Tensor::<3>::random(
            [2, 7, 16],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let p2 = Tensor::<3>::random(
            [2, 7, 16],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let diff = |d: &Decoder| {
            let (a, la) = d.forward(ego_ctx.clone(), Some(p1.clone()));
            let (b, lb) = d.forward(ego_ctx.clone(), Some(p2.clone()));
            values((a - b).abs().max())[0].max(values((la - lb).abs().max())[0])
        };
        let cfg = DecoderConfig::new(16, 2, 32, 2, 3);
        let mut gated = cfg.init(&device);
        assert_eq!(gated.risk_gate.len(), 2);
        assert_eq!(diff(&gated), 0.0, "a closed gate lets P through");
        gated.risk_gate = gated
            .risk_gate
            .into_iter()
            .map(|g| g.map(|t| t.add_scalar(0.5)))
            .collect();
        assert!(diff(&gated) > 1e-4, "an open gate must let P through");
        let ungated = cfg.clone().with_gated_risk_memory(false).init(&device);
        assert!(ungated.risk_gate.is_empty());
        assert!(diff(&ungated) > 1e-4);
    }

    #[test]
    fn extreme_outputs_keep_sigma_positive_and_rho_inside() {
        // Push the decoder's raw outputs far out by scaling its output layer.
        let device = Device::flex();
        device.seed(3);
        let mut model =
            config(Variant::A, 0).init(Tensor::zeros([0, HORIZONS, 4], &device), &device);
        let w = model.decoder.out.weight.val().mul_scalar(1e4);
        model.decoder.out.weight = Param::from_tensor(w);
        let p = model.forward(&synthetic::batch(4, 2, F, 4, &device));
        assert!(
            values(p.sigma.clone())
                .iter()
                .all(|s| *s > 0.0 && s.is_finite())
        );
        assert!(values(p.rho.clone()).iter().all(|r| r.abs() < 1.0));
    }

    #[test]
    fn no_neighbours_and_empty_slots_work() {
        let device = Device::flex();
        device.seed(5);
        let model = config(Variant::Rhp, 4).init(synthetic::intentions(4, 2, &device), &device);
        // N = 0: the ego alone.
        let p = model.forward(&synthetic::batch(2, 0, F, 6, &device));
        assert!(values(p.mu.clone()).iter().all(|m| m.is_finite()));
        let risk = values(p.endpoint_risk.clone().unwrap());
        assert!(
            risk.iter().all(|r| *r == 0.0),
            "no neighbour, no endpoint risk"
        );
        // N = 5 slots, all empty: the same prediction as N = 0.
        let mut rng_batch = synthetic::batch(2, 0, F, 6, &device);
        let pad = |t: Tensor<4>, n: usize| {
            let [b, _, x, y] = t.dims();
            Tensor::cat(vec![t, Tensor::zeros([b, n, x, y], &device)], 1)
        };
        let [b, _, h] = rng_batch.hist_valid.dims();
        rng_batch.hist = pad(rng_batch.hist, 5);
        rng_batch.endpoints = pad(rng_batch.endpoints, 5);
        let none = Tensor::<3>::zeros([b, 5, h], &device).greater_elem(0.5);
        rng_batch.hist_valid = Tensor::cat(vec![rng_batch.hist_valid, none], 1);
        let [_, _, e] = rng_batch.endpoints_valid.dims();
        rng_batch.endpoints_valid = Tensor::cat(
            vec![
                rng_batch.endpoints_valid,
                Tensor::<3>::zeros([b, 5, e], &device).greater_elem(0.5),
            ],
            1,
        );
        rng_batch.last_state = Tensor::cat(
            vec![rng_batch.last_state, Tensor::zeros([b, 5, 4], &device)],
            1,
        );
        let q = model.forward(&rng_batch);
        assert!(max_abs_diff(&p, &q) < 1e-5, "diff {}", max_abs_diff(&p, &q));
    }

    #[test]
    fn padded_slots_do_not_change_the_output() {
        let device = Device::flex();
        device.seed(7);
        for variant in [Variant::Rhp, Variant::II, Variant::III, Variant::D] {
            let model = config(variant, 5).init(synthetic::intentions(5, 3, &device), &device);
            let batch = synthetic::batch(4, 6, F, 8, &device);
            let p = model.forward(&batch);
            // Garbage wherever a slot or step is missing.
            let garbage = |t: Tensor<4>, keep: Tensor<4, Bool>| {
                let noise = Tensor::<4>::random(
                    t.dims(),
                    burn::tensor::Distribution::Uniform(-50.0, 50.0),
                    &device,
                );
                t.mask_where(keep.bool_not(), noise)
            };
            let mut g = batch.clone();
            let dims = batch.hist.dims();
            g.hist = garbage(
                batch.hist.clone(),
                batch.hist_valid.clone().unsqueeze_dim::<4>(3).expand(dims),
            );
            let dims = batch.endpoints.dims();
            g.endpoints = garbage(
                batch.endpoints.clone(),
                batch
                    .endpoints_valid
                    .clone()
                    .unsqueeze_dim::<4>(3)
                    .expand(dims),
            );
            let [b, a, _] = batch.last_state.dims();
            let keep = batch
                .agent_valid()
                .unsqueeze_dim::<3>(2)
                .expand([b, a, 4])
                .unsqueeze_dim::<4>(3);
            g.last_state =
                garbage(batch.last_state.clone().unsqueeze_dim::<4>(3), keep).reshape([b, a, 4]);
            let q = model.forward(&g);
            assert_eq!(max_abs_diff(&p, &q), 0.0, "variant {variant}");
        }
    }

    #[test]
    fn every_variant_runs_and_differentiates() {
        let device = Device::flex().autodiff();
        device.seed(9);
        let batch = synthetic::batch(3, 3, F, 10, &device);
        for variant in Variant::ALL {
            let cfg = config(variant, 4);
            let model = cfg.init(synthetic::intentions(4, 4, &device), &device);
            assert_eq!(
                model.coarse.is_some(),
                variant.coarse_endpoints(),
                "{variant}"
            );
            assert_eq!(
                model.profiler.is_some(),
                variant.risk_source() != RiskSource::None,
                "{variant}"
            );
            let p = model.forward(&batch);
            let with_attention = matches!(
                variant.query(),
                RiskQuery::Learned | RiskQuery::Mean | RiskQuery::Horizon(_)
            ) && model.profiler.is_some();
            assert_eq!(p.horizon_weights.is_some(), with_attention, "{variant}");
            let loss = LossConfig::new().forward(&model, &p, &batch);
            let v = loss.values();
            assert!(v.iter().all(|x| x.is_finite()), "{variant}: {v:?}");
            assert_eq!(
                v[1] == 0.0,
                !variant.coarse_endpoints(),
                "{variant}: coarse term {}",
                v[1]
            );
            let grads = loss.total.backward();
            let g = model
                .decoder
                .queries
                .val()
                .grad(&grads)
                .expect("decoder queries get a gradient");
            assert!(values(g.abs().sum())[0] > 0.0, "{variant}");
            // The risk gate starts closed (g = 0), so at initialisation P's own gradient is 0
            // by design; the gate's is not (that is how it opens).
            assert_eq!(
                model.decoder.risk_gate.is_empty(),
                model.profiler.is_none(),
                "{variant}"
            );
            for gate in &model.decoder.risk_gate {
                let g = gate.val().grad(&grads).expect("the gate gets a gradient");
                assert!(values(g.abs().sum())[0] > 0.0, "{variant}: the gate opens");
            }
            if variant.risk_source() == RiskSource::Predicted {
                let mut model = model.clone();
                model.decoder.risk_gate = model
                    .decoder
                    .risk_gate
                    .into_iter()
                    .map(|g| g.map(|t| t.add_scalar(0.5)))
                    .collect();
                let p = model.forward(&batch);
                let grads = LossConfig::new()
                    .forward(&model, &p, &batch)
                    .total
                    .backward();
                let g = model
                    .risk
                    .raw
                    .val()
                    .grad(&grads)
                    .expect("risk field gets a gradient");
                assert!(
                    values(g.abs().sum())[0] > 0.0,
                    "{variant}: risk field learns"
                );
            }
        }
    }

    /// A model of `variant` with `form` (built once per test: the device's seed is global, so
    /// two builds in parallel tests need not draw the same weights).
    fn with_form(variant: Variant, form: ModelForm, gated: bool, device: &Device) -> RhpModel {
        device.seed(17);
        config(variant, 4)
            .with_form(form)
            .with_gated_risk_memory(gated)
            .init(synthetic::intentions(4, 5, device), device)
    }

    /// `base` with one choice of [`ModelForm`] switched and every weight kept; the switch that
    /// changes a parameter's shape (`endpoint_risk=directional`, the profiler's first layer
    /// takes 8 risks instead of 2) gets that layer fresh.
    fn switched(base: &RhpModel, assignment: &str, device: &Device) -> RhpModel {
        let mut m = base.clone();
        m.form.set(assignment).unwrap();
        match assignment {
            "causal_decoder=on" => m.decoder.causal = true,
            "horizon_norm=off" => m.profiler.as_mut().unwrap().horizon_norm = None,
            "risk_residual=plain" => m.decoder.risk_norm.clear(),
            "endpoint_risk=directional" => {
                let p = m.profiler.as_mut().unwrap();
                let d = p.embed_in.weight.dims()[1];
                p.embed_in = LinearConfig::new(4 + 8, d).init(device);
            }
            _ => {}
        }
        m
    }

    /// `output=direct`: the raw outputs are the positions and velocities themselves, where the
    /// default adds them (scaled) to the constant-velocity extrapolation; nothing else moves.
    #[test]
    fn direct_outputs_are_the_residual_outputs_without_constant_velocity() {
        let device = Device::flex();
        let batch = synthetic::batch(3, 3, F, 21, &device);
        for variant in [Variant::A, Variant::B] {
            let base = with_form(variant, ModelForm::new(), true, &device);
            let res = base.forward(&batch);
            let dir = switched(&base, "output=direct", &device).forward(&batch);
            let [b, c, t, _] = res.mu.dims();
            // Constant velocity of the ego from its state at t0 (scales are 1 here).
            let v0 = batch
                .last_state
                .clone()
                .slice([0..b, 0..1, 2..4])
                .reshape([b, 1, 1, 2]);
            let times = Tensor::<1>::from_data(
                TensorData::new((1..=t).map(|k| (k as f64 * STEP_S) as f32).collect(), [t]),
                &device,
            )
            .reshape([1, 1, t, 1]);
            let p0 = batch
                .last_state
                .clone()
                .slice([0..b, 0..1, 0..2])
                .reshape([b, 1, 1, 2]);
            let cv = p0 + v0.clone() * times;
            assert!(
                max_diff(res.mu.clone() - cv, dir.mu.clone()) < 1e-4,
                "{variant}"
            );
            assert!(
                max_diff(res.vel.clone() - v0, dir.vel.clone()) < 1e-4,
                "{variant}"
            );
            assert!(max_diff(res.sigma.clone(), dir.sigma.clone()) == 0.0);
            assert!(
                max_diff(
                    res.log_probs.clone().unsqueeze::<4>(),
                    dir.log_probs.unsqueeze()
                ) == 0.0
            );
            assert_eq!(dir.mu.dims(), [b, c, t, 2]);
            if let (Some(cr), Some(cd)) = (res.coarse, dir.coarse) {
                // Coarse: [pos_t0, 0] + raw against cv_end + raw.
                let [_, a, e, _] = cr.dims();
                let last = batch.last_state.clone();
                let pos = last.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(2);
                let vel = last.narrow(2, 2, 2).unsqueeze_dim::<4>(2);
                let horizon_t = Tensor::<1>::from_data(
                    TensorData::new(
                        HORIZON_INDEX
                            .iter()
                            .map(|k| ((k + 1) as f64 * STEP_S) as f32)
                            .collect(),
                        [e],
                    ),
                    &device,
                )
                .reshape([1, 1, e, 1]);
                let cv_end = Tensor::cat(
                    vec![
                        pos.clone() + vel.clone() * horizon_t,
                        vel.expand([b, a, e, 2]),
                    ],
                    3,
                );
                let start = Tensor::cat(
                    vec![
                        pos.expand([b, a, e, 2]),
                        Tensor::zeros([b, a, e, 2], &device),
                    ],
                    3,
                );
                assert!(max_diff(cr - cv_end, cd - start) < 1e-4, "{variant} coarse");
            }
        }
    }

    /// `sigma=exp-clip`: sigma = exp(clip(raw)), rho = clip(raw) from the same raw outputs
    /// that the default maps through softplus and tanh; nothing else moves.
    #[test]
    fn exp_clip_sigma_and_rho_come_from_the_same_raw_outputs() {
        let device = Device::flex();
        let batch = synthetic::batch(3, 3, F, 22, &device);
        let base = with_form(Variant::A, ModelForm::new(), true, &device);
        let soft = base.forward(&batch);
        let clip = switched(&base, "sigma=exp-clip", &device).forward(&batch);
        let raw_sigma = values(soft.sigma.clone())
            .iter()
            .map(|s| ((f64::from(*s) - SIGMA_FLOOR).exp() - 1.0).ln())
            .collect::<Vec<_>>();
        let want: Vec<f64> = raw_sigma
            .iter()
            .map(|r| r.clamp(LOG_SIGMA_MIN, LOG_SIGMA_MAX).exp())
            .collect();
        let got = values(clip.sigma.clone());
        for (g, w) in got.iter().zip(&want) {
            assert!((f64::from(*g) - w).abs() < 1e-3 * w.max(1.0), "{g} vs {w}");
        }
        let raw_rho = values(soft.rho.clone())
            .iter()
            .map(|r| (f64::from(*r) / RHO_MAX).atanh())
            .collect::<Vec<_>>();
        for (g, r) in values(clip.rho.clone()).iter().zip(&raw_rho) {
            assert!((f64::from(*g) - r.clamp(-RHO_CLIP, RHO_CLIP)).abs() < 1e-3);
        }
        assert!(max_diff(soft.mu, clip.mu) == 0.0);
        assert!(max_diff(soft.vel, clip.vel) == 0.0);
    }

    /// `risk_residual=plain`, `causal_decoder=on` and `endpoint_risk=directional` change the
    /// decoder (or its risk input) and leave the encoder and coarse head as they are;
    /// `detach_coarse=on` changes no value at all, only where gradients flow.
    #[test]
    fn decoder_and_risk_switches_change_only_their_part() {
        let device = Device::flex();
        let batch = synthetic::batch(3, 3, F, 23, &device);
        let base_model = with_form(Variant::Rhp, ModelForm::new(), false, &device);
        let base = base_model.forward(&batch);
        for assignment in [
            "risk_residual=plain",
            "causal_decoder=on",
            "endpoint_risk=directional",
            "detach_coarse=on",
            "horizon_norm=off",
        ] {
            let model = switched(&base_model, assignment, &device);
            let p = model.forward(&batch);
            let coarse = max_diff(base.coarse.clone().unwrap(), p.coarse.clone().unwrap());
            assert_eq!(coarse, 0.0, "{assignment} moved the coarse head");
            let moved = max_abs_diff(&base, &p);
            if assignment == "detach_coarse=on" {
                assert_eq!(moved, 0.0, "{assignment} changed a value");
            } else {
                assert!(moved > 1e-5, "{assignment} changed nothing");
            }
            match assignment {
                "risk_residual=plain" => {
                    assert!(model.decoder.risk_norm.is_empty());
                    assert_eq!(base_model.decoder.risk_norm.len(), 1);
                }
                "endpoint_risk=directional" => {
                    assert_eq!(p.endpoint_risk.as_ref().unwrap().dims()[3], 8);
                }
                "horizon_norm=off" => {
                    // The risks it embeds are the same; the weights over them are not.
                    let risk = max_diff(
                        base.endpoint_risk.clone().unwrap(),
                        p.endpoint_risk.clone().unwrap(),
                    );
                    assert_eq!(risk, 0.0);
                    let w = max_diff(
                        base.horizon_weights.clone().unwrap(),
                        p.horizon_weights.clone().unwrap(),
                    );
                    assert!(w > 1e-4, "the horizon weights did not move: {w}");
                }
                _ => {}
            }
        }
    }

    /// The horizon attention learns a weighting when its objective rewards one: reading the
    /// risk at one horizon out of P, that horizon's weight grows far above 1/5 within a few
    /// hundred Adam steps, with and without the horizon norm. (On the generated trajectories
    /// the model's own loss leaves the weights near 1/5, `docs/deviations.md`: the gradient
    /// path to them is not what keeps them flat.) The risks come from a local seeded generator;
    /// the initialisation from the device's, which tests running beside this one also draw
    /// from, so the bounds leave room for other initialisations (measured alone: 0.222 -> 0.662 with
    /// the norm, 0.200 -> 0.754 without).
    #[test]
    fn the_horizon_weights_learn_when_the_objective_rewards_one_horizon() {
        use burn::optim::{AdamConfig, GradientsParams};
        use rand::{RngExt, SeedableRng};
        #[derive(Module, Debug)]
        struct ReadOne {
            profiler: Profiler,
            readout: Linear,
        }
        let device = Device::flex().autodiff();
        let (b, j, horizon) = (16, 4, 3);
        for norm in [true, false] {
            device.seed(5);
            let mut m = ReadOne {
                profiler: ProfilerConfig::new(16, 2, 2)
                    .with_horizon_norm(norm)
                    .init(synthetic::intentions(j, 5, &device), &device),
                readout: LinearConfig::new(16, 1).init(&device),
            };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let mut risks = || {
                let v: Vec<f32> = (0..b * j * HORIZONS * 2)
                    .map(|_| rng.random_range(0.0..1.0))
                    .collect();
                Tensor::<4>::from_data(TensorData::new(v, [b, j, HORIZONS, 2]), &device)
            };
            let probe = risks();
            let weight_at_horizon = |m: &ReadOne| {
                let (_, w) = m.profiler.forward_per_intention(probe.clone());
                values(w.unwrap().narrow(2, horizon, 1).mean())[0]
            };
            let before = weight_at_horizon(&m);
            let mut optim = AdamConfig::new().init();
            for _ in 0..400 {
                let risk = risks();
                let (p, _) = m.profiler.forward_per_intention(risk.clone());
                let read = dense(&m.readout, p).reshape([b, j]);
                let target = risk.narrow(2, horizon, 1).narrow(3, 0, 1).reshape([b, j]);
                let loss = (read - target).powi_scalar(2).mean();
                let grads = GradientsParams::from_grads(loss.backward(), &m);
                m = optim.step(1e-2, m, grads);
            }
            let after = weight_at_horizon(&m);
            eprintln!("horizon_norm {norm}: weight of the read horizon {before:.4} -> {after:.4}");
            assert!(
                (before - 0.2).abs() < 0.1,
                "{norm}: starts near 1/5: {before}"
            );
            assert!(
                after > 0.45 && after > before + 0.25,
                "{norm}: the read horizon's weight went from {before} to {after}"
            );
        }
    }

    /// The horizon attention's scores at initialisation: over the raw embeddings (RMS about
    /// 0.1) the weights of every intention sit at 1/5; over LayerNorm outputs, as the model's
    /// other attentions see them, they differ across intentions and horizons from the start.
    /// Both forms are read from the same weights (the norm switched off on one copy), so the
    /// comparison holds whatever the device's shared RNG drew.
    #[test]
    fn the_horizon_norm_puts_the_horizon_attention_out_of_its_uniform_start() {
        let device = Device::flex();
        let batch = synthetic::batch(4, 3, F, 29, &device);
        // Largest distance of any weight from 1/5.
        let spread = |model: &RhpModel| {
            let risk = model.forward(&batch).endpoint_risk.unwrap();
            let (_, w) = model.profiler.as_ref().unwrap().forward_per_intention(risk);
            values(w.unwrap().sub_scalar(0.2).abs().max())[0]
        };
        let mut ratios = Vec::new();
        for trial in 0..RATIO_TRIALS {
            device.seed(100 + trial as u64);
            let normed_model = config(Variant::Rhp, 4)
                .with_gated_risk_memory(false)
                .init(synthetic::intentions(4, 5, &device), &device);
            let raw_model = switched(&normed_model, "horizon_norm=off", &device);
            let (raw, normed) = (spread(&raw_model), spread(&normed_model));
            assert!(raw < 0.01, "raw embeddings: {raw}");
            ratios.push(normed / raw);
        }
        // Over 30 initialisations the ratio ran from 3.9 to 29 (median 13).
        ratios.sort_by(f32::total_cmp);
        let median = ratios[RATIO_TRIALS / 2];
        assert!(
            ratios[0] > 2.0 && median > 6.0,
            "normalised / raw spread ratios {ratios:?}"
        );
    }
    const RATIO_TRIALS: usize = 15;

    /// `detach_coarse=on`: the risk path sends no gradient into the coarse head.
    #[test]
    fn detached_coarse_endpoints_take_no_gradient_from_the_risk_path() {
        let device = Device::flex().autodiff();
        let batch = synthetic::batch(3, 3, F, 24, &device);
        let base = with_form(Variant::Rhp, ModelForm::new(), false, &device);
        for (assignment, flows) in [("detach_coarse=off", true), ("detach_coarse=on", false)] {
            let model = switched(&base, assignment, &device);
            let p = model.forward(&batch);
            let grads = p.endpoint_risk.unwrap().sum().backward();
            let g = model
                .coarse
                .as_ref()
                .unwrap()
                .out
                .weight
                .val()
                .grad(&grads)
                .map_or(0.0, |g| values(g.abs().sum())[0]);
            assert_eq!(g > 0.0, flows, "{assignment}: coarse-head gradient {g}");
        }
    }

    /// The directional endpoint risks against an independent f64 computation: the features
    /// crate's field per pair, split along the intention's axes by hand.
    #[test]
    fn directional_endpoint_risks_match_the_reference_components() {
        use rhp_features::risk::{AgentState, pair_risk_with};
        let device = Device::flex();
        let (b, n, j) = (2, 3, 4);
        let batch = synthetic::full_batch(b, n, F, 25, &device);
        let intentions = synthetic::intentions(j, 5, &device);
        let cfg = FieldParams::defaults_at(28.0, 1.9);
        let field = RiskField::init(&cfg, &device);
        let nbr = batch
            .endpoints
            .clone()
            .slice([0..b, 1..n + 1, 0..HORIZONS, 0..4]);
        let valid = batch
            .endpoints_valid
            .clone()
            .slice([0..b, 1..n + 1, 0..HORIZONS]);
        let got = values(crate::fused::risk::endpoint_risk_directional(
            &field.values(),
            &intentions,
            &nbr,
            &valid,
        ));
        let (iv, nv, vv) = (
            values(intentions),
            values(nbr),
            valid.into_data().try_to_vec::<bool>().unwrap(),
        );
        let p = FieldParams {
            gx: cfg.gx,
            gy: cfg.gy,
            bx: cfg.bx,
            by: cfg.by,
            d_star: cfg.d_star,
            t_star: cfg.t_star,
            bp: cfg.bp,
            bt: cfg.bt,
        };
        let state = |v: &[f32]| AgentState {
            x: v[0].into(),
            y: v[1].into(),
            vx: v[2].into(),
            vy: v[3].into(),
            heading: f64::from(v[3]).atan2(v[2].into()),
            width: 1.9,
        };
        let mut checked = 0;
        for s in 0..b {
            for ji in 0..j {
                for e in 0..HORIZONS {
                    let ego = state(&iv[(ji * HORIZONS + e) * 4..][..4]);
                    let mut want = [0.0f64; 8];
                    for k in 0..n {
                        if !vv[(s * n + k) * HORIZONS + e] {
                            continue;
                        }
                        let other = state(&nv[((s * n + k) * HORIZONS + e) * 4..][..4]);
                        let r = pair_risk_with(&ego, &other, &p);
                        let (sin, cos) = ego.heading.sin_cos();
                        let (dx, dy) = (other.x - ego.x, other.y - ego.y);
                        let len = dx.hypot(dy);
                        let (ux, uy) = ((dx * cos + dy * sin) / len, (dy * cos - dx * sin) / len);
                        for (f, risk) in [r.subjective, r.objective].iter().enumerate() {
                            want[4 * f] += risk * ux.max(0.0);
                            want[4 * f + 1] += risk * (-ux).max(0.0);
                            want[4 * f + 2] += risk * uy.max(0.0);
                            want[4 * f + 3] += risk * (-uy).max(0.0);
                        }
                    }
                    let at = ((s * j + ji) * HORIZONS + e) * 8;
                    for c in 0..8 {
                        let g = f64::from(got[at + c]);
                        assert!(
                            (g - want[c]).abs() < 1e-4 + 1e-3 * want[c],
                            "{s} {ji} {e} {c}: {g} vs {}",
                            want[c]
                        );
                        checked += usize::from(want[c] > 1e-3);
                    }
                }
            }
        }
        assert!(
            checked > 10,
            "too few non-zero components to test ({checked})"
        );
    }

    /// `loss_units=metres`: the velocity and coarse MSE are plain; with scales of 2 they are 4
    /// times the scaled terms, and the NLL and cross-entropy stay.
    #[test]
    fn metre_losses_are_the_scaled_ones_times_the_squared_scale() {
        let device = Device::flex();
        let batch = synthetic::batch(3, 3, F, 26, &device);
        device.seed(17);
        let mut cfg = config(Variant::B, 0);
        cfg.scales = OutputScales::new(vec![2.0; FUTURE_STEPS * 2], vec![2.0; FUTURE_STEPS * 2]);
        let base = cfg.init(Tensor::zeros([0, HORIZONS, 4], &device), &device);
        let mut terms = Vec::new();
        for assignment in ["loss_units=scales", "loss_units=metres"] {
            let model = switched(&base, assignment, &device);
            let p = model.forward(&batch);
            terms.push(LossConfig::new().forward(&model, &p, &batch).values());
        }
        let (scaled, metres) = (terms[0], terms[1]);
        assert!(
            (metres[1] - 4.0 * scaled[1]).abs() < 1e-4 * metres[1],
            "coarse {scaled:?} {metres:?}"
        );
        assert!(
            (metres[3] - 4.0 * scaled[3]).abs() < 1e-4 * metres[3],
            "vel {scaled:?} {metres:?}"
        );
        assert_eq!((metres[2], metres[4]), (scaled[2], scaled[4]));
    }

    /// The paper preset builds, runs and differentiates for every variant.
    #[test]
    fn the_paper_preset_runs_and_differentiates_for_every_variant() {
        let device = Device::flex().autodiff();
        let batch = synthetic::batch(3, 3, F, 27, &device);
        for variant in Variant::ALL {
            device.seed(19);
            let model = config(variant, 4)
                .with_form(crate::form::Preset::Paper.form())
                .with_gated_risk_memory(false)
                .init(synthetic::intentions(4, 4, &device), &device);
            let p = model.forward(&batch);
            if model.profiler.is_some() {
                assert_eq!(p.endpoint_risk.as_ref().unwrap().dims()[3], 8, "{variant}");
            }
            assert!(
                values(p.sigma.clone())
                    .iter()
                    .all(|s| *s >= 0.19 && *s <= 149.0)
            );
            assert!(values(p.rho.clone()).iter().all(|r| r.abs() <= 0.5));
            let loss = LossConfig::new().forward(&model, &p, &batch);
            assert!(loss.values().iter().all(|v| v.is_finite()), "{variant}");
            let grads = loss.total.backward();
            assert!(
                model.decoder.queries.val().grad(&grads).is_some(),
                "{variant}"
            );
            // The field learns wherever a risk it computes is above 0 (with direct outputs the
            // coarse endpoints start near each agent's position at t0, so variant C's 5 s risks,
            // between intentions 100 m ahead and those, are all 0 here).
            let used = |r: &Tensor<4>| match variant.query() {
                RiskQuery::LastOnly => r.clone().narrow(2, HORIZONS - 1, 1),
                _ => r.clone(),
            };
            let risky = p
                .endpoint_risk
                .as_ref()
                .is_some_and(|r| values(used(r)).iter().any(|v| *v > 1e-6));
            if variant.risk_source() == RiskSource::Predicted && risky {
                let g = model
                    .risk
                    .raw
                    .val()
                    .grad(&grads)
                    .expect("risk field gradient");
                assert!(
                    values(g.abs().sum())[0] > 0.0,
                    "{variant}: the field learns"
                );
            }
            if variant == Variant::Rhp {
                assert!(risky, "RHP's batch has endpoint risk to learn from");
            }
        }
    }

    use crate::fused::test_support::max_diff;

    #[test]
    fn fused_lstm_matches_burns_lstm_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(11);
        let embed = LinearConfig::new(F, 16).init(&device);
        let lstm = LstmConfig::new(16, 16, true).init(&device);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let x = Tensor::<3>::random([5, HISTORY_STEPS, F], normal, &device);
        let pick = Tensor::<3>::random([5, HISTORY_STEPS, 16], normal, &device);
        // The fused recurrence (on Flex) and the composed one (every other backend's).
        let (w_x, w_h, bias) = lstm_weights(&lstm);
        for ours in [
            lstm_over_embedding(&embed, &lstm, x.clone()),
            lstm_steps(&embed, w_x.clone(), w_h.clone(), bias.clone(), x.clone()),
        ] {
            let burns = lstm.forward(relu(embed.forward(x.clone())), None).0;
            assert!(max_diff(ours.clone(), burns.clone()) < 1e-5);
            let g_ours = (ours * pick.clone()).sum().backward();
            let g_burns = (burns * pick.clone()).sum().backward();
            let params = [
                embed.weight.val(),
                lstm.input_gate.hidden_transform.weight.val(),
                lstm.forget_gate
                    .as_ref()
                    .unwrap()
                    .input_transform
                    .weight
                    .val(),
                lstm.output_gate.hidden_transform.weight.val(),
                lstm.cell_gate.input_transform.weight.val(),
            ];
            for (k, w) in params.iter().enumerate() {
                let (a, b) = (w.grad(&g_ours).unwrap(), w.grad(&g_burns).unwrap());
                let scale = values(b.clone().abs().max())[0].max(1e-3);
                let diff = values((a - b).abs().max())[0];
                assert!(
                    diff < 1e-4 * scale.max(1.0),
                    "param {k}: {diff} (scale {scale})"
                );
            }
            let bias = lstm.cell_gate.hidden_transform.bias.as_ref().unwrap().val();
            let (a, b) = (bias.grad(&g_ours).unwrap(), bias.grad(&g_burns).unwrap());
            assert!(values((a - b).abs().max())[0] < 1e-4);
        }
        // Inference on plain Flex runs the fused forward without autodiff.
        let plain = Device::flex();
        let (embed, lstm) = (embed.valid(), lstm.valid());
        let x = x.inner();
        assert_eq!(
            crate::fused::flex_input(&x).is_some(),
            cfg!(feature = "fused")
        );
        let ours = lstm_over_embedding(&embed, &lstm, x.clone());
        let burns = lstm.forward(relu(embed.forward(x)), None).0;
        assert_eq!(ours.device(), plain);
        assert!(max_diff(ours, burns) < 1e-5);
    }

    #[test]
    fn single_query_attention_matches_burns_attention() {
        let device = Device::flex();
        device.seed(12);
        let attn = MultiHeadAttentionConfig::new(16, 4)
            .with_dropout(0.0)
            .init(&device);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let kv = Tensor::<3>::random([7, HORIZONS, 16], normal, &device);
        let query = Tensor::<3>::random([7, 1, 16], normal, &device);
        let out = attn.forward(MhaInput::new(query.clone(), kv.clone(), kv.clone()));
        let theirs = out.weights.reshape([7, 4, HORIZONS]).swap_dims(1, 2);
        // The fused kernel (Flex) and the composed maths (every other backend).
        for fusable in [true, false] {
            let (context, weights) = attend_one_with(&attn, query.clone(), kv.clone(), fusable);
            assert!(max_diff(context, out.context.clone()) < 1e-5);
            assert!(max_diff(weights, theirs.clone()) < 1e-6);
        }
    }

    #[test]
    fn fused_single_query_attention_has_the_composed_gradients() {
        let device = Device::flex().autodiff();
        device.seed(13);
        let attn = MultiHeadAttentionConfig::new(16, 4)
            .with_dropout(0.0)
            .init(&device);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let kv = Tensor::<3>::random([6, HORIZONS, 16], normal, &device).require_grad();
        let query = Tensor::<3>::random([6, 1, 16], normal, &device).require_grad();
        let pick_c = Tensor::<3>::random([6, 1, 16], normal, &device);
        let pick_w = Tensor::<3>::random([6, HORIZONS, 4], normal, &device);
        let grads = |fusable: bool| {
            let (c, w) = attend_one_with(&attn, query.clone(), kv.clone(), fusable);
            let g = ((c * pick_c.clone()).sum() + (w * pick_w.clone()).sum()).backward();
            (
                kv.grad(&g).unwrap(),
                query.grad(&g).unwrap(),
                attn.query.weight.val().grad(&g).unwrap(),
                attn.key.weight.val().grad(&g).unwrap(),
                attn.value.weight.val().grad(&g).unwrap(),
            )
        };
        let (fused, composed) = (grads(true), grads(false));
        let close = |a: Tensor<3>, b: Tensor<3>, what: &str| {
            let scale = values(b.clone().abs().max())[0].max(1e-3);
            let diff = max_diff(a, b);
            assert!(
                diff < 1e-5 * scale.max(1.0),
                "{what}: {diff} (scale {scale})"
            );
        };
        close(fused.0, composed.0, "kv");
        close(fused.1, composed.1, "query");
        for (what, a, b) in [
            ("w_q", fused.2, composed.2),
            ("w_k", fused.3, composed.3),
            ("w_v", fused.4, composed.4),
        ] {
            close(a.unsqueeze(), b.unsqueeze(), what);
        }
    }

    #[test]
    fn shared_memory_decoder_layer_matches_burns_layer() {
        let device = Device::flex();
        device.seed(13);
        let layer = TransformerDecoderConfig::new(16, 32, 2, 1).init(&device);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let (b, c) = (3, 4);
        let q = Tensor::<4>::random([b, c, FUTURE_STEPS, 16], normal, &device);
        let ctx = Tensor::<3>::random([b, HISTORY_STEPS, 16], normal, &device);
        let memory = ctx
            .clone()
            .unsqueeze_dim::<4>(1)
            .expand([b, c, HISTORY_STEPS, 16])
            .reshape([b * c, HISTORY_STEPS, 16]);
        for causal in [false, true] {
            let ours = decoder_layer(&layer.layers[0], q.clone(), &ctx, causal);
            let input = burn::nn::transformer::TransformerDecoderInput::new(
                q.clone().reshape([b * c, FUTURE_STEPS, 16]),
                memory.clone(),
            );
            let input = if causal {
                input.target_mask_attn(burn::nn::attention::generate_autoregressive_mask(
                    b * c,
                    FUTURE_STEPS,
                    &device,
                ))
            } else {
                input
            };
            let theirs = layer.forward(input);
            assert!(
                max_diff(ours.reshape([b * c, FUTURE_STEPS, 16]), theirs) < 1e-5,
                "causal {causal}"
            );
        }
        // The causal layer's first step sees only itself: changing later steps leaves it.
        let later = q.clone().slice_assign(
            [0..b, 0..c, 1..FUTURE_STEPS, 0..16],
            Tensor::zeros([b, c, FUTURE_STEPS - 1, 16], &device),
        );
        let first = |x: Tensor<4>, causal: bool| {
            decoder_layer(&layer.layers[0], x, &ctx, causal).narrow(2, 0, 1)
        };
        assert!(max_diff(first(q.clone(), true), first(later.clone(), true)) < 1e-6);
        assert!(max_diff(first(q, false), first(later, false)) > 1e-3);
    }
}
