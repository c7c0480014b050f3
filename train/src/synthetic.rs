//! Generated batches and intentions of the model's shapes, for tests and the benchmark (they
//! need no `windows` files). The motion is plausible highway motion in the agent-centric
//! frame: the ego at the origin heading +x; neighbours in adjacent lanes; futures that
//! accelerate and sometimes change lane.
use crate::model::{Batch, DT_S, FUTURE, HISTORY, HORIZON_IDX, HORIZONS};
use burn::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Lane width used by the generator (m).
const LANE_M: f64 = 3.5;

/// A generated batch of `b` windows with `n` neighbour slots, of which a random number (0..=n)
/// is filled, and `f` features per step (x, y, vx, vy in m and m/s, then zeros, the last one
/// the validity flag, as in the windows' `STEP_FEATURES`). Deterministic in `seed`.
pub fn batch(b: usize, n: usize, f: usize, seed: u64, device: &Device) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let filled: Vec<usize> = (0..b).map(|_| rng.random_range(0..=n)).collect();
    batch_with(b, n, f, &filled, &mut rng, device)
}

/// [`batch`] with every slot filled (the benchmark's N = 8 and N = 30 cases).
pub fn full_batch(b: usize, n: usize, f: usize, seed: u64, device: &Device) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    batch_with(b, n, f, &vec![n; b], &mut rng, device)
}

fn batch_with(
    b: usize,
    n: usize,
    f: usize,
    filled: &[usize],
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Batch {
    let a = n + 1;
    let mut hist = vec![0f32; b * a * HISTORY * f];
    let mut valid = vec![false; b * a * HISTORY];
    let mut last = vec![0f32; b * a * 4];
    let mut fut = vec![0f32; b * FUTURE * 4];
    let mut ends = vec![0f32; b * a * HORIZONS * 4];
    let mut ends_valid = vec![false; b * a * HORIZONS];
    for s in 0..b {
        let v0: f64 = rng.random_range(20.0..35.0);
        for k in 0..a {
            if k > filled[s] {
                continue;
            }
            let (x0, y0, vx, vy) = if k == 0 {
                (0.0, 0.0, v0, rng.random_range(-0.3..0.3))
            } else {
                let lane = rng.random_range(-1i32..=1) as f64;
                (
                    rng.random_range(-40.0..40.0),
                    lane * LANE_M + rng.random_range(-0.3..0.3),
                    v0 + rng.random_range(-5.0..5.0),
                    rng.random_range(-0.3..0.3),
                )
            };
            let acc: f64 = rng.random_range(-1.5..1.5);
            let change = if rng.random_range(0.0..1.0) < 0.3 {
                LANE_M
                    * if rng.random_range(0.0..1.0) < 0.5 {
                        1.0
                    } else {
                        -1.0
                    }
            } else {
                0.0
            };
            let state_at = |t: f64| -> [f64; 4] {
                if t <= 0.0 {
                    [x0 + vx * t, y0 + vy * t, vx, vy]
                } else {
                    // Smooth lane change over 5 s: y offset change * (3u^2 - 2u^3).
                    let u = t / 5.0;
                    let lat = change * (3.0 * u * u - 2.0 * u * u * u);
                    let dlat = change * (6.0 * u - 6.0 * u * u) / 5.0;
                    [
                        x0 + vx * t + 0.5 * acc * t * t,
                        y0 + vy * t + lat,
                        vx + acc * t,
                        vy + dlat,
                    ]
                }
            };
            // A neighbour may appear part-way through the history.
            let first = if k == 0 {
                0
            } else {
                rng.random_range(0..HISTORY / 2)
            };
            for h in first..HISTORY {
                let t = (h as f64 - (HISTORY - 1) as f64) * DT_S;
                let st = state_at(t);
                let base = ((s * a + k) * HISTORY + h) * f;
                for (c, v) in st.iter().enumerate().take(f.saturating_sub(1)) {
                    hist[base + c] = *v as f32;
                }
                hist[base + f - 1] = 1.0;
                valid[(s * a + k) * HISTORY + h] = true;
            }
            let st = state_at(0.0);
            for c in 0..4 {
                last[(s * a + k) * 4 + c] = st[c] as f32;
            }
            for (e, step) in HORIZON_IDX.iter().enumerate() {
                let st = state_at((*step + 1) as f64 * DT_S);
                for c in 0..4 {
                    ends[((s * a + k) * HORIZONS + e) * 4 + c] = st[c] as f32;
                }
                ends_valid[(s * a + k) * HORIZONS + e] = true;
            }
            if k == 0 {
                for step in 0..FUTURE {
                    let st = state_at((step + 1) as f64 * DT_S);
                    for c in 0..4 {
                        fut[(s * FUTURE + step) * 4 + c] = st[c] as f32;
                    }
                }
            }
        }
    }
    Batch {
        hist: Tensor::from_data(TensorData::new(hist, [b, a, HISTORY, f]), device),
        hist_valid: Tensor::from_data(TensorData::new(valid, [b, a, HISTORY]), device),
        last_state: Tensor::from_data(TensorData::new(last, [b, a, 4]), device),
        ego_future: Tensor::from_data(TensorData::new(fut, [b, FUTURE, 4]), device),
        endpoints: Tensor::from_data(TensorData::new(ends, [b, a, HORIZONS, 4]), device),
        endpoints_valid: Tensor::from_data(TensorData::new(ends_valid, [b, a, HORIZONS]), device),
    }
}

/// `j` generated intention trajectories [J, 5, 4]: constant speeds of 15..40 m/s along x with
/// lateral offsets of -1, 0 or +1 lane reached by 5 s. Deterministic in `seed`.
pub fn intentions(j: usize, seed: u64, device: &Device) -> Tensor<3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = Vec::with_capacity(j * HORIZONS * 4);
    for _ in 0..j {
        let speed: f64 = rng.random_range(15.0..40.0);
        let lane = rng.random_range(-1i32..=1) as f64 * LANE_M;
        for e in 1..=HORIZONS {
            let t = e as f64;
            let u = t / 5.0;
            v.extend_from_slice(&[
                (speed * t) as f32,
                (lane * (3.0 * u * u - 2.0 * u * u * u)) as f32,
                speed as f32,
                (lane * (6.0 * u - 6.0 * u * u) / 5.0) as f32,
            ]);
        }
    }
    Tensor::from_data(TensorData::new(v, [j, HORIZONS, 4]), device)
}
