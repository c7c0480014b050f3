//! Generated batches and intentions of the model's shapes, for tests and the benchmark (they
//! need no `windows` files). The motion is plausible highway motion in the agent-centric
//! frame: the ego at the origin heading +x; neighbours in adjacent lanes; futures that
//! accelerate and sometimes change lane.
use crate::batch::Batch;
use crate::error::{Error, Result};
use burn::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZON_INDEX, HORIZONS, STEP_S};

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
    let mut hist = vec![0f32; b * a * HISTORY_STEPS * f];
    let mut valid = vec![false; b * a * HISTORY_STEPS];
    let mut last = vec![0f32; b * a * 4];
    let mut fut = vec![0f32; b * FUTURE_STEPS * 4];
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
                rng.random_range(0..HISTORY_STEPS / 2)
            };
            for h in first..HISTORY_STEPS {
                let t = (h as f64 - (HISTORY_STEPS - 1) as f64) * STEP_S;
                let st = state_at(t);
                let base = ((s * a + k) * HISTORY_STEPS + h) * f;
                for (c, v) in st.iter().enumerate().take(f.saturating_sub(1)) {
                    hist[base + c] = *v as f32;
                }
                hist[base + f - 1] = 1.0;
                valid[(s * a + k) * HISTORY_STEPS + h] = true;
            }
            let st = state_at(0.0);
            for c in 0..4 {
                last[(s * a + k) * 4 + c] = st[c] as f32;
            }
            for (e, step) in HORIZON_INDEX.iter().enumerate() {
                let st = state_at((*step + 1) as f64 * STEP_S);
                for c in 0..4 {
                    ends[((s * a + k) * HORIZONS + e) * 4 + c] = st[c] as f32;
                }
                ends_valid[(s * a + k) * HORIZONS + e] = true;
            }
            if k == 0 {
                for step in 0..FUTURE_STEPS {
                    let st = state_at((step + 1) as f64 * STEP_S);
                    for c in 0..4 {
                        fut[(s * FUTURE_STEPS + step) * 4 + c] = st[c] as f32;
                    }
                }
            }
        }
    }
    Batch {
        hist: Tensor::from_data(TensorData::new(hist, [b, a, HISTORY_STEPS, f]), device),
        hist_valid: Tensor::from_data(TensorData::new(valid, [b, a, HISTORY_STEPS]), device),
        last_state: Tensor::from_data(TensorData::new(last, [b, a, 4]), device),
        ego_future: Tensor::from_data(TensorData::new(fut, [b, FUTURE_STEPS, 4]), device),
        endpoints: Tensor::from_data(TensorData::new(ends, [b, a, HORIZONS, 4]), device),
        endpoints_valid: Tensor::from_data(TensorData::new(ends_valid, [b, a, HORIZONS]), device),
        authors: None,
    }
}

/// Which horizon decides a scene of [`horizon_scenes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// The leader brakes hard within the first second: the 1 s horizon decides.
    Early,
    /// The leader brakes only after 3 s: the 4-5 s horizons decide.
    Late,
}

/// Ego speed range of [`horizon_scenes`] (m/s).
const SCENE_SPEED: std::ops::Range<f64> = 22.0..30.0;
/// Gap from the ego to its leader at t0 (m): close following, so that a leader braking at
/// once is met within the first seconds.
const SCENE_GAP: std::ops::Range<f64> = 8.0..12.0;
/// The leader's deceleration once it brakes (m/s^2).
const SCENE_DECEL: std::ops::Range<f64> = 4.0..9.0;
/// When the leader starts braking (s after t0), per kind.
const SCENE_EARLY_BRAKE_S: std::ops::Range<f64> = 0.0..0.3;
const SCENE_LATE_BRAKE_S: std::ops::Range<f64> = 3.2..3.8;
/// The ego's reaction time to its leader's braking (s).
const SCENE_REACTION_S: f64 = 0.2;

/// `b` generated scenes whose decisive interaction sits at one end of the 1..5 s horizons, of
/// kinds alternating [`SceneKind::Early`], [`SceneKind::Late`] (returned per scene), with
/// `f` features per step as in [`batch`] and 3 neighbour slots: the ego's leader in its lane,
/// and a vehicle in each adjacent lane cruising at its own speed.
///
/// Up to t0 the two kinds are alike: every vehicle drives at a constant speed, the leader
/// 8-12 m ahead at the ego's speed. After t0 the leader brakes at 4-9 m/s^2 (until it
/// stops) from a time drawn in 0-0.3 s (early) or 3.2-3.8 s (late), and the ego brakes
/// the same way 0.2 s later. So nothing in the history tells the ego's future; the
/// neighbours' futures (their states at the horizons, `endpoints`) tell it. An intention
/// that keeps the ego's speed meets the leader at 1-2 s in early scenes and at 4-5 s in
/// late ones. Deterministic in `seed`.
pub fn horizon_scenes(b: usize, f: usize, seed: u64, device: &Device) -> (Batch, Vec<SceneKind>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let a = 4;
    let mut hist = vec![0f32; b * a * HISTORY_STEPS * f];
    let mut last = vec![0f32; b * a * 4];
    let mut fut = vec![0f32; b * FUTURE_STEPS * 4];
    let mut ends = vec![0f32; b * a * HORIZONS * 4];
    let mut kinds = Vec::with_capacity(b);
    for s in 0..b {
        let kind = if s % 2 == 0 {
            SceneKind::Early
        } else {
            SceneKind::Late
        };
        kinds.push(kind);
        let v0 = rng.random_range(SCENE_SPEED);
        let gap = rng.random_range(SCENE_GAP);
        let decel = rng.random_range(SCENE_DECEL);
        let brake_at = match kind {
            SceneKind::Early => rng.random_range(SCENE_EARLY_BRAKE_S),
            SceneKind::Late => rng.random_range(SCENE_LATE_BRAKE_S),
        };
        // (x at t0, lane, speed, braking start or none) of the ego, the leader, the others.
        let agents = [
            (0.0, 0.0, v0, Some(brake_at + SCENE_REACTION_S)),
            (gap, 0.0, v0, Some(brake_at)),
            (
                rng.random_range(-30.0..30.0),
                LANE_M,
                v0 + rng.random_range(-4.0..4.0),
                None,
            ),
            (
                rng.random_range(-30.0..30.0),
                -LANE_M,
                v0 + rng.random_range(-4.0..4.0),
                None,
            ),
        ];
        for (k, &(x0, y, v, brake)) in agents.iter().enumerate() {
            let state_at = |t: f64| -> [f64; 4] {
                match brake {
                    Some(t_b) if t > t_b => {
                        // Constant deceleration from t_b until the vehicle stops.
                        let dt = (t - t_b).min(v / decel);
                        let speed = v - decel * dt;
                        [x0 + v * t_b + v * dt - 0.5 * decel * dt * dt, y, speed, 0.0]
                    }
                    _ => [x0 + v * t, y, v, 0.0],
                }
            };
            for h in 0..HISTORY_STEPS {
                let t = (h as f64 - (HISTORY_STEPS - 1) as f64) * STEP_S;
                let base = ((s * a + k) * HISTORY_STEPS + h) * f;
                for (c, value) in state_at(t).iter().enumerate().take(f.saturating_sub(1)) {
                    hist[base + c] = *value as f32;
                }
                hist[base + f - 1] = 1.0;
            }
            for (c, value) in state_at(0.0).iter().enumerate() {
                last[(s * a + k) * 4 + c] = *value as f32;
            }
            for (e, step) in HORIZON_INDEX.iter().enumerate() {
                let st = state_at((*step + 1) as f64 * STEP_S);
                for c in 0..4 {
                    ends[((s * a + k) * HORIZONS + e) * 4 + c] = st[c] as f32;
                }
            }
            if k == 0 {
                for step in 0..FUTURE_STEPS {
                    let st = state_at((step + 1) as f64 * STEP_S);
                    for c in 0..4 {
                        fut[(s * FUTURE_STEPS + step) * 4 + c] = st[c] as f32;
                    }
                }
            }
        }
    }
    let batch = Batch {
        hist: Tensor::from_data(TensorData::new(hist, [b, a, HISTORY_STEPS, f]), device),
        hist_valid: Tensor::from_data(
            TensorData::new(vec![true; b * a * HISTORY_STEPS], [b, a, HISTORY_STEPS]),
            device,
        ),
        last_state: Tensor::from_data(TensorData::new(last, [b, a, 4]), device),
        ego_future: Tensor::from_data(TensorData::new(fut, [b, FUTURE_STEPS, 4]), device),
        endpoints: Tensor::from_data(TensorData::new(ends, [b, a, HORIZONS, 4]), device),
        endpoints_valid: Tensor::from_data(
            TensorData::new(vec![true; b * a * HORIZONS], [b, a, HORIZONS]),
            device,
        ),
        authors: None,
    };
    (batch, kinds)
}

/// Mean and (population) standard deviation of `values` over the scenes of `kind`
/// (`values[s]` belongs to scene `s` of `kinds`): how the whole-model test and the profile's
/// bound compare the two kinds of [`horizon_scenes`]. `(NaN, NaN)` where no scene is of `kind`.
pub fn kind_mean_sd(values: &[f64], kinds: &[SceneKind], kind: SceneKind) -> (f64, f64) {
    let of_kind: Vec<f64> = values
        .iter()
        .zip(kinds)
        .filter(|(_, k)| **k == kind)
        .map(|(v, _)| *v)
        .collect();
    let n = of_kind.len() as f64;
    let mean = of_kind.iter().sum::<f64>() / n;
    let var = of_kind.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// The ego's states at the five horizons of `batch`'s windows [B, 5, 4], as intention
/// trajectories (the store's intentions are centres of such states).
pub fn ego_horizon_states(batch: &Batch) -> Tensor<3> {
    let b = batch.len();
    batch
        .endpoints
        .clone()
        .narrow(1, 0, 1)
        .reshape([b, HORIZONS, 4])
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

/// The values of a tensor on the host, as f32.
pub fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| Error::Internal(format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Per kind, against the values worked out by hand: early {1, 3} (mean 2, sd 1), late
    /// {10} (mean 10, sd 0); no scene of a kind gives NaN.
    #[test]
    fn kind_mean_sd_takes_each_kinds_scenes_only() {
        use SceneKind::{Early, Late};
        let (values, kinds) = ([1.0, 10.0, 3.0], [Early, Late, Early]);
        assert_eq!(kind_mean_sd(&values, &kinds, Early), (2.0, 1.0));
        assert_eq!(kind_mean_sd(&values, &kinds, Late), (10.0, 0.0));
        let (m, sd) = kind_mean_sd(&values[..1], &kinds[..1], Late);
        assert!(m.is_nan() && sd.is_nan());
    }

    /// The scenes' physics, read back from the tensors: histories at constant speed (alike in
    /// both kinds), the leader 8-12 m ahead at t0 and never reached, speeds that only fall,
    /// by at most the largest deceleration; an early scene's ego slower than at t0 by 1 s, a
    /// late scene's ego at its t0 speed until 3.4 s.
    #[test]
    fn horizon_scenes_brake_where_their_kind_says() {
        let device = Device::flex();
        let (batch, kinds) = horizon_scenes(40, 6, 3, &device);
        let hist = host(batch.hist.clone()).unwrap();
        let last = host(batch.last_state.clone()).unwrap();
        let fut = host(batch.ego_future.clone()).unwrap();
        let ends = host(batch.endpoints.clone()).unwrap();
        let (a, f) = (4, 6);
        for (s, kind) in kinds.iter().enumerate() {
            assert_eq!(*kind, [SceneKind::Early, SceneKind::Late][s % 2]);
            for k in 0..a {
                let v = last[(s * a + k) * 4 + 2] as f64;
                for h in 0..HISTORY_STEPS {
                    let t = (h as f64 - (HISTORY_STEPS - 1) as f64) * STEP_S;
                    let x = hist[((s * a + k) * HISTORY_STEPS + h) * f] as f64;
                    let x0 = last[(s * a + k) * 4] as f64;
                    assert!(
                        (x - (x0 + v * t)).abs() < 1e-3,
                        "scene {s} agent {k} step {h}"
                    );
                }
            }
            let v0 = last[s * a * 4 + 2] as f64;
            let gap = last[(s * a + 1) * 4] as f64;
            assert!((8.0..12.0).contains(&gap), "gap {gap}");
            let mut prev = v0;
            for step in 0..FUTURE_STEPS {
                let speed = fut[(s * FUTURE_STEPS + step) * 4 + 2] as f64;
                assert!(speed <= prev + 1e-4 && speed >= -1e-4);
                assert!(
                    prev - speed <= 9.0 * STEP_S + 1e-3,
                    "deceleration above 9 m/s^2"
                );
                prev = speed;
                let t = (step + 1) as f64 * STEP_S;
                match kind {
                    SceneKind::Early if step == 4 => assert!(speed < v0 - 2.0, "{speed} {v0}"),
                    SceneKind::Late if t < 3.4 => assert!((speed - v0).abs() < 1e-4),
                    _ => {}
                }
            }
            for e in 0..HORIZONS {
                let ego = ends[(s * a * HORIZONS + e) * 4] as f64;
                let leader = ends[((s * a + 1) * HORIZONS + e) * 4] as f64;
                assert!(
                    leader - ego > 1.0,
                    "scene {s} horizon {e}: {leader} - {ego}"
                );
                let step = HORIZON_INDEX[e];
                assert_eq!(ego as f32, fut[(s * FUTURE_STEPS + step) * 4]);
            }
        }
    }
}
