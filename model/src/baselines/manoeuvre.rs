//! CS-LSTM's six manoeuvre classes (lateral keep / left / right x longitudinal normal /
//! braking), labelled from each window's own history and future as Deo and Trivedi label them.
//!
//! The paper's rules (NGSIM, 10 Hz), and what they become on the windows:
//! - **lateral**: a lane change when the lane id 4 s after t0 differs from the one at t0 (or the
//!   one at t0 from the one 4 s before). The windows hold no future lane ids, and their agent
//!   frame turns with the ego's heading at t0 (during a lane change that heading already points
//!   across the lanes), so the lateral move is measured across the ego's *course over its
//!   history* (the chord from t0 - 3 s to t0, which a lane change starting at t0 leaves along
//!   the road): left / right when the ego is more than [`ManoeuvreConfig::lane_change_m`]
//!   (half a 3.5 m lane) to that side of the chord's extension 4 s after t0. Only the future
//!   counts: the label says what the ego does next, which is what the decoder is conditioned on.
//! - **longitudinal**: braking when the mean speed over the 5 s future is below
//!   [`ManoeuvreConfig::braking_ratio`] (0.8) times the mean speed over the 3 s history, both
//!   along the same course (the paper's rule, with its 3 s history and 5 s future); an ego
//!   slower than [`ManoeuvreConfig::min_speed_mps`] over its history is not braking.
use crate::batch::Batch;
use burn::config::Config;
use burn::prelude::*;
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, STEP_S};

/// Lateral manoeuvres, in mode order.
pub const LATERAL: [&str; 3] = ["keep", "left", "right"];
/// Longitudinal manoeuvres, in mode order.
pub const LONGITUDINAL: [&str; 2] = ["normal", "braking"];
/// Manoeuvre classes: mode `lat * 2 + long`.
pub const MANOEUVRES: usize = LATERAL.len() * LONGITUDINAL.len();

/// Thresholds of the manoeuvre labels.
#[derive(Config, Debug, PartialEq)]
pub struct ManoeuvreConfig {
    /// Lateral offset from the history's course that makes a lane change (m).
    #[config(default = 1.75)]
    pub lane_change_m: f64,
    /// When after t0 the lateral offset is measured (s): the paper's 4 s.
    #[config(default = 4.0)]
    pub lateral_after_s: f64,
    /// Future / history mean-speed ratio below which the ego brakes.
    #[config(default = 0.8)]
    pub braking_ratio: f64,
    /// Mean history speed below which no window is braking (m/s).
    #[config(default = 1.0)]
    pub min_speed_mps: f64,
}

impl ManoeuvreConfig {
    /// Checks the thresholds.
    pub fn validate(&self) -> Result<(), String> {
        let step = (self.lateral_after_s / STEP_S).round();
        if !(self.lane_change_m > 0.0
            && self.braking_ratio > 0.0
            && self.min_speed_mps >= 0.0
            && (1.0..=FUTURE_STEPS as f64).contains(&step))
        {
            return Err(format!(
                "manoeuvre thresholds must be positive, with the lateral time within the 5 s future (got {self:?})"
            ));
        }
        Ok(())
    }

    /// The manoeuvre class `lat * 2 + long` of one window from the ego's positions (m, agent
    /// frame): at the start of the history (t0 - 3 s), at t0, and its 25 future positions.
    ///
    /// ```
    /// use rhp_model::baselines::manoeuvre::ManoeuvreConfig;
    /// let m = ManoeuvreConfig::new();
    /// // 30 m/s straight on, then 3.5 m to the left within the 5 s at the same speed.
    /// let future: Vec<[f64; 2]> = (1..=25)
    ///     .map(|k| [6.0 * k as f64, 3.5 * (k as f64 / 25.0).min(1.0)])
    ///     .collect();
    /// assert_eq!(m.label([-90.0, 0.0], [0.0, 0.0], &future), 2); // left (1), normal (0)
    /// ```
    pub fn label(&self, start: [f64; 2], t0: [f64; 2], future: &[[f64; 2]]) -> usize {
        let (cx, cy) = (t0[0] - start[0], t0[1] - start[1]);
        let chord = cx.hypot(cy);
        let history_s = (HISTORY_STEPS - 1) as f64 * STEP_S;
        // Along the course (the agent's x axis when it stood still).
        let (ux, uy) = if chord > 1e-3 {
            (cx / chord, cy / chord)
        } else {
            (1.0, 0.0)
        };
        let offset = |p: [f64; 2]| -> (f64, f64) {
            let (dx, dy) = (p[0] - t0[0], p[1] - t0[1]);
            (dx * ux + dy * uy, -dx * uy + dy * ux)
        };
        let k = ((self.lateral_after_s / STEP_S).round() as usize).clamp(1, future.len()) - 1;
        let (_, lateral) = offset(future[k]);
        let lat = if lateral > self.lane_change_m {
            1
        } else if lateral < -self.lane_change_m {
            2
        } else {
            0
        };
        let v_hist = chord / history_s;
        let (along, _) = offset(future[future.len() - 1]);
        let v_fut = along / (future.len() as f64 * STEP_S);
        let braking = v_hist >= self.min_speed_mps && v_fut < self.braking_ratio * v_hist;
        lat * 2 + usize::from(braking)
    }

    /// The class of every window of `batch` [B] (read back from the device: the labels are a
    /// few comparisons per window).
    pub fn labels(&self, batch: &Batch) -> Tensor<1, Int> {
        let [b, _, _, f] = batch.hist.dims();
        let device = batch.hist.device();
        let ends = |step: usize| -> Vec<f32> {
            crate::batch::host(
                batch
                    .hist
                    .clone()
                    .slice([0..b, 0..1, step..step + 1, 0..2.min(f)]),
            )
        };
        let (start, t0) = (ends(0), ends(HISTORY_STEPS - 1));
        let future =
            crate::batch::host(
                batch
                    .ego_future
                    .clone()
                    .slice([0..b, 0..FUTURE_STEPS, 0..2]),
            );
        let xy = |v: &[f32], i: usize| [v[i * 2] as f64, v[i * 2 + 1] as f64];
        let labels: Vec<i64> = (0..b)
            .map(|s| {
                let fut: Vec<[f64; 2]> = (0..FUTURE_STEPS)
                    .map(|k| xy(&future, s * FUTURE_STEPS + k))
                    .collect();
                self.label(xy(&start, s), xy(&t0, s), &fut) as i64
            })
            .collect();
        Tensor::from_data(TensorData::new(labels, [b]), &device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(speed: f64, lateral_at: impl Fn(f64) -> f64) -> Vec<[f64; 2]> {
        (1..=FUTURE_STEPS)
            .map(|k| {
                let t = k as f64 * STEP_S;
                [speed * t, lateral_at(t)]
            })
            .collect()
    }

    #[test]
    fn lateral_and_longitudinal_classes_follow_the_thresholds() {
        let m = ManoeuvreConfig::new();
        let (start, t0) = ([-90.0, 0.0], [0.0, 0.0]); // 30 m/s over the history
        assert_eq!(
            m.label(start, t0, &straight(30.0, |_| 0.0)),
            0,
            "keep, normal"
        );
        // Right by 2 m at 4 s: a lane change to the right (class 2), normal.
        assert_eq!(m.label(start, t0, &straight(30.0, |t| -0.5 * t)), 4);
        // 1.7 m at 4 s is under half a lane: kept.
        assert_eq!(m.label(start, t0, &straight(30.0, |t| 1.7 * t / 4.0)), 0);
        // Mean future speed 23 m/s < 0.8 * 30: braking; 25 m/s is not.
        assert_eq!(m.label(start, t0, &straight(23.0, |_| 0.0)), 1);
        assert_eq!(m.label(start, t0, &straight(25.0, |_| 0.0)), 0);
        assert_eq!(
            m.label(start, t0, &straight(23.0, |t| 0.6 * t)),
            3,
            "left, braking"
        );
        // Standing still: not braking, whatever the future.
        assert_eq!(m.label([0.0, 0.0], t0, &straight(0.0, |_| 0.0)), 0);
    }

    #[test]
    fn a_lane_change_in_progress_is_measured_across_the_course_not_the_heading() {
        let m = ManoeuvreConfig::new();
        // Along the road the ego moved 1.2 m left over its history and goes on to a full lane
        // (3.5 m) 2 s after t0, then straight. In the agent frame, turned by its heading at t0
        // (1.5 m/s across at 30 m/s, 2.86 degrees), it seems to swerve right; across its course
        // it is left of the course's extension by 2.3 m - 0.0133 * 120 m = 0.7 m: kept.
        let h = (1.5f64 / 30.0).atan();
        let (s, c) = h.sin_cos();
        let to_agent = |x: f64, y: f64| [c * x + s * y, -s * x + c * y];
        let road: Vec<[f64; 2]> = (1..=FUTURE_STEPS)
            .map(|k| {
                let t = k as f64 * STEP_S;
                [30.0 * t, (1.5 * t).min(2.3)]
            })
            .collect();
        let future: Vec<[f64; 2]> = road.iter().map(|p| to_agent(p[0], p[1])).collect();
        assert!(
            future[19][1] < -3.0,
            "the heading frame reads a swerve right"
        );
        assert_eq!(m.label(to_agent(-90.0, -1.2), [0.0, 0.0], &future), 0);
    }

    #[test]
    fn labels_of_a_batch_match_the_rule() {
        let device = Device::flex();
        let batch = crate::synthetic::batch(12, 2, 6, 4, &device);
        let m = ManoeuvreConfig::new();
        let got = batch_labels(&m, &batch);
        let hist = crate::batch::host(batch.hist.clone());
        let fut = crate::batch::host(batch.ego_future.clone());
        let a = 3;
        for (s, label) in got.iter().enumerate() {
            let at = |h: usize| {
                let i = ((s * a) * HISTORY_STEPS + h) * 6;
                [hist[i] as f64, hist[i + 1] as f64]
            };
            let future: Vec<[f64; 2]> = (0..FUTURE_STEPS)
                .map(|k| {
                    [
                        fut[(s * FUTURE_STEPS + k) * 4] as f64,
                        fut[(s * FUTURE_STEPS + k) * 4 + 1] as f64,
                    ]
                })
                .collect();
            assert_eq!(
                *label,
                m.label(at(0), at(HISTORY_STEPS - 1), &future) as i64
            );
        }
        // The generator changes lanes in about 30% of windows: some labels are lateral.
        assert!(got.iter().any(|l| *l >= 2), "{got:?}");
    }

    fn batch_labels(m: &ManoeuvreConfig, batch: &Batch) -> Vec<i64> {
        m.labels(batch).try_to_vec_as::<i64>().unwrap()
    }
}
