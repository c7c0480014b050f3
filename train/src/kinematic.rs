//! The kinematic baselines, evaluated by the same code on the same windows as the model.

use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, STEP_S};

use rhp_schemas::features::{STEP_FEATURES, step_feature_index};

/// A baseline predictor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// Constant velocity from the ego's state at t0.
    ConstantVelocity,
    /// Constant acceleration from the ego's state and acceleration at t0.
    ConstantAcceleration,
}

impl Baseline {
    /// The method name in the evaluation files (`cv`, `ca`).
    pub fn name(self) -> &'static str {
        match self {
            Baseline::ConstantVelocity => "cv",
            Baseline::ConstantAcceleration => "ca",
        }
    }

    /// Parses `cv` or `ca`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "cv" => Some(Baseline::ConstantVelocity),
            "ca" => Some(Baseline::ConstantAcceleration),
            _ => None,
        }
    }

    /// A comma-separated list's names (`cv`, `ca`; empty names are skipped, repeats kept
    /// once), in order.
    pub fn parse_list(names: &[String]) -> Result<Vec<Baseline>, String> {
        let mut out = Vec::new();
        for name in names.iter().filter(|n| !n.is_empty()) {
            let b = Baseline::parse(name)
                .ok_or_else(|| format!("unknown baseline `{name}` (cv, ca)"))?;
            if !out.contains(&b) {
                out.push(b);
            }
        }
        Ok(out)
    }

    /// The 25 predicted positions (agent-centric frame, m) from a window's ego history
    /// `[16, F]` (the windows' `STEP_FEATURES`; the last step is t0).
    ///
    /// ```
    /// use rhp_train::kinematic::Baseline;
    /// use rhp_schemas::features::STEP_FEATURES;
    /// let f = STEP_FEATURES.len();
    /// let mut hist = vec![0f32; 16 * f];
    /// hist[15 * f + 2] = 20.0; // vx at t0 (m/s)
    /// let p = Baseline::ConstantVelocity.predict(&hist);
    /// assert_eq!(p[24], [100.0, 0.0]); // 5 s later
    /// ```
    pub fn predict(self, ego_hist: &[f32]) -> Vec<[f64; 2]> {
        let f = STEP_FEATURES.len();
        let last = &ego_hist[(HISTORY_STEPS - 1) * f..HISTORY_STEPS * f];
        let at = |name: &str| step_feature_index(name).map_or(0.0, |i| last[i] as f64);
        let (x, y, vx, vy) = (at("x"), at("y"), at("vx"), at("vy"));
        let (ax, ay) = match self {
            Baseline::ConstantVelocity => (0.0, 0.0),
            Baseline::ConstantAcceleration => (at("ax"), at("ay")),
        };
        (1..=FUTURE_STEPS)
            .map(|s| {
                let t = s as f64 * STEP_S;
                [x + vx * t + 0.5 * ax * t * t, y + vy * t + 0.5 * ay * t * t]
            })
            .collect()
    }
}

/// Constant velocity's minADE over 5 s (its one mode's mean displacement over the 25 steps, m)
/// on the windows of `split`, the quantity training validates its model on, and the windows it
/// covers; `None` when the split has no window. The trainer warns when a model does worse
/// than this extrapolation of the windows' own history.
pub fn constant_velocity_ade(
    files: &crate::data::WindowFiles,
    split: &str,
) -> crate::error::Result<Option<(f64, usize)>> {
    let (mut sum, mut windows) = (0.0, 0usize);
    for (k, path) in files.files.iter().enumerate() {
        let read_err = |e: String| crate::error::Error::Read {
            path: path.clone(),
            message: e,
        };
        let columns = &crate::data::LOADER_COLUMNS;
        let reader = files.read_columns(k, columns, 4096, Some(split))?;
        for batch in reader {
            let batch = batch?;
            let chunk = crate::data::Chunk::from_batch(&batch, split, files.neighbours)
                .map_err(read_err)?;
            for r in 0..chunk.rows {
                let path = Baseline::ConstantVelocity.predict(chunk.ego_hist(r));
                let future = chunk.ego_future(r);
                let ade = path
                    .iter()
                    .enumerate()
                    .map(|(s, p)| {
                        (p[0] - f64::from(future[s * 4])).hypot(p[1] - f64::from(future[s * 4 + 1]))
                    })
                    .sum::<f64>()
                    / FUTURE_STEPS as f64;
                sum += ade;
                windows += 1;
            }
        }
    }
    Ok((windows > 0).then(|| (sum / windows as f64, windows)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hist(state: [f32; 6]) -> Vec<f32> {
        let f = STEP_FEATURES.len();
        let mut h = vec![0f32; HISTORY_STEPS * f];
        for (k, name) in ["x", "y", "vx", "vy", "ax", "ay"].iter().enumerate() {
            h[(HISTORY_STEPS - 1) * f + step_feature_index(name).unwrap()] = state[k];
        }
        h
    }

    #[test]
    fn constant_velocity_is_exact_on_constant_velocity_motion() {
        // A vehicle at 25 m/s drifting 0.5 m/s to the left: its true future is the line.
        let h = hist([0.0, 0.0, 25.0, 0.5, 0.0, 0.0]);
        let truth: Vec<[f64; 2]> = (1..=FUTURE_STEPS)
            .map(|s| [25.0 * 0.2 * s as f64, 0.5 * 0.2 * s as f64])
            .collect();
        let p = Baseline::ConstantVelocity.predict(&h);
        let m = crate::metrics::window_metrics(&[p], &[1.0], &truth);
        for h in 0..5 {
            assert!(m.min_ade[h] < 1e-12 && m.min_fde[h] < 1e-12);
        }
    }

    #[test]
    fn constant_acceleration_follows_the_parabola_and_ignores_nothing() {
        let h = hist([0.0, 0.0, 20.0, 0.0, -2.0, 0.4]);
        let p = Baseline::ConstantAcceleration.predict(&h);
        // At 5 s: x = 20 * 5 - 0.5 * 2 * 25 = 75, y = 0.5 * 0.4 * 25 = 5.
        assert!((p[24][0] - 75.0).abs() < 1e-9 && (p[24][1] - 5.0).abs() < 1e-6);
        // The constant-velocity baseline ignores the acceleration.
        let q = Baseline::ConstantVelocity.predict(&h);
        assert!((q[24][0] - 100.0).abs() < 1e-9 && q[24][1].abs() < 1e-12);
    }
}
