//! The model's configuration: every part's sizes, the variant and the form, the scales and
//! input normalisation measured on the training split; [`RhpConfig::init`] builds the model.
use super::RhpModel;
use super::decoder::DecoderConfig;
use super::encoder::EncoderConfig;
use super::heads::CoarseHeadConfig;
use super::profiler::{ProfilerConfig, RiskFields};
use crate::rhp::form::{InputScale, ModelForm, RiskEntry};
use crate::rhp::risk_field::RiskField;
use crate::rhp::variant::{RiskSource, Variant};
use burn::config::Config;
use burn::prelude::*;
use rhp_schemas::features::{FUTURE_STEPS, STEP_S};
use rhp_schemas::risk::FieldParams;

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
    /// The choices where the project and the paper differ ([`crate::rhp::form`]). Runs trained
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
            .with_padding_mask(self.form.padding_mask)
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
                .with_risk_scale(self.form.risk_scale)
                .with_risk_bias(self.form.risk_bias)
                .init(intentions.clone(), device)
        });
        let decoder =
            DecoderConfig::new(d, self.n_heads, self.d_ff, self.decoder_layers, self.modes)
                .with_dropout(self.dropout)
                .with_risk_memory(
                    profiler.is_some() && self.form.risk_entry == RiskEntry::Attention,
                )
                .with_risk_in_context(
                    profiler.is_some() && self.form.risk_entry == RiskEntry::Context,
                )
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
        // Raw inputs (the authors'): the statistics stay in the configuration, unread.
        let raw = self.form.input_scale == InputScale::Raw;
        let (mean, std) = if self.input_norm.mean.is_empty() || raw {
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
