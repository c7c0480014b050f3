//! What every network reads and returns: a [`Batch`] of windows as tensors and a
//! [`Prediction`] of modes, with the bounds the predictions keep.
use crate::authors::batch::AuthorsBatch;
use burn::prelude::*;

/// Smallest sigma relative to its scale (keeps the Gaussian NLL finite).
pub const SIGMA_FLOOR: f64 = 1e-3;
/// Largest |rho| (keeps `1 - rho^2` away from 0 in f32).
pub const RHO_MAX: f64 = 0.99;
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
    /// The same windows as the authors' network reads them (their features, slots, feet and
    /// targets, built from `tracks`), where the loader was asked for them
    /// (`rhp_train::data::WindowFiles::with_authors`).
    pub authors: Option<AuthorsBatch>,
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
            authors: self.authors.map(|a| a.to_device(device)),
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

/// The values of a tensor on the host.
pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_to_vec_as::<f32>()
        .expect("a batch tensor reads back from its device")
}
