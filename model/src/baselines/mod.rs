//! The learned baselines of the paper's Table I, trained and evaluated on the same windows by
//! the same trainer and evaluation as the RHP model (the kinematic baselines, constant velocity
//! and acceleration, are in `rhp_train::kinematic`):
//! - [`cs_lstm`]: CS-LSTM (Deo and Trivedi 2018), convolutional social pooling over a 13 x 3
//!   grid around the ego, an LSTM encoder of 64 and a decoder of 128, six manoeuvre classes
//!   ([`manoeuvre`]), a bivariate Gaussian per future step and manoeuvre;
//! - [`s_lstm`]: S-LSTM (Alahi et al. 2016), social pooling of the neighbours' LSTM states on
//!   the same grid at every history step, one bivariate Gaussian per future step.
//!
//! Both read the agents' (x, y) history only, as in their papers, and share with the RHP model
//! the training split's input normalisation and output scales: like the RHP model they predict
//! residuals over the ego's constant-velocity extrapolation in units of those scales (the
//! papers predict positions), so that the comparison measures the networks, not how fast each
//! learns the ego's speed (docs/baselines.md).
pub mod cs_lstm;
pub mod grid;
pub mod manoeuvre;
pub mod s_lstm;

use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, STEP_S};

use crate::batch::{Batch, Prediction, RHO_MAX, SIGMA_FLOOR, host};
use crate::loss::{LossTerms, bivariate_nll};
use crate::rhp::config::OutputScales;
use burn::config::Config;
use burn::module::Module;
use burn::nn::Lstm;
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, softplus};
use grid::GridConfig;
use manoeuvre::ManoeuvreConfig;

/// The sizes of the learned baselines (the papers' values by default) and their grid and
/// manoeuvre thresholds.
#[derive(Config, Debug, PartialEq)]
pub struct LearnedConfig {
    /// Size of the (x, y) input embedding of every step.
    #[config(default = 32)]
    pub input_embedding: usize,
    /// Hidden size of the encoder LSTM.
    #[config(default = 64)]
    pub encoder_size: usize,
    /// Hidden size of the decoder LSTM.
    #[config(default = 128)]
    pub decoder_size: usize,
    /// CS-LSTM: size of the ego's encoding after its embedding layer.
    #[config(default = 32)]
    pub dynamics_embedding: usize,
    /// CS-LSTM: channels of the 3 x 3 convolution.
    #[config(default = 64)]
    pub conv_depth: usize,
    /// CS-LSTM: channels of the 3 x 1 convolution.
    #[config(default = 16)]
    pub conv_3x1_depth: usize,
    /// S-LSTM: size of the embedded social tensor fed to the LSTM with the input embedding.
    #[config(default = 32)]
    pub social_embedding: usize,
    /// The pooling grid.
    #[config(default = "GridConfig::new()")]
    pub grid: GridConfig,
    /// CS-LSTM: the manoeuvre labels' thresholds.
    #[config(default = "ManoeuvreConfig::new()")]
    pub manoeuvres: ManoeuvreConfig,
}

impl LearnedConfig {
    /// Checks sizes, grid and thresholds.
    pub fn validate(&self) -> Result<(), String> {
        let sizes = [
            self.input_embedding,
            self.encoder_size,
            self.decoder_size,
            self.dynamics_embedding,
            self.conv_depth,
            self.conv_3x1_depth,
            self.social_embedding,
        ];
        if sizes.contains(&0) {
            return Err(format!("learned-baseline sizes must be >= 1 ({self:?})"));
        }
        self.grid.validate()?;
        self.manoeuvres.validate()
    }
}

/// The constants a baseline is built with from the run's statistics: the (x, y) input
/// normalisation and the output scales (the run's RHP configuration holds both).
#[derive(Debug, Clone)]
pub struct RunStatistics {
    /// Mean of x and y over the training split's present steps (m).
    pub xy_mean: [f32; 2],
    /// Standard deviation of x and y (m, > 0).
    pub xy_std: [f32; 2],
    /// Output scales.
    pub scales: OutputScales,
}

impl RunStatistics {
    /// The statistics of an RHP configuration (identity normalisation where it has none).
    pub fn of(model: &crate::rhp::config::RhpConfig) -> Self {
        let norm = &model.input_norm;
        let pick =
            |v: &Vec<f32>, default: f32| [0, 1].map(|i| v.get(i).copied().unwrap_or(default));
        Self {
            xy_mean: pick(&norm.mean, 0.0),
            xy_std: pick(&norm.std, 1.0),
            scales: model.scales.clone(),
        }
    }
}

/// The constants every baseline carries (saved with its parameters).
#[derive(Module, Debug)]
pub struct Constants {
    /// Mean of x, y [2] (m).
    pub xy_mean: Tensor<1>,
    /// Standard deviation of x, y [2] (m).
    pub xy_std: Tensor<1>,
    /// Position scales [25, 2] (m).
    pub pos_scale: Tensor<2>,
    /// Time of each future step after t0 [25] (s).
    pub future_t: Tensor<1>,
}

impl Constants {
    /// The constants of `stats` on `device`.
    pub fn new(stats: &RunStatistics, device: &Device) -> Self {
        let steps: Vec<f32> = (1..=FUTURE_STEPS)
            .map(|k| (k as f64 * STEP_S) as f32)
            .collect();
        let t1 = |v: Vec<f32>| {
            let n = v.len();
            Tensor::<1>::from_data(TensorData::new(v, [n]), device)
        };
        Self {
            xy_mean: t1(stats.xy_mean.to_vec()),
            xy_std: t1(stats.xy_std.to_vec()),
            pos_scale: Tensor::from_data(
                TensorData::new(stats.scales.pos.clone(), [FUTURE_STEPS, 2]),
                device,
            ),
            future_t: t1(steps),
        }
    }

    /// Every agent's normalised (x, y) history [B, A, 16, 2], zero at missing steps.
    pub fn xy_history(&self, batch: &Batch) -> Tensor<4> {
        let [b, a, t, _] = batch.hist.dims();
        let xy = batch.hist.clone().narrow(3, 0, 2);
        let xy = (xy - self.xy_mean.clone().reshape([1, 1, 1, 2]))
            / self.xy_std.clone().reshape([1, 1, 1, 2]);
        let missing = batch
            .hist_valid
            .clone()
            .bool_not()
            .unsqueeze_dim::<4>(3)
            .expand([b, a, t, 2]);
        xy.mask_fill(missing, 0.0)
    }

    /// The prediction from the decoders' raw outputs [B, c, 25, 5] (x, y residuals over the
    /// ego's constant velocity in output-scale units, then sigma x, sigma y, rho before their
    /// activations) and the mode log-probabilities [B, c]. The velocities are the positions'
    /// finite differences (the baselines predict positions only).
    pub fn prediction(&self, batch: &Batch, raw: Tensor<4>, log_probs: Tensor<2>) -> Prediction {
        let [b, c, t, _] = raw.dims();
        let ego = batch
            .last_state
            .clone()
            .narrow(1, 0, 1)
            .reshape([b, 1, 1, 4]);
        let (pos, vel) = (ego.clone().narrow(3, 0, 2), ego.narrow(3, 2, 2));
        let scale = self.pos_scale.clone().reshape([1, 1, t, 2]);
        let cv = pos.clone() + vel * self.future_t.clone().reshape([1, 1, t, 1]);
        let mu = cv + raw.clone().narrow(3, 0, 2) * scale.clone();
        let sigma = (softplus(raw.clone().narrow(3, 2, 2), 1.0) + SIGMA_FLOOR) * scale;
        let rho = raw
            .narrow(3, 4, 1)
            .tanh()
            .mul_scalar(RHO_MAX)
            .reshape([b, c, t]);
        let before = Tensor::cat(
            vec![
                pos.expand([b as i64, c as i64, 1, 2]),
                mu.clone().narrow(2, 0, t - 1),
            ],
            2,
        );
        let vel = (mu.clone() - before).div_scalar(STEP_S);
        Prediction {
            mu,
            sigma,
            rho,
            vel,
            log_probs,
            coarse: None,
            endpoint_risk: None,
            horizon_weights: None,
        }
    }
}

/// The loss of a baseline: the Gaussian NLL of the mode `target` [B] of each window plus
/// `g0` times the cross-entropy of the mode probabilities (0 for one mode). The terms are
/// reported as the RHP model's (coarse and velocity terms 0).
pub fn mode_loss(pred: &Prediction, target: Tensor<1, Int>, batch: &Batch, g0: f64) -> LossTerms {
    let [b, c, t, _] = pred.mu.dims();
    let device = pred.mu.device();
    let onehot = if c == 1 {
        Tensor::<2>::ones([b, 1], &device)
    } else {
        target.one_hot::<2>(c).float() // [B, c]
    };
    let pick = |x: Tensor<4>| -> Tensor<3> {
        (x * onehot.clone().reshape([b, c, 1, 1]))
            .sum_dim(1)
            .reshape([b, t, 2])
    };
    let rho = (pred.rho.clone() * onehot.clone().reshape([b, c, 1]))
        .sum_dim(1)
        .reshape([b, t]);
    let u = batch.ego_future.clone().narrow(2, 0, 2);
    let nll = bivariate_nll(pick(pred.mu.clone()), pick(pred.sigma.clone()), rho, u)
        .mean()
        .reshape([1]);
    let ce = -(pred.log_probs.clone() * onehot)
        .sum_dim(1)
        .mean()
        .reshape([1]);
    let zero = Tensor::<1>::zeros([1], &device);
    LossTerms {
        total: nll.clone() + ce.clone().mul_scalar(g0),
        coarse: zero.clone(),
        nll,
        vel: zero,
        ce,
    }
}

/// The hidden states [R, T, H] of `lstm` (zero initial state) for the per-step input
/// projections `zx` [T, R, 4H] (`x_t W_x + b`, step-major, gates as
/// [`crate::rhp::layers::lstm_weights`] orders them): the fused recurrence on Flex, the same maths
/// composed step by step elsewhere.
pub fn recurrence(lstm: &Lstm, zx: Tensor<3>) -> Tensor<3> {
    let (_, w_h, _) = crate::rhp::layers::lstm_weights(lstm);
    crate::rhp::layers::fused_lstm_recurrence(&zx, &w_h)
        .unwrap_or_else(|| composed_recurrence(zx, w_h))
}

/// [`recurrence`] composed from Burn's operations, one [`lstm_cell`] a step.
fn composed_recurrence(zx: Tensor<3>, w_h: Tensor<2>) -> Tensor<3> {
    let [t, r, g] = zx.dims();
    let mut state: Option<(Tensor<2>, Tensor<2>)> = None;
    let mut outputs = Vec::with_capacity(t);
    for s in 0..t {
        let z = zx.clone().narrow(0, s, 1).reshape([r, g]);
        let z = match &state {
            None => z,
            Some((h, _)) => z + h.clone().matmul(w_h.clone()),
        };
        let (h, c) = lstm_cell(z, state.map(|s| s.1));
        outputs.push(h.clone());
        state = Some((h, c));
    }
    Tensor::stack(outputs, 1)
}

/// One LSTM step from the gate pre-activations `z` [R, 4H] (input, forget, output, cell
/// candidate) and the previous cell state (`None`: zero): the new hidden and cell states.
pub fn lstm_cell(z: Tensor<2>, cell: Option<Tensor<2>>) -> (Tensor<2>, Tensor<2>) {
    let h = z.dims()[1] / 4;
    let ifo = sigmoid(z.clone().narrow(1, 0, 3 * h));
    let g = z.narrow(1, 3 * h, h).tanh();
    let i = ifo.clone().narrow(1, 0, h);
    let o = ifo.clone().narrow(1, 2 * h, h);
    let c = match cell {
        None => i * g,
        Some(prev) => ifo.narrow(1, h, h) * prev + i * g,
    };
    (o * c.clone().tanh(), c)
}

/// `x W_x + b` of `lstm`'s concatenated gate weights for inputs `x` [R, D] -> [R, 4H].
pub fn input_projection(lstm: &Lstm, x: Tensor<2>) -> Tensor<2> {
    let (w_x, _, bias) = crate::rhp::layers::lstm_weights(lstm);
    crate::rhp::layers::linear(x, w_x, bias)
}

/// The decoder shared by both baselines: `lstm` run for the 25 future steps on the same input
/// `enc` [R, D] at every step (the papers repeat the encoding), then `out` (H -> 5) per step:
/// raw outputs [R, 25, 5].
pub fn decode(lstm: &Lstm, out: &burn::nn::Linear, enc: Tensor<2>) -> Tensor<3> {
    let zx = input_projection(lstm, enc);
    let [r, g] = zx.dims();
    let zx = zx
        .unsqueeze_dim::<3>(0)
        .expand([FUTURE_STEPS as i64, r as i64, g as i64]);
    crate::rhp::layers::dense(out, recurrence(lstm, zx))
}

/// The last history step's hidden states of `hidden` [R, 16, H] -> [R, H].
pub(crate) fn last_step(hidden: Tensor<3>) -> Tensor<2> {
    let [r, _, h] = hidden.dims();
    hidden.narrow(1, HISTORY_STEPS - 1, 1).reshape([r, h])
}

#[cfg(test)]
pub(crate) mod test_support {
    use super::*;

    /// Statistics with the generator's typical spreads.
    pub fn stats() -> RunStatistics {
        RunStatistics {
            xy_mean: [0.0, 0.0],
            xy_std: [20.0, 2.0],
            scales: OutputScales::ones(),
        }
    }

    /// A small configuration for the tests.
    pub fn small() -> LearnedConfig {
        LearnedConfig::new()
            .with_input_embedding(8)
            .with_encoder_size(16)
            .with_decoder_size(16)
            .with_dynamics_embedding(8)
            .with_conv_depth(8)
            .with_conv_3x1_depth(4)
            .with_social_embedding(8)
    }

    /// Garbage (uniform in +-50) wherever a slot or step of `batch` is missing, and in the
    /// endpoints, which neither baseline reads.
    pub fn with_garbage(batch: &Batch, device: &Device) -> Batch {
        let noise = |dims: [usize; 4]| {
            Tensor::<4>::random(
                dims,
                burn::tensor::Distribution::Uniform(-50.0, 50.0),
                device,
            )
        };
        let mut g = batch.clone();
        let dims = batch.hist.dims();
        let keep = batch.hist_valid.clone().unsqueeze_dim::<4>(3).expand(dims);
        g.hist = batch.hist.clone().mask_where(keep.bool_not(), noise(dims));
        g.endpoints = noise(batch.endpoints.dims());
        g
    }

    /// The largest difference between two predictions' means, spreads and probabilities.
    pub fn max_diff(p: &Prediction, q: &Prediction) -> f32 {
        let d = |a: Tensor<4>, b: Tensor<4>| host((a - b).abs().max())[0];
        [
            d(p.mu.clone(), q.mu.clone()),
            d(p.sigma.clone(), q.sigma.clone()),
            host((p.rho.clone() - q.rho.clone()).abs().max())[0],
            host((p.log_probs.clone() - q.log_probs.clone()).abs().max())[0],
        ]
        .into_iter()
        .fold(0.0, f32::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LstmConfig;

    #[test]
    fn composed_recurrence_matches_burns_lstm() {
        let device = Device::flex();
        device.seed(2);
        let lstm = LstmConfig::new(5, 8, true).init(&device);
        let x = Tensor::<3>::random(
            [4, 7, 5],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let zx =
            input_projection(&lstm, x.clone().swap_dims(0, 1).reshape([28, 5])).reshape([7, 4, 32]);
        let burns = lstm.forward(x, None).0;
        let fused = recurrence(&lstm, zx.clone());
        assert!(host((fused - burns.clone()).abs().max())[0] < 1e-5);
        // The composed path, which every backend but Flex runs.
        let (_, w_h, _) = crate::rhp::layers::lstm_weights(&lstm);
        let composed = composed_recurrence(zx, w_h);
        assert!(host((composed - burns).abs().max())[0] < 1e-5);
    }

    #[test]
    fn outputs_are_residuals_over_constant_velocity() {
        let device = Device::flex();
        let c = Constants::new(&test_support::stats(), &device);
        let batch = crate::synthetic::batch(2, 1, 6, 1, &device);
        let raw = Tensor::<4>::zeros([2, 3, FUTURE_STEPS, 5], &device);
        let p = c.prediction(&batch, raw, Tensor::zeros([2, 3], &device));
        let ego = host(batch.last_state.clone());
        let mu = host(p.mu.clone());
        let vel = host(p.vel.clone());
        for s in 0..2 {
            let (x, y, vx, vy) = (ego[s * 8], ego[s * 8 + 1], ego[s * 8 + 2], ego[s * 8 + 3]);
            for k in [0, 24] {
                let t = (k + 1) as f32 * 0.2;
                let i = ((s * 3 + 2) * FUTURE_STEPS + k) * 2;
                assert!(
                    (mu[i] - (x + vx * t)).abs() < 1e-3 && (mu[i + 1] - (y + vy * t)).abs() < 1e-3
                );
                assert!((vel[i] - vx).abs() < 1e-2 && (vel[i + 1] - vy).abs() < 1e-2);
            }
        }
        // softplus(0) + floor, in unit scales.
        let sigma = host(p.sigma);
        assert!(sigma.iter().all(|s| (s - (2f32.ln() + 1e-3)).abs() < 1e-5));
    }
}
