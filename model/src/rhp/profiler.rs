//! The risk-horizon profiler: endpoint risks of the J intentions, their embeddings and the
//! horizon attention that weighs the five horizons.
use super::layers::{
    LAYER_NORM_EPS, attend_one, attend_one_biased, dense, dense_relu, endpoint_risk_directional,
    endpoint_risk_totals, layer_norm, narrow,
};
use crate::rhp::form::{EndpointRiskForm, RISK_LOG_FLOOR, RiskScale};
use crate::rhp::risk_field::RiskField;
use crate::rhp::variant::RiskQuery;
use burn::config::Config;
use burn::module::{Initializer, Module, Param};
use burn::nn::attention::{MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use rhp_schemas::features::HORIZONS;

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
    /// How the endpoint risks enter the embedding ([`ModelForm::risk_scale`]).
    #[config(default = "RiskScale::Linear")]
    pub risk_scale: RiskScale,
    /// Whether the endpoint risks bias the horizon attention's scores
    /// ([`ModelForm::risk_bias`]).
    #[config(default = false)]
    pub risk_bias: bool,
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
            risk_scale: self.risk_scale,
            risk_bias: self.risk_bias.then(|| Initializer::Ones.init([1], device)),
            uniform_weights: false,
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
    /// How the endpoint risks enter the embedding.
    #[module(skip)]
    pub risk_scale: RiskScale,
    /// Factor of the endpoint risks added to the horizon attention's scores [1] (where the
    /// form has it).
    pub risk_bias: Option<Param<Tensor<1>>>,
    /// Replace the horizon attention's weights by 1/5 each (an attribution probe: what the
    /// learned weighting adds; never set in training).
    #[module(skip)]
    pub uniform_weights: bool,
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
                endpoint_risk_totals(&values, &self.intentions, &nbr, &valid)
            }
            EndpointRiskForm::Directional => {
                endpoint_risk_directional(&values, &self.intentions, &nbr, &valid)
            }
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
        let risk = match self.risk_scale {
            RiskScale::Linear => risk,
            RiskScale::Log => risk
                .div_scalar(RISK_LOG_FLOOR)
                .log1p()
                .div_scalar((1.0 / RISK_LOG_FLOOR).ln_1p()),
        };
        let x = Tensor::cat(vec![inten, risk.clone()], 3);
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
        let (context, weights) = if self.uniform_weights {
            // Uniform weights: the value projection is linear, so the context is the
            // projection of the keys' mean.
            let h = self.attn.n_heads;
            let context = dense(&self.attn.output, dense(&self.attn.value, keys.mean_dim(1)));
            let weights = Tensor::full([b * j, e, h], 1.0 / e as f64, &context.device());
            (context, weights)
        } else if let Some(factor) = &self.risk_bias {
            let bias = risk.sum_dim(3).reshape([b * j, e]) * factor.val().reshape([1, 1]);
            attend_one_biased(&self.attn, query, keys, bias)
        } else {
            attend_one(&self.attn, query, keys)
        };
        let p = layer_norm(context.reshape([b, j, d]), &self.norm, LAYER_NORM_EPS);
        // weights [B*J, 5, H] -> mean over heads -> [B, J, 5].
        let h = weights.dims()[2];
        let w = weights.reshape([b, j, e, h]).mean_dim(3).reshape([b, j, e]);
        (p, Some(w))
    }
}
