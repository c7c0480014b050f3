//! CS-LSTM (Deo and Trivedi, "Convolutional Social Pooling for Vehicle Trajectory
//! Prediction", CVPR workshops 2018), with manoeuvre-based decoding.
//!
//! - Encoder: each agent's (x, y) history through a linear embedding (32, leaky ReLU 0.1) and an
//!   LSTM (64); the ego's final state through another embedding (32, leaky ReLU): its dynamics.
//! - Social tensor: the neighbours' final encoder states placed in a 13 x 3 grid around the ego
//!   ([`super::grid`]), then a 3 x 3 convolution (64), a 3 x 1 convolution (16), each with a leaky
//!   ReLU, and a 2 x 1 max pool: 5 x 16 = 80 values.
//! - Manoeuvres: softmax heads over the 112 encoded values for the lateral (keep, left, right)
//!   and longitudinal (normal, braking) classes; mode `lat * 2 + long` has probability
//!   `P(lat) P(long)`.
//! - Decoder: for each of the six manoeuvres the encoding with the two one-hot classes (117
//!   values) at every future step into an LSTM (128), then a bivariate Gaussian per step.
//!
//! Training (as in the paper) fits the mode of the window's own manoeuvre ([`super::manoeuvre`])
//! and the two class heads: NLL of that mode plus the cross-entropies of its lateral and
//! longitudinal classes (the joint's cross-entropy, since the joint is their product).
//! Neighbours enter the grid only with their whole 3 s history, as in the paper's data loader.
use super::manoeuvre::{LATERAL, LONGITUDINAL, MANOEUVRES};
use super::{Constants, LearnedConfig, RunStatistics, decode, host, input_projection, last_step};
use crate::batch::{Batch, Prediction};
use crate::loss::LossTerms;
use crate::rhp::layers::dense;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, LinearConfig, Lstm, LstmConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, log_softmax};
use rhp_schemas::features::HISTORY_STEPS;

/// Slope of the leaky ReLUs (the paper's code).
const LEAKY_SLOPE: f64 = 0.1;

impl LearnedConfig {
    /// Values of the social tensor after CS-LSTM's convolutions and pooling.
    pub fn social_context(&self) -> usize {
        // 3 x 3 and 3 x 1 convolutions take 4 cells off the length, the pool halves it (with
        // one cell of padding each end).
        ((self.grid.cells_long - 4) / 2 + 1) * self.conv_3x1_depth
    }

    /// Builds a CS-LSTM with the run's statistics.
    pub fn init_cs_lstm(&self, stats: &RunStatistics, device: &Device) -> CsLstm {
        let enc = self.social_context() + self.dynamics_embedding;
        CsLstm {
            constants: Constants::new(stats, device),
            embed: LinearConfig::new(2, self.input_embedding).init(device),
            encoder: LstmConfig::new(self.input_embedding, self.encoder_size, true).init(device),
            dynamics: LinearConfig::new(self.encoder_size, self.dynamics_embedding).init(device),
            conv: Conv2dConfig::new([self.encoder_size, self.conv_depth], [3, 3]).init(device),
            conv_3x1: Conv2dConfig::new([self.conv_depth, self.conv_3x1_depth], [3, 1])
                .init(device),
            pool: MaxPool2dConfig::new([2, 1])
                .with_padding(PaddingConfig2d::Explicit(1, 0, 1, 0))
                .init(),
            lateral: LinearConfig::new(enc, LATERAL.len()).init(device),
            longitudinal: LinearConfig::new(enc, LONGITUDINAL.len()).init(device),
            decoder: LstmConfig::new(
                enc + LATERAL.len() + LONGITUDINAL.len(),
                self.decoder_size,
                true,
            )
            .init(device),
            out: LinearConfig::new(self.decoder_size, 5).init(device),
            grid: self.grid.clone(),
            manoeuvres: self.manoeuvres.clone(),
        }
    }
}

/// The CS-LSTM network.
#[derive(Module, Debug)]
pub struct CsLstm {
    /// Input normalisation and output scales.
    pub constants: Constants,
    /// Per-step (x, y) embedding.
    pub embed: Linear,
    /// Encoder LSTM (shared by the ego and the neighbours).
    pub encoder: Lstm,
    /// The ego's dynamics embedding.
    pub dynamics: Linear,
    /// 3 x 3 convolution over the grid.
    pub conv: Conv2d,
    /// 3 x 1 convolution.
    pub conv_3x1: Conv2d,
    /// 2 x 1 max pool.
    pub pool: MaxPool2d,
    /// Lateral manoeuvre head.
    pub lateral: Linear,
    /// Longitudinal manoeuvre head.
    pub longitudinal: Linear,
    /// Decoder LSTM.
    pub decoder: Lstm,
    /// Output layer (5 values per step).
    pub out: Linear,
    /// The pooling grid.
    #[module(skip)]
    pub grid: super::grid::GridConfig,
    /// The manoeuvre labels' thresholds (training).
    #[module(skip)]
    pub manoeuvres: super::manoeuvre::ManoeuvreConfig,
}

impl CsLstm {
    /// Every agent's final encoder state [B, A, H] (normalised inputs, missing steps zero).
    fn encode(&self, batch: &Batch) -> Tensor<3> {
        let xy = self.constants.xy_history(batch);
        let [b, a, t, _] = xy.dims();
        // Step-major rows for the recurrence.
        let steps = xy.swap_dims(0, 2).swap_dims(1, 2).reshape([t * b * a, 2]);
        let emb = leaky_relu(dense(&self.embed, steps), LEAKY_SLOPE);
        let zx = input_projection(&self.encoder, emb);
        let g = zx.dims()[1];
        let hidden = super::recurrence(&self.encoder, zx.reshape([t, b * a, g]));
        let h = hidden.dims()[2];
        last_step(hidden).reshape([b, a, h])
    }

    /// The social tensor [B, C, 13, 3] of the neighbours with a full history.
    fn social_tensor(&self, batch: &Batch, encoded: Tensor<3>) -> Tensor<4> {
        let [b, a, h] = encoded.dims();
        let device = encoded.device();
        let xy = host(batch.last_state.clone().narrow(2, 0, 2));
        let full = host(batch.hist_valid.clone().float().sum_dim(2).reshape([b, a]));
        let present: Vec<bool> = full
            .iter()
            .enumerate()
            .map(|(k, n)| k % a == 0 || *n >= HISTORY_STEPS as f32 - 0.5)
            .collect();
        let rows = self.grid.occupancy(&xy, &present, b, a, 1);
        let cells = self.grid.cells();
        let table = Tensor::cat(
            vec![encoded.reshape([b * a, h]), Tensor::zeros([1, h], &device)],
            0,
        );
        let index = Tensor::<1, Int>::from_data(TensorData::new(rows, [b * cells]), &device);
        // [B, lat, long, H] -> channels first, the long axis as the height: [B, H, long, lat].
        table
            .select(0, index)
            .reshape([b, self.grid.cells_lat, self.grid.cells_long, h])
            .permute([0, 3, 2, 1])
    }

    /// Forward pass: the six manoeuvre modes with their probabilities.
    pub fn forward(&self, batch: &Batch) -> Prediction {
        crate::rhp::layers::in_pool_on_flex(&batch.hist, || self.forward_here(batch))
    }

    fn forward_here(&self, batch: &Batch) -> Prediction {
        let b = batch.len();
        let device = batch.hist.device();
        let encoded = self.encode(batch);
        let h = encoded.dims()[2];
        let ego = encoded.clone().narrow(1, 0, 1).reshape([b, h]);
        let dynamics = leaky_relu(dense(&self.dynamics, ego), LEAKY_SLOPE);
        let social = self.social_tensor(batch, encoded);
        let social = leaky_relu(self.conv.forward(social), LEAKY_SLOPE);
        let social = leaky_relu(self.conv_3x1.forward(social), LEAKY_SLOPE);
        let social = self.pool.forward(social);
        let [_, ch, l, w] = social.dims();
        let enc = Tensor::cat(vec![social.reshape([b, ch * l * w]), dynamics], 1);
        let e = enc.dims()[1];
        let lat = log_softmax(dense(&self.lateral, enc.clone()), 1);
        let long = log_softmax(dense(&self.longitudinal, enc.clone()), 1);
        let (nl, ng) = (LATERAL.len(), LONGITUDINAL.len());
        let log_probs =
            (lat.reshape([b, nl, 1]) + long.reshape([b, 1, ng])).reshape([b, MANOEUVRES]);
        // One row per window and manoeuvre: the encoding with the two one-hot classes.
        let classes: Vec<f32> = (0..MANOEUVRES)
            .flat_map(|m| {
                (0..nl)
                    .map(move |i| f32::from(u8::from(i == m / ng)))
                    .chain((0..ng).map(move |j| f32::from(u8::from(j == m % ng))))
            })
            .collect();
        let classes =
            Tensor::<2>::from_data(TensorData::new(classes, [MANOEUVRES, nl + ng]), &device)
                .unsqueeze_dim::<3>(0)
                .expand([b as i64, MANOEUVRES as i64, (nl + ng) as i64]);
        let rows = Tensor::cat(
            vec![
                enc.unsqueeze_dim::<3>(1)
                    .expand([b as i64, MANOEUVRES as i64, e as i64]),
                classes,
            ],
            2,
        )
        .reshape([b * MANOEUVRES, e + nl + ng]);
        let raw = decode(&self.decoder, &self.out, rows);
        let t = raw.dims()[1];
        let raw = raw.reshape([b, MANOEUVRES, t, 5]);
        self.constants.prediction(batch, raw, log_probs)
    }

    /// The training loss: the window's own manoeuvre mode and classes.
    pub fn loss(&self, pred: &Prediction, batch: &Batch, g0: f64) -> LossTerms {
        super::mode_loss(pred, self.manoeuvres.labels(batch), batch, g0)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{max_diff, small, stats, with_garbage};
    use super::*;
    use rhp_schemas::features::FUTURE_STEPS;

    #[test]
    fn six_modes_whose_probabilities_are_the_class_products() {
        let device = Device::flex();
        device.seed(4);
        let model = small().init_cs_lstm(&stats(), &device);
        let batch = crate::synthetic::batch(5, 4, 6, 2, &device);
        let p = model.forward(&batch);
        assert_eq!(p.mu.dims(), [5, 6, FUTURE_STEPS, 2]);
        assert_eq!(p.sigma.dims(), [5, 6, FUTURE_STEPS, 2]);
        assert_eq!(p.rho.dims(), [5, 6, FUTURE_STEPS]);
        let probs = host(p.probs());
        for s in 0..5 {
            let row = &probs[s * 6..(s + 1) * 6];
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            // P(lat, long) = P(lat) P(long): the ratio of braking to normal is the same for
            // every lateral class.
            let r = row[1] / row[0];
            assert!((row[3] / row[2] - r).abs() < 1e-4 && (row[5] / row[4] - r).abs() < 1e-4);
        }
        assert!(host(p.sigma).iter().all(|s| *s > 0.0));
        assert!(host(p.rho).iter().all(|r| r.abs() < 1.0));
    }

    #[test]
    fn missing_steps_and_far_or_partial_neighbours_do_not_change_the_output() {
        let device = Device::flex();
        device.seed(6);
        let model = small().init_cs_lstm(&stats(), &device);
        let batch = crate::synthetic::batch(6, 5, 6, 9, &device);
        let p = model.forward(&batch);
        let q = model.forward(&with_garbage(&batch, &device));
        assert_eq!(max_diff(&p, &q), 0.0);
        // The ego alone, and the ego with neighbours outside the grid or with a partial
        // history: the same prediction.
        let alone = crate::synthetic::batch(3, 0, 6, 9, &device);
        let mut far = crate::synthetic::batch(3, 2, 6, 9, &device);
        let [b, a, t, f] = far.hist.dims();
        let ego = |x: Tensor<4>| x.narrow(1, 0, 1);
        let shift = Tensor::<1>::from_data(
            TensorData::new(vec![200.0f32, 0.0, 0.0, 0.0, 0.0, 0.0], [f]),
            &device,
        );
        far.hist = Tensor::cat(
            vec![
                ego(alone.hist.clone()),
                alone.hist.clone().narrow(1, 0, 1).repeat_dim(1, a - 1)
                    + shift.reshape([1, 1, 1, f]),
            ],
            1,
        );
        far.hist_valid = alone.hist_valid.clone().repeat_dim(1, a);
        far.last_state = far
            .hist
            .clone()
            .narrow(2, t - 1, 1)
            .narrow(3, 0, 4)
            .reshape([b, a, 4]);
        far.ego_future = alone.ego_future.clone();
        let (p, q) = (model.forward(&alone), model.forward(&far));
        assert!(max_diff(&p, &q) < 1e-6, "{}", max_diff(&p, &q));
        // A neighbour beside the ego changes it.
        let mut near = far.clone();
        let back = Tensor::<1>::from_data(
            TensorData::new(vec![-195.0f32, 3.5, 0.0, 0.0, 0.0, 0.0], [f]),
            &device,
        );
        near.hist = Tensor::cat(
            vec![
                far.hist.clone().narrow(1, 0, 1),
                far.hist.clone().narrow(1, 1, 1) + back.reshape([1, 1, 1, f]),
                far.hist.clone().narrow(1, 2, 1),
            ],
            1,
        );
        near.last_state = near
            .hist
            .clone()
            .narrow(2, t - 1, 1)
            .narrow(3, 0, 4)
            .reshape([b, a, 4]);
        assert!(max_diff(&p, &model.forward(&near)) > 1e-4);
        // Half a history: out of the grid again.
        let mut partial = near.clone();
        let mut valid = host(near.hist_valid.clone().float());
        for s in 0..b {
            valid[(s * a + 1) * t] = 0.0;
        }
        partial.hist_valid =
            Tensor::<3>::from_data(TensorData::new(valid, [b, a, t]), &device).greater_elem(0.5);
        assert!(max_diff(&p, &model.forward(&partial)) < 1e-6);
    }

    #[test]
    fn the_loss_fits_the_labelled_manoeuvre_and_differentiates() {
        let device = Device::flex().autodiff();
        device.seed(8);
        let model = small().init_cs_lstm(&stats(), &device);
        let mut batch = crate::synthetic::full_batch(4, 3, 6, 5, &device);
        // Every neighbour with a whole history (the generator lets most appear part-way).
        let [b, a, t] = batch.hist_valid.dims();
        batch.hist_valid = Tensor::<3>::ones([b, a, t], &device).greater_elem(0.5);
        let p = model.forward(&batch);
        let terms = model.loss(&p, &batch, 1.0);
        let labels: Vec<i64> = model
            .manoeuvres
            .labels(&batch)
            .try_to_vec_as::<i64>()
            .unwrap();
        let lp = host(p.log_probs.clone());
        let ce: f32 = labels
            .iter()
            .enumerate()
            .map(|(s, l)| -lp[s * 6 + *l as usize])
            .sum::<f32>()
            / 4.0;
        let v = terms.values();
        assert!((v[4] - ce as f64).abs() < 1e-5, "{} vs {ce}", v[4]);
        assert!((v[0] - v[2] - v[4]).abs() < 1e-5 && v[1] == 0.0 && v[3] == 0.0);
        let grads = terms.total.backward();
        for (name, w) in [
            ("embed", model.embed.weight.val()),
            ("lateral", model.lateral.weight.val()),
            ("out", model.out.weight.val()),
        ] {
            let g = w.grad(&grads).unwrap();
            assert!(host(g.abs().sum())[0] > 0.0, "{name} learns");
        }
        let g = model.conv.weight.val().grad(&grads).unwrap();
        assert!(host(g.abs().sum())[0] > 0.0, "the convolution learns");
    }
}
