//! Displacement metrics of one window (METHOD.md, Metrics) and their aggregation into the
//! summary's groups, in both conventions. Pure functions over host values, in f64; and the
//! batch-mean minADE / minFDE at 5 s on tensors that training's validation reports
//! ([`min_ade_fde_of`]).
//!
//! - **The paper's (the authors' evaluation, Table I):** one mode `a` per window, the one with
//!   the least summed L2 error over all 25 steps; minADE@t and minFDE@t are that mode's ADE
//!   over steps 1..5t and its error at step 5t. RMSE@t is that of the most probable mode (the
//!   paper's text); the authors' code also prints it for mode `a`, kept as `rmse_best_mode`.
//! - **Per-horizon minimum** (common elsewhere): minADE@t and minFDE@t each a separate minimum
//!   over the modes. Lower or equal to the paper's for the same predictions; equal at minADE@5.
use burn::prelude::*;
use rhp_model::Prediction;
use rhp_schemas::evaluation::HORIZONS_S;
use rhp_schemas::features::{FUTURE_STEPS, STEPS_PER_S};
use serde::Serialize;
use std::collections::BTreeMap;

/// The metrics of one window.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowMetrics {
    /// minADE at 1..5 s, per-horizon minimum over modes (m).
    pub min_ade: [f64; 5],
    /// minFDE at 1..5 s, per-horizon minimum over modes (m).
    pub min_fde: [f64; 5],
    /// ADE at 1..5 s of `best_mode` (the paper's minADE, m).
    pub best_mode_ade: [f64; 5],
    /// L2 error at the end of 1..5 s of `best_mode` (the paper's minFDE, m).
    pub best_mode_fde: [f64; 5],
    /// L2 error of the most probable mode at the end of 1..5 s (m).
    pub top1_error: [f64; 5],
    /// Mode with the least summed L2 error over the 25 steps (the first of equals).
    pub best_mode: usize,
    /// Most probable mode (the first of equals).
    pub top1_mode: usize,
}

/// Metrics of one window from its modes' positions `modes[c][step] = (x, y)` (25 steps), their
/// probabilities, and the true future positions `truth[step] = (x, y)`, all in one frame (m).
///
/// ```
/// use rhp_train::metrics::window_metrics;
/// // One mode 1 m to the left of the truth at every step.
/// let truth: Vec<[f64; 2]> = (1..=25).map(|s| [s as f64, 0.0]).collect();
/// let mode: Vec<[f64; 2]> = truth.iter().map(|p| [p[0], 1.0]).collect();
/// let m = window_metrics(&[mode], &[1.0], &truth);
/// assert_eq!(m.min_ade, [1.0; 5]);
/// assert_eq!(m.best_mode_fde, [1.0; 5]);
/// assert_eq!(m.top1_error, [1.0; 5]);
/// ```
pub fn window_metrics(modes: &[Vec<[f64; 2]>], probs: &[f64], truth: &[[f64; 2]]) -> WindowMetrics {
    debug_assert_eq!(modes.len(), probs.len());
    debug_assert!(truth.len() >= FUTURE_STEPS);
    // errors[c][s]: the L2 error of mode c at step s.
    let errors: Vec<Vec<f64>> = modes
        .iter()
        .map(|m| {
            m.iter()
                .zip(truth)
                .map(|(p, u)| (p[0] - u[0]).hypot(p[1] - u[1]))
                .collect()
        })
        .collect();
    let top1_mode = probs
        .iter()
        .enumerate()
        .fold(0, |best, (c, p)| if *p > probs[best] { c } else { best });
    let mut min_ade = [f64::INFINITY; 5];
    let mut min_fde = [f64::INFINITY; 5];
    // ade[c][h]: the ADE of mode c over the steps of horizon h.
    let ade: Vec<[f64; 5]> = errors
        .iter()
        .map(|e| {
            let mut out = [0.0; 5];
            let mut sum = 0.0;
            for (s, v) in e.iter().take(FUTURE_STEPS).enumerate() {
                sum += v;
                if let Some(h) = HORIZONS_S.iter().position(|t| t * STEPS_PER_S == s + 1) {
                    out[h] = sum / (s + 1) as f64;
                }
            }
            out
        })
        .collect();
    let end = |c: usize, h: usize| errors[c][HORIZONS_S[h] * STEPS_PER_S - 1];
    for (c, a) in ade.iter().enumerate() {
        for h in 0..HORIZONS_S.len() {
            min_ade[h] = min_ade[h].min(a[h]);
            min_fde[h] = min_fde[h].min(end(c, h));
        }
    }
    // The least summed error over 25 steps is the least ADE over 5 s (the same step count).
    let best_mode = ade
        .iter()
        .enumerate()
        .fold(0, |best, (c, a)| if a[4] < ade[best][4] { c } else { best });
    WindowMetrics {
        min_ade,
        min_fde,
        best_mode_ade: ade[best_mode],
        best_mode_fde: std::array::from_fn(|h| end(best_mode, h)),
        top1_error: std::array::from_fn(|h| end(top1_mode, h)),
        best_mode,
        top1_mode,
    }
}

/// The groups a window belongs to in the summary (besides `all`): its collision groups
/// (nested: a 5 s collision is also a 10 s one; `non_collision` is the rest) and, for labelled
/// datasets, its scenario label.
pub fn groups(collision_in_5s: bool, collision_in_10s: bool, scenario: &str) -> Vec<String> {
    let mut out = vec!["all".to_string()];
    if collision_in_5s {
        out.push("collision_in_5s".into());
    }
    if collision_in_10s {
        out.push("collision_in_10s".into());
    } else {
        out.push("non_collision".into());
    }
    if scenario != "unlabelled" {
        out.push(scenario.to_string());
    }
    out
}

/// The two conventions of minADE / minFDE (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Convention {
    /// The paper's Table I (the authors' evaluation): one mode per window, chosen on the
    /// summed displacement over 5 s.
    Paper,
    /// A separate minimum over modes at each horizon.
    PerHorizonMin,
}

impl Convention {
    /// Both, the paper's first.
    pub const ALL: [Convention; 2] = [Convention::Paper, Convention::PerHorizonMin];

    /// The name in `summary.parquet`'s `convention` column.
    pub fn name(self) -> &'static str {
        match self {
            Convention::Paper => "paper",
            Convention::PerHorizonMin => "per_horizon_min",
        }
    }

    /// The convention of a `convention` column value.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// Running sums of one (method, dataset, group) cell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cell {
    /// Windows added.
    pub windows: u64,
    sum_min_ade: [f64; 5],
    sum_min_fde: [f64; 5],
    sum_best_ade: [f64; 5],
    sum_best_fde: [f64; 5],
    sum_sq_top1: [f64; 5],
    sum_sq_best: [f64; 5],
}

impl Cell {
    fn add(&mut self, m: &WindowMetrics) {
        self.windows += 1;
        for h in 0..5 {
            self.sum_min_ade[h] += m.min_ade[h];
            self.sum_min_fde[h] += m.min_fde[h];
            self.sum_best_ade[h] += m.best_mode_ade[h];
            self.sum_best_fde[h] += m.best_mode_fde[h];
            self.sum_sq_top1[h] += m.top1_error[h] * m.top1_error[h];
            self.sum_sq_best[h] += m.best_mode_fde[h] * m.best_mode_fde[h];
        }
    }

    /// Mean minADE at horizon index `h` (0 = 1 s) in `convention`.
    pub fn min_ade(&self, h: usize, convention: Convention) -> f64 {
        let sum = match convention {
            Convention::Paper => self.sum_best_ade[h],
            Convention::PerHorizonMin => self.sum_min_ade[h],
        };
        sum / self.windows as f64
    }

    /// Mean minFDE at horizon index `h` in `convention`.
    pub fn min_fde(&self, h: usize, convention: Convention) -> f64 {
        let sum = match convention {
            Convention::Paper => self.sum_best_fde[h],
            Convention::PerHorizonMin => self.sum_min_fde[h],
        };
        sum / self.windows as f64
    }

    /// RMSE of the most probable mode at horizon index `h` (the paper's RMSE).
    pub fn rmse(&self, h: usize) -> f64 {
        (self.sum_sq_top1[h] / self.windows as f64).sqrt()
    }

    /// RMSE at horizon index `h` of the mode chosen on the 5 s displacement (the authors'
    /// `rmse_real`).
    pub fn rmse_best_mode(&self, h: usize) -> f64 {
        (self.sum_sq_best[h] / self.windows as f64).sqrt()
    }
}

/// The summary: a [`Cell`] per (method, dataset, group); `dataset = "all"` pools the datasets.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// Cells by (method, dataset, group).
    pub cells: BTreeMap<(String, String, String), Cell>,
}

impl Summary {
    /// Adds one window's metrics under every group it belongs to, for its dataset and `all`.
    pub fn add(&mut self, method: &str, dataset: &str, groups: &[String], m: &WindowMetrics) {
        for ds in [dataset, "all"] {
            for g in groups {
                self.cells
                    .entry((method.to_string(), ds.to_string(), g.clone()))
                    .or_default()
                    .add(m);
            }
        }
    }

    /// The cell of (method, dataset, group), if any window fell in it.
    pub fn get(&self, method: &str, dataset: &str, group: &str) -> Option<&Cell> {
        self.cells
            .get(&(method.to_string(), dataset.to_string(), group.to_string()))
    }

    /// Datasets present (without `all`), sorted.
    pub fn datasets(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .cells
            .keys()
            .map(|k| k.1.clone())
            .filter(|d| d != "all")
            .collect();
        v.sort();
        v.dedup();
        v
    }
}

/// minADE over the full 5 s and minFDE at 5 s of a prediction (mean over samples, metres).
pub fn min_ade_fde(pred: &Prediction, ego_future: &Tensor<3>) -> (f64, f64) {
    min_ade_fde_of(&pred.mu, ego_future)
}

/// minADE over 5 s and minFDE at 5 s of position means `mu` [B, c, 25, 2] (m, agent frame)
/// against the ego future [B, 25, >= 2] (mean over samples, metres).
pub fn min_ade_fde_of(mu: &Tensor<4>, ego_future: &Tensor<3>) -> (f64, f64) {
    let [b, c, t, _] = mu.dims();
    let u = ego_future.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(1);
    let err = (mu.clone() - u)
        .square()
        .sum_dim(3)
        .sqrt()
        .reshape([b, c, t]);
    let ade = err.clone().mean_dim(2).reshape([b, c]).min_dim(1).mean();
    let fde = err.narrow(2, t - 1, 1).reshape([b, c]).min_dim(1).mean();
    let v = |x: Tensor<1>| x.into_scalar::<f32>() as f64;
    (v(ade), v(fde))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(speed: f64, lateral: f64) -> Vec<[f64; 2]> {
        (1..=FUTURE_STEPS)
            .map(|s| [speed * 0.2 * s as f64, lateral])
            .collect()
    }

    #[test]
    fn hand_computed_two_modes() {
        // Truth: 20 m/s straight ahead. Mode 0 (p 0.7): 1 m lateral offset at every step.
        // Mode 1 (p 0.3): 22 m/s, so its error grows 0.4 m per step.
        let truth = line(20.0, 0.0);
        let m0 = line(20.0, 1.0);
        let m1 = line(22.0, 0.0);
        let m = window_metrics(&[m0, m1], &[0.7, 0.3], &truth);
        for h in 0..5 {
            let k = 5 * (h + 1);
            // Mode 1: error at step s is 0.4 s m; mean over 1..k is 0.4 (k + 1) / 2.
            let ade1 = 0.4 * (k as f64 + 1.0) / 2.0;
            let fde1 = 0.4 * k as f64;
            assert!((m.min_ade[h] - ade1.min(1.0)).abs() < 1e-12, "h {h}");
            assert!((m.min_fde[h] - fde1.min(1.0)).abs() < 1e-12, "h {h}");
            assert!((m.top1_error[h] - 1.0).abs() < 1e-12);
        }
        assert_eq!(m.top1_mode, 0);
        // ADE over 5 s: mode 0 has 1.0, mode 1 has 0.4 * 13 = 5.2.
        assert_eq!(m.best_mode, 0);
    }

    /// A window where the conventions differ: the mode best over 5 s is not the best at 1 s.
    #[test]
    fn conventions_differ_where_the_best_mode_changes_with_the_horizon() {
        let truth = line(20.0, 0.0);
        // Mode 0 (p 0.7): 1 m off at every step. Mode 1 (p 0.3): 2 - 0.08 s m off at step s,
        // so 1.92 m at 0.2 s down to 0 at 5 s: its 5 s ADE is 2 - 0.08 * 13 = 0.96 < 1.
        let m0 = line(20.0, 1.0);
        let m1: Vec<[f64; 2]> = truth
            .iter()
            .enumerate()
            .map(|(i, p)| [p[0], 2.0 - 0.08 * (i + 1) as f64])
            .collect();
        let m = window_metrics(&[m0, m1], &[0.7, 0.3], &truth);
        assert_eq!((m.best_mode, m.top1_mode), (1, 0));
        for h in 0..5 {
            let k = 5.0 * (h + 1) as f64;
            // Mode 1 over steps 1..k: mean offset 2 - 0.08 (k + 1) / 2; at step k: 2 - 0.08 k.
            let (ade1, fde1) = (2.0 - 0.04 * (k + 1.0), 2.0 - 0.08 * k);
            assert!((m.best_mode_ade[h] - ade1).abs() < 1e-12, "h {h}");
            assert!((m.best_mode_fde[h] - fde1).abs() < 1e-12, "h {h}");
            assert!((m.min_ade[h] - ade1.min(1.0)).abs() < 1e-12, "h {h}");
            assert!((m.min_fde[h] - fde1.min(1.0)).abs() < 1e-12, "h {h}");
            assert!((m.top1_error[h] - 1.0).abs() < 1e-12);
        }
        // 1 s: per-horizon minimum 1.0 / 1.0 (mode 0), the paper's 1.76 / 1.6 (mode 1).
        assert!(m.min_ade[0] < m.best_mode_ade[0] && m.min_fde[0] < m.best_mode_fde[0]);
        // minADE at 5 s is the same in both conventions.
        assert_eq!(m.min_ade[4], m.best_mode_ade[4]);
        let mut s = Summary::default();
        s.add("rhp", "highD", &groups(false, false, "unlabelled"), &m);
        let cell = s.get("rhp", "highD", "all").unwrap();
        assert!((cell.min_fde(0, Convention::Paper) - 1.6).abs() < 1e-12);
        assert!((cell.min_fde(0, Convention::PerHorizonMin) - 1.0).abs() < 1e-12);
        assert!((cell.rmse_best_mode(0) - 1.6).abs() < 1e-12);
        assert!((cell.rmse(0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn convention_names_round_trip() {
        for c in Convention::ALL {
            assert_eq!(Convention::parse(c.name()), Some(c));
        }
        assert_eq!(Convention::parse("min"), None);
    }

    #[test]
    fn exact_prediction_has_zero_error() {
        let truth = line(30.0, -2.0);
        let m = window_metrics(std::slice::from_ref(&truth), &[1.0], &truth);
        assert_eq!(m.min_ade, [0.0; 5]);
        assert_eq!(m.min_fde, [0.0; 5]);
    }

    #[test]
    fn summary_pools_groups_and_rmse() {
        let mut s = Summary::default();
        let mk = |e: f64| WindowMetrics {
            min_ade: [e; 5],
            min_fde: [e; 5],
            best_mode_ade: [e + 1.0; 5],
            best_mode_fde: [e + 2.0; 5],
            top1_error: [e; 5],
            best_mode: 0,
            top1_mode: 0,
        };
        s.add("cv", "highD", &groups(true, true, "unlabelled"), &mk(3.0));
        s.add("cv", "highD", &groups(false, false, "unlabelled"), &mk(4.0));
        s.add("cv", "SHRP2", &groups(false, true, "crash"), &mk(1.0));
        let all = s.get("cv", "highD", "all").unwrap();
        assert_eq!(all.windows, 2);
        assert!((all.min_ade(4, Convention::PerHorizonMin) - 3.5).abs() < 1e-12);
        assert!((all.min_ade(4, Convention::Paper) - 4.5).abs() < 1e-12);
        assert!((all.min_fde(2, Convention::PerHorizonMin) - 3.5).abs() < 1e-12);
        assert!((all.min_fde(2, Convention::Paper) - 5.5).abs() < 1e-12);
        assert!((all.rmse(4) - (12.5f64).sqrt()).abs() < 1e-12);
        assert!((all.rmse_best_mode(4) - (30.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.get("cv", "highD", "collision_in_5s").unwrap().windows, 1);
        assert_eq!(s.get("cv", "highD", "non_collision").unwrap().windows, 1);
        assert_eq!(s.get("cv", "all", "all").unwrap().windows, 3);
        assert_eq!(s.get("cv", "SHRP2", "crash").unwrap().windows, 1);
        assert!(s.get("cv", "SHRP2", "non_collision").is_none());
        assert_eq!(s.datasets(), vec!["SHRP2".to_string(), "highD".to_string()]);
    }
}
