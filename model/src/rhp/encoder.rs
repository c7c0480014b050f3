//! The spatial-temporal encoder: per-agent embedding and LSTM, then spatial and temporal
//! attention blocks.
use super::layers::{AttnGlu, AttnGluConfig, lstm_over_embedding};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{
    Linear, LinearConfig, Lstm, LstmConfig, PositionalEncoding, PositionalEncodingConfig,
};
use burn::prelude::*;
use rhp_schemas::features::HISTORY_STEPS;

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
    /// Mask empty slots and missing steps (`ModelForm::padding_mask`).
    #[config(default = true)]
    pub padding_mask: bool,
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
            padding_mask: self.padding_mask,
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
    /// Whether empty slots and missing steps are masked out of the attentions and their
    /// states zeroed; without, their zero inputs are rows like any other (the authors').
    #[module(skip)]
    pub padding_mask: bool,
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
        // Missing steps carry no information forward (without the padding mask they are rows
        // like any other: nothing is zeroed and nothing masked).
        let keep = |x: Tensor<4>| {
            if self.padding_mask {
                x * mask.clone()
            } else {
                x
            }
        };
        let mut x = keep(x.reshape([b, a, t, d]));
        let pad = if self.padding_mask {
            valid.bool_not() // [B, A, T]
        } else {
            valid.clone().bool_and(valid.bool_not())
        };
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
            x = keep(s.reshape([b, a, t, d]));
        }
        x
    }
}
