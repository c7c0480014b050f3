//! S-LSTM (Alahi et al., "Social LSTM: Human Trajectory Prediction in Crowded Spaces", CVPR
//! 2016), on the vehicle grid of CS-LSTM.
//!
//! Every agent of the window (the ego and its neighbours) has an LSTM (64, shared weights).
//! At each history step `t` the social tensor of agent `i` holds, per cell of the 13 x 3 grid
//! around `i` ([`super::grid`]), the hidden state `h_j(t-1)` of the agent `j` in that cell; it
//! is embedded (`a_i = ReLU(W_a H_i + b_a)`, 32 values) and fed to `i`'s LSTM with the embedded
//! position (`e_i = ReLU(W_e (x_i, y_i) + b_e)`, 32): `h_i(t) = LSTM(h_i(t-1), [e_i, a_i])`.
//! An agent is pooled and updated only at the steps it is present (absent, its state is zero).
//!
//! Prediction: Alahi et al. roll every agent forward jointly, pooling over the others'
//! predicted positions. The windows hold the neighbours' futures only at the five horizon ends,
//! so, as in Deo and Trivedi's S-LSTM baseline, the ego's final state is decoded by an LSTM
//! (128) into one bivariate Gaussian per future step: one mode, trained by its NLL.
use super::{Constants, LearnedConfig, RunStatistics, decode, host, input_projection, lstm_cell};
use crate::batch::{Batch, Prediction};
use crate::loss::LossTerms;
use crate::rhp::layers::dense_relu;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig, Lstm, LstmConfig};
use burn::prelude::*;

impl LearnedConfig {
    /// Builds an S-LSTM with the run's statistics.
    pub fn init_s_lstm(&self, stats: &RunStatistics, device: &Device) -> SLstm {
        SLstm {
            constants: Constants::new(stats, device),
            embed: LinearConfig::new(2, self.input_embedding).init(device),
            social: LinearConfig::new(self.grid.cells() * self.encoder_size, self.social_embedding)
                .init(device),
            encoder: LstmConfig::new(
                self.input_embedding + self.social_embedding,
                self.encoder_size,
                true,
            )
            .init(device),
            decoder: LstmConfig::new(self.encoder_size, self.decoder_size, true).init(device),
            out: LinearConfig::new(self.decoder_size, 5).init(device),
            grid: self.grid.clone(),
        }
    }
}

/// The S-LSTM network.
#[derive(Module, Debug)]
pub struct SLstm {
    /// Input normalisation and output scales.
    pub constants: Constants,
    /// Per-step (x, y) embedding `W_e`.
    pub embed: Linear,
    /// Social-tensor embedding `W_a`.
    pub social: Linear,
    /// The agents' LSTM.
    pub encoder: Lstm,
    /// The ego's decoder LSTM.
    pub decoder: Lstm,
    /// Output layer (5 values per step).
    pub out: Linear,
    /// The pooling grid.
    #[module(skip)]
    pub grid: super::grid::GridConfig,
}

impl SLstm {
    /// Forward pass: one mode (probability 1).
    pub fn forward(&self, batch: &Batch) -> Prediction {
        crate::rhp::layers::in_pool_on_flex(&batch.hist, || self.forward_here(batch))
    }

    /// The ego's final hidden state [B, H] after the socially pooled recurrence.
    fn encode(&self, batch: &Batch) -> Tensor<2> {
        let [b, a, t, _] = batch.hist.dims();
        let device = batch.hist.device();
        let cells = self.grid.cells();
        let hsize = self.encoder.d_hidden;
        let xy = self.constants.xy_history(batch);
        let emb = dense_relu(&self.embed, xy.reshape([b * a, t, 2]));
        // Raw positions and presence on the host: the grid of every agent at every step.
        let pos = host(batch.hist.clone().narrow(3, 0, 2).swap_dims(1, 2)); // [B, T, A, 2]
        let present: Vec<bool> = host(batch.hist_valid.clone().float().swap_dims(1, 2))
            .iter()
            .map(|v| *v > 0.5)
            .collect(); // [B, T, A]
        let mask = batch.hist_valid.clone().float().reshape([b * a, t]);
        let (_, w_h, _) = crate::rhp::layers::lstm_weights(&self.encoder);
        let zero_row = Tensor::<2>::zeros([1, hsize], &device);
        let mut state: Option<(Tensor<2>, Tensor<2>)> = None;
        for s in 0..t {
            let e = emb.clone().narrow(1, s, 1).reshape([b * a, emb.dims()[2]]);
            // The social tensor of every agent from the others' previous states (zero at the
            // first step), one table row per cell: the state of the agent there or zeros.
            let h_prev = state.as_ref().map_or_else(
                || Tensor::zeros([b * a, hsize], &device),
                |(h, _)| h.clone(),
            );
            let at_step =
                |k: usize, width: usize| (k * t + s) * a * width..(k * t + s + 1) * a * width;
            let step_pos: Vec<f32> = (0..b).flat_map(|k| pos[at_step(k, 2)].to_vec()).collect();
            let step_present: Vec<bool> = (0..b)
                .flat_map(|k| present[at_step(k, 1)].to_vec())
                .collect();
            let rows = self.grid.occupancy(&step_pos, &step_present, b, a, a);
            let index =
                Tensor::<1, Int>::from_data(TensorData::new(rows, [b * a * cells]), &device);
            let table = Tensor::cat(vec![h_prev, zero_row.clone()], 0);
            let pooled = dense_relu(
                &self.social,
                table.select(0, index).reshape([b * a, cells * hsize]),
            );
            let x = Tensor::cat(vec![e, pooled], 1);
            let z = input_projection(&self.encoder, x);
            let z = match &state {
                None => z,
                Some((h, _)) => z + h.clone().matmul(w_h.clone()),
            };
            let (h, c) = lstm_cell(z, state.map(|s| s.1));
            // An absent agent keeps a zero state.
            let present = mask.clone().narrow(1, s, 1);
            state = Some((h * present.clone(), c * present));
        }
        let (h, _) = state.expect("a window has history steps");
        h.reshape([b, a, hsize]).narrow(1, 0, 1).reshape([b, hsize])
    }

    fn forward_here(&self, batch: &Batch) -> Prediction {
        let b = batch.len();
        let device = batch.hist.device();
        let raw = decode(&self.decoder, &self.out, self.encode(batch));
        let t = raw.dims()[1];
        self.constants.prediction(
            batch,
            raw.reshape([b, 1, t, 5]),
            Tensor::zeros([b, 1], &device),
        )
    }

    /// The training loss: the NLL of the one mode.
    pub fn loss(&self, pred: &Prediction, batch: &Batch, g0: f64) -> LossTerms {
        let device = pred.mu.device();
        super::mode_loss(pred, Tensor::zeros([batch.len()], &device), batch, g0)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{max_diff, small, stats, with_garbage};
    use super::*;
    use rhp_schemas::features::FUTURE_STEPS;

    #[test]
    fn one_mode_and_padding_is_ignored() {
        let device = Device::flex();
        device.seed(10);
        let model = small().init_s_lstm(&stats(), &device);
        let batch = crate::synthetic::batch(4, 5, 6, 3, &device);
        let p = model.forward(&batch);
        assert_eq!(p.mu.dims(), [4, 1, FUTURE_STEPS, 2]);
        assert_eq!(host(p.probs()), vec![1.0; 4]);
        assert!(host(p.sigma.clone()).iter().all(|s| *s > 0.0));
        let q = model.forward(&with_garbage(&batch, &device));
        assert_eq!(max_diff(&p, &q), 0.0);
    }

    #[test]
    fn neighbours_act_through_the_grid_only() {
        let device = Device::flex();
        device.seed(12);
        let model = small().init_s_lstm(&stats(), &device);
        let alone = crate::synthetic::batch(3, 0, 6, 4, &device);
        let [b, _, t, f] = alone.hist.dims();
        let with = |offset: [f32; 2]| {
            let mut v = vec![0f32; f];
            v[0] = offset[0];
            v[1] = offset[1];
            let shift = Tensor::<1>::from_data(TensorData::new(v, [f]), &device);
            let mut batch = alone.clone();
            batch.hist = Tensor::cat(
                vec![
                    alone.hist.clone(),
                    alone.hist.clone() + shift.reshape([1, 1, 1, f]),
                ],
                1,
            );
            batch.hist_valid = alone.hist_valid.clone().repeat_dim(1, 2);
            batch.last_state = batch
                .hist
                .clone()
                .narrow(2, t - 1, 1)
                .narrow(3, 0, 4)
                .reshape([b, 2, 4]);
            batch
        };
        let p = model.forward(&alone);
        let far = model.forward(&with([100.0, 0.0]));
        assert!(max_diff(&p, &far) < 1e-5, "{}", max_diff(&p, &far));
        let near = model.forward(&with([8.0, 3.5]));
        assert!(max_diff(&p, &near) > 1e-4);
    }

    #[test]
    fn the_social_embedding_learns() {
        let device = Device::flex().autodiff();
        device.seed(14);
        let model = small().init_s_lstm(&stats(), &device);
        let batch = crate::synthetic::full_batch(3, 3, 6, 6, &device);
        let p = model.forward(&batch);
        let terms = model.loss(&p, &batch, 1.0);
        let v = terms.values();
        assert!(v[4] == 0.0 && (v[0] - v[2]).abs() < 1e-6, "{v:?}");
        let grads = terms.total.backward();
        for (name, w) in [
            ("social", model.social.weight.val()),
            ("embed", model.embed.weight.val()),
            ("out", model.out.weight.val()),
        ] {
            let g = w.grad(&grads).unwrap();
            assert!(host(g.abs().sum())[0] > 0.0, "{name} learns");
        }
    }
}
