//! Displacement metrics of one window (METHOD.md, Metrics) and their aggregation into the
//! summary's groups. Pure functions over host values, in f64.
use crate::eval::schema::HORIZONS_S;
use crate::model::FUTURE;
use std::collections::BTreeMap;

/// Future steps per second (5 Hz): horizon t ends at step `5 t`.
pub const STEPS_PER_S: usize = 5;

/// The metrics of one window.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowMetrics {
    /// minADE at 1..5 s (m).
    pub min_ade: [f64; 5],
    /// minFDE at 1..5 s (m).
    pub min_fde: [f64; 5],
    /// L2 error of the most probable mode at the end of 1..5 s (m).
    pub top1_error: [f64; 5],
    /// Mode with the lowest ADE over the whole 5 s.
    pub best_mode: usize,
    /// Most probable mode (the first of equals).
    pub top1_mode: usize,
}

/// Metrics of one window from its modes' positions `modes[c][step] = (x, y)` (25 steps), their
/// probabilities, and the true future positions `truth[step] = (x, y)`, all in one frame (m).
///
/// ```
/// use rhp_train::eval::metrics::window_metrics;
/// // One mode 1 m to the left of the truth at every step.
/// let truth: Vec<[f64; 2]> = (1..=25).map(|s| [s as f64, 0.0]).collect();
/// let mode: Vec<[f64; 2]> = truth.iter().map(|p| [p[0], 1.0]).collect();
/// let m = window_metrics(&[mode], &[1.0], &truth);
/// assert_eq!(m.min_ade, [1.0; 5]);
/// assert_eq!(m.top1_error, [1.0; 5]);
/// ```
pub fn window_metrics(modes: &[Vec<[f64; 2]>], probs: &[f64], truth: &[[f64; 2]]) -> WindowMetrics {
    debug_assert_eq!(modes.len(), probs.len());
    debug_assert!(truth.len() >= FUTURE);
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
    let mut top1_error = [0.0; 5];
    let mut best_mode = 0;
    let mut best_ade = f64::INFINITY;
    for (c, e) in errors.iter().enumerate() {
        let mut sum = 0.0;
        let mut h = 0;
        for (s, v) in e.iter().enumerate() {
            sum += v;
            if s + 1 == HORIZONS_S[h] * STEPS_PER_S {
                let ade = sum / (s + 1) as f64;
                min_ade[h] = min_ade[h].min(ade);
                min_fde[h] = min_fde[h].min(*v);
                if c == top1_mode {
                    top1_error[h] = *v;
                }
                if h == 4 && ade < best_ade {
                    best_ade = ade;
                    best_mode = c;
                }
                h += 1;
                if h == HORIZONS_S.len() {
                    break;
                }
            }
        }
    }
    WindowMetrics {
        min_ade,
        min_fde,
        top1_error,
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

/// Running sums of one (method, dataset, group) cell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cell {
    /// Windows added.
    pub windows: u64,
    sum_ade: [f64; 5],
    sum_fde: [f64; 5],
    sum_sq_top1: [f64; 5],
}

impl Cell {
    fn add(&mut self, m: &WindowMetrics) {
        self.windows += 1;
        for h in 0..5 {
            self.sum_ade[h] += m.min_ade[h];
            self.sum_fde[h] += m.min_fde[h];
            self.sum_sq_top1[h] += m.top1_error[h] * m.top1_error[h];
        }
    }

    /// Mean minADE at horizon index `h` (0 = 1 s).
    pub fn min_ade(&self, h: usize) -> f64 {
        self.sum_ade[h] / self.windows as f64
    }

    /// Mean minFDE at horizon index `h`.
    pub fn min_fde(&self, h: usize) -> f64 {
        self.sum_fde[h] / self.windows as f64
    }

    /// RMSE of the most probable mode at horizon index `h`.
    pub fn rmse(&self, h: usize) -> f64 {
        (self.sum_sq_top1[h] / self.windows as f64).sqrt()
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

#[cfg(test)]
mod tests {
    use super::*;

    fn line(speed: f64, lateral: f64) -> Vec<[f64; 2]> {
        (1..=FUTURE)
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
            top1_error: [e; 5],
            best_mode: 0,
            top1_mode: 0,
        };
        s.add("cv", "highD", &groups(true, true, "unlabelled"), &mk(3.0));
        s.add("cv", "highD", &groups(false, false, "unlabelled"), &mk(4.0));
        s.add("cv", "SHRP2", &groups(false, true, "crash"), &mk(1.0));
        let all = s.get("cv", "highD", "all").unwrap();
        assert_eq!(all.windows, 2);
        assert!((all.min_ade(4) - 3.5).abs() < 1e-12);
        assert!((all.rmse(4) - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.get("cv", "highD", "collision_in_5s").unwrap().windows, 1);
        assert_eq!(s.get("cv", "highD", "non_collision").unwrap().windows, 1);
        assert_eq!(s.get("cv", "all", "all").unwrap().windows, 3);
        assert_eq!(s.get("cv", "SHRP2", "crash").unwrap().windows, 1);
        assert!(s.get("cv", "SHRP2", "non_collision").is_none());
        assert_eq!(s.datasets(), vec!["SHRP2".to_string(), "highD".to_string()]);
    }
}
