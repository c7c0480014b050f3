//! A training batch of the authors' network: their inputs and targets
//! ([`super::inputs::TrainingWindow`]) of the windows of one loader batch, on the device.
use super::inputs::TrainingWindow;
use super::net::AuthorsInput;
use super::{AuthorsDataset, FEATURES};
use burn::prelude::*;
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZONS};

/// What their training step reads of a batch (AUTHORS-CODE.md 1.2, 3), and the map of their
/// outputs to this project's agent frame (for the metrics).
#[derive(Debug, Clone)]
pub struct AuthorsBatch {
    /// The network's inputs.
    pub input: AuthorsInput,
    /// `[B, 25, 2]` the ego's future offsets (ft, (y, x)).
    pub fut: Tensor<3>,
    /// `[B, 25, 2]` the ego's future velocities (ft/s, (vy, vx)).
    pub v_fut: Tensor<3>,
    /// `[B, 25]` 1 where a future step exists.
    pub mask: Tensor<2>,
    /// `[B, N, 5, 4]` the rows' states at 1..5 s (m, (x, y, vx, vy), ego-relative); the
    /// coarse endpoints' targets.
    pub foe_future: Tensor<4>,
    /// `[B, 2, 2]` raw-axis offsets (x, y) to agent-frame offsets, per window.
    pub to_agent: Tensor<3>,
}

impl AuthorsBatch {
    /// The batch of `windows` (in order) of `dataset`'s configuration, on `device`.
    pub fn new(dataset: AuthorsDataset, windows: &[&TrainingWindow], device: &Device) -> Self {
        let b = windows.len();
        let n = dataset.agents();
        let cat = |f: fn(&TrainingWindow) -> &[f32]| -> Vec<f32> {
            windows.iter().flat_map(|w| f(w).iter().copied()).collect()
        };
        let grid = cat(|w| &w.input.grid);
        let adj = cat(|w| &w.input.adj);
        let direction: Vec<i64> = windows.iter().map(|w| w.input.direction).collect();
        let to_agent: Vec<f32> = windows.iter().flat_map(|w| w.to_agent()).collect();
        Self {
            input: AuthorsInput {
                grid: Tensor::from_data(
                    TensorData::new(grid, [b, n, HISTORY_STEPS, FEATURES]),
                    device,
                ),
                adj: Tensor::from_data(TensorData::new(adj, [b, n]), device),
                direction: Tensor::from_data(TensorData::new(direction, [b]), device),
            },
            fut: Tensor::from_data(
                TensorData::new(cat(|w| &w.fut), [b, FUTURE_STEPS, 2]),
                device,
            ),
            v_fut: Tensor::from_data(
                TensorData::new(cat(|w| &w.v_fut), [b, FUTURE_STEPS, 2]),
                device,
            ),
            mask: Tensor::from_data(TensorData::new(cat(|w| &w.mask), [b, FUTURE_STEPS]), device),
            foe_future: Tensor::from_data(
                TensorData::new(cat(|w| &w.foe_future), [b, n, HORIZONS, 4]),
                device,
            ),
            to_agent: Tensor::from_data(TensorData::new(to_agent, [b, 2, 2]), device),
        }
    }

    /// Moves every tensor to `device`.
    pub fn to_device(self, device: &Device) -> Self {
        Self {
            input: AuthorsInput {
                grid: self.input.grid.to_device(device),
                adj: self.input.adj.to_device(device),
                direction: self.input.direction.to_device(device),
            },
            fut: self.fut.to_device(device),
            v_fut: self.v_fut.to_device(device),
            mask: self.mask.to_device(device),
            foe_future: self.foe_future.to_device(device),
            to_agent: self.to_agent.to_device(device),
        }
    }

    /// Windows in the batch.
    pub fn len(&self) -> usize {
        self.mask.dims()[0]
    }

    /// Whether the batch holds no window.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Position means of their output `[B, 6, 25, 7]` in the agent frame `[B, 6, 25, 2]` (m).
    pub fn agent_frame_mu(&self, trajectory: &Tensor<4>) -> Tensor<4> {
        let [b, c, t, _] = trajectory.dims();
        // Channels 0, 1 are (y, x) in feet: (x, y) in metres, then the window's map.
        let yx = trajectory.clone().narrow(3, 0, 2) * super::FT;
        let xy = Tensor::cat(vec![yx.clone().narrow(3, 1, 1), yx.narrow(3, 0, 1)], 3);
        xy.reshape([b, c * t, 2])
            .matmul(self.to_agent.clone().swap_dims(1, 2))
            .reshape([b, c, t, 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::authors::frame::to_agent_frame;
    use crate::authors::inputs::{AxisSigns, WindowInput};

    /// The batch's agent-frame means are those of [`to_agent_frame`], the evaluation's map,
    /// for both highD driving directions and a turned heading.
    #[test]
    fn agent_frame_means_match_the_evaluations_map() {
        let dev = Device::flex();
        let ds = AuthorsDataset::HighD;
        let n = ds.agents();
        let modes = crate::authors::MODES;
        let window = |signs: AxisSigns, heading: f64| TrainingWindow {
            input: WindowInput {
                grid: vec![0.0; n * HISTORY_STEPS * FEATURES],
                adj: vec![1.0; n],
                direction: 0,
                signs,
            },
            fut: vec![0.0; FUTURE_STEPS * 2],
            v_fut: vec![0.0; FUTURE_STEPS * 2],
            mask: vec![1.0; FUTURE_STEPS],
            foe_future: vec![0.0; n * HORIZONS * 4],
            heading,
        };
        let windows = [
            window(AxisSigns::of(ds, 1), 0.0),
            window(AxisSigns::of(ds, 2), 0.3),
        ];
        let refs: Vec<&TrainingWindow> = windows.iter().collect();
        let batch = AuthorsBatch::new(ds, &refs, &dev);
        let per = modes * FUTURE_STEPS * 7;
        let traj: Vec<f32> = (0..2 * per)
            .map(|i| ((i * 37) % 101) as f32 - 50.0)
            .collect();
        let t = Tensor::<4>::from_data(
            TensorData::new(traj.clone(), [2, modes, FUTURE_STEPS, 7]),
            &dev,
        );
        let mu = batch
            .agent_frame_mu(&t)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let prob = vec![1.0 / modes as f32; modes];
        for (b, w) in windows.iter().enumerate() {
            let want = to_agent_frame(
                &traj[b * per..(b + 1) * per],
                &prob,
                w.input.signs,
                w.heading,
            );
            for k in 0..modes {
                for s in 0..FUTURE_STEPS {
                    let at = ((b * modes + k) * FUTURE_STEPS + s) * 2;
                    for c in 0..2 {
                        let d = (f64::from(mu[at + c]) - want.mu[k][s][c]).abs();
                        assert!(d < 1e-4, "window {b} mode {k} step {s}: {d}");
                    }
                }
            }
        }
    }
}
