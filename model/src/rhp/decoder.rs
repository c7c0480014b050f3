//! The AutoBots-style decoder and the mode head.
use super::layers::{LAYER_NORM_EPS, add_norm, dense, dense_relu, gelu, mha};
use crate::rhp::form::RiskResidual;
use burn::config::Config;
use burn::module::{Initializer, Module, Param};
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::transformer::{
    TransformerDecoder, TransformerDecoderConfig, TransformerDecoderLayer,
};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use rhp_schemas::features::FUTURE_STEPS;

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
    /// Whether the risk features P join the ego's encoded history as the memory of each
    /// layer's cross-attention ([`crate::rhp::form::RiskEntry::Context`]).
    #[config(default = false)]
    pub risk_in_context: bool,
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
            risk_in_context: self.risk_in_context,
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
    /// Whether P joins the ego context (then `risk_attn` is empty).
    #[module(skip)]
    pub risk_in_context: bool,
}

impl Decoder {
    /// `ego_ctx` [B, 16, D], `memory` P [B, L, D] -> (raw outputs [B, c, 25, 7], logits [B, c]).
    /// P is attended by its own cross-attention, or joins `ego_ctx` (`risk_in_context`).
    pub fn forward(&self, ego_ctx: Tensor<3>, memory: Option<Tensor<3>>) -> (Tensor<4>, Tensor<2>) {
        let [b, _, d] = ego_ctx.dims();
        let (ego_ctx, memory) = match memory {
            Some(p) if self.risk_in_context => (Tensor::cat(vec![ego_ctx, p], 1), None),
            other => (ego_ctx, other),
        };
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
        burn::nn::activation::Activation::Gelu(g) if !g.approximate => gelu(inner),
        other => other.forward(inner),
    };
    let ff_out = dense(&ff.linear_outer, ff.dropout.forward(inner));
    let x = add(x, layer.dropout.forward(ff_out), &layer.norm_3);
    x.reshape([b, c, t, d])
}
