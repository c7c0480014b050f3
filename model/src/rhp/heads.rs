//! The coarse-endpoint head: every agent's state at the five horizon ends.
use super::layers::{dense, dense_relu};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use rhp_schemas::features::HORIZONS;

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
