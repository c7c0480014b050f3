//! The risk potential field of METHOD.md, in one place: the subjective field, the objective
//! field with its closest-approach time and distance, the four directional components per field,
//! the parameters with their documented defaults, and batch forms. The per-step risk, the
//! collision labels and the model's learnable field (its reference test) all call this module.
//!
//! For an ego `i` and another vehicle `j` at one step, with `d = p_i - p_j` and `w = v_i - v_j`:
//! - subjective: `r_s = exp(-|dx/gx|^bx - |dy/gy|^by)`, `dx`, `dy` along / across i's heading;
//! - objective: `t_m = -(d.w)/|w|^2`, `d_m = |d x w| / |w|`,
//!   `r_o = exp(-(d_m/d*)^bp) * exp(-(t_m/t*)^bt)`, and `r_o = 0` when `t_m < 0` or `|w|^2 < 1e-6`.
//!
//! ```
//! use rhp_features::risk::{AgentState, pair_risk};
//! use rhp_schemas::risk::RiskParams;
//! let params = RiskParams::default();
//! // j 20 m straight ahead of i, i closing at 5 m/s: closest approach in 4 s at 0 m.
//! let i = AgentState { x: 0.0, y: 0.0, vx: 30.0, vy: 0.0, heading: 0.0, width: 2.0 };
//! let j = AgentState { x: 20.0, y: 0.0, vx: 25.0, vy: 0.0, heading: 0.0, width: 2.0 };
//! let r = pair_risk(&i, &j, &params);
//! assert!((r.tca_s.unwrap() - 4.0).abs() < 1e-12);
//! assert!(r.dca_m.unwrap().abs() < 1e-12);
//! assert!((r.objective - (-(4.0f64 / 7.5).powi(2)).exp()).abs() < 1e-12);
//! assert_eq!(r.objective_components().front, r.objective);
//! ```
use crate::{Error, Result};
use rayon::prelude::*;
use rhp_schemas::geometry::AgentFrame;
use rhp_schemas::risk::{FieldParams, MIN_REL_SPEED_SQ, RiskParams};

/// What the field needs of one vehicle at one step (road frame, SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentState {
    /// Position x (m).
    pub x: f64,
    /// Position y (m).
    pub y: f64,
    /// Velocity x (m/s).
    pub vx: f64,
    /// Velocity y (m/s).
    pub vy: f64,
    /// Heading from +x (rad): i's longitudinal axis.
    pub heading: f64,
    /// Vehicle width (m).
    pub width: f64,
}

impl AgentState {
    /// Speed (m/s).
    pub fn speed(&self) -> f64 {
        self.vx.hypot(self.vy)
    }
}

/// Time and distance of closest approach under constant relative velocity, from the relative
/// position `d = p_i - p_j` (m) and velocity `w = v_i - v_j` (m/s): `(t_m, d_m)` in (s, m);
/// `None` when there is no relative motion (`|w|^2 < 1e-6`). `t_m > 0` when approaching.
pub fn closest_approach(d: [f64; 2], w: [f64; 2]) -> Option<(f64, f64)> {
    let w2 = w[0] * w[0] + w[1] * w[1];
    if w2 < MIN_REL_SPEED_SQ {
        return None;
    }
    let t_m = -(d[0] * w[0] + d[1] * w[1]) / w2;
    let d_m = (d[0] * w[1] - d[1] * w[0]).abs() / w2.sqrt();
    Some((t_m, d_m))
}

// |a|^b with fast paths for the common integer exponent 2.
fn pow_abs(a: f64, b: f64) -> f64 {
    let a = a.abs();
    if b == 2.0 { a * a } else { a.powf(b) }
}

/// Subjective risk from the offset `(dx, dy)` (m) of `d = p_i - p_j` along and across i's heading.
pub fn subjective(dx: f64, dy: f64, p: &FieldParams) -> f64 {
    (-pow_abs(dx / p.gx, p.bx) - pow_abs(dy / p.gy, p.by)).exp()
}

/// The natural log of the objective risk for a closest approach `(t_m, d_m)` with `t_m >= 0`:
/// `-(d_m/d*)^bp - (t_m/t*)^bt` (finite where the risk itself underflows to 0).
pub fn objective_log(t_m: f64, d_m: f64, p: &FieldParams) -> f64 {
    -pow_abs(d_m / p.d_star, p.bp) - pow_abs(t_m / p.t_star, p.bt)
}

/// Objective risk for a closest approach (`None`: no relative motion): 0 when diverging
/// (`t_m < 0`) or without relative motion.
pub fn objective(approach: Option<(f64, f64)>, p: &FieldParams) -> f64 {
    match approach {
        Some((t_m, d_m)) if t_m >= 0.0 => objective_log(t_m, d_m, p).exp(),
        _ => 0.0,
    }
}

/// Four non-negative directional components of a risk.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Components {
    /// Along i's heading, ahead.
    pub front: f64,
    /// Along i's heading, behind.
    pub rear: f64,
    /// Across i's heading, to its left.
    pub left: f64,
    /// Across i's heading, to its right.
    pub right: f64,
}

impl Components {
    /// The components of a risk `r` pointing along the unit vector `(ux, uy)` from i towards j in
    /// i's frame (x ahead, y left): the positive and negative parts of its two projections.
    pub fn of(r: f64, ux: f64, uy: f64) -> Self {
        Components {
            front: r * ux.max(0.0),
            rear: r * (-ux).max(0.0),
            left: r * uy.max(0.0),
            right: r * (-uy).max(0.0),
        }
    }

    fn add(&mut self, o: &Components) {
        self.front += o.front;
        self.rear += o.rear;
        self.left += o.left;
        self.right += o.right;
    }
}

/// The risk j causes i at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairRisk {
    /// Subjective risk r_s.
    pub subjective: f64,
    /// Objective risk r_o.
    pub objective: f64,
    /// log r_o when approaching (`t_m >= 0`), else `None`.
    pub objective_log: Option<f64>,
    /// Time of closest approach t_m (s); `None` without relative motion.
    pub tca_s: Option<f64>,
    /// Distance at closest approach d_m (m); `None` without relative motion.
    pub dca_m: Option<f64>,
    /// d* of the pair (m).
    pub d_star: f64,
    /// Unit vector from i towards j in i's frame (x ahead, y left); `(0, 0)` when they coincide.
    pub direction: [f64; 2],
}

impl PairRisk {
    /// Directional components of the subjective risk.
    pub fn subjective_components(&self) -> Components {
        Components::of(self.subjective, self.direction[0], self.direction[1])
    }

    /// Directional components of the objective risk.
    pub fn objective_components(&self) -> Components {
        Components::of(self.objective, self.direction[0], self.direction[1])
    }

    /// Whether j is on a collision course with i: `0 <= t_m` and `d_m <= d*`.
    pub fn collision_course(&self) -> bool {
        matches!((self.tca_s, self.dca_m), (Some(t), Some(d)) if t >= 0.0 && d <= self.d_star)
    }
}

/// The risk vehicle `j` causes vehicle `i` (the ego) at one step.
pub fn pair_risk(i: &AgentState, j: &AgentState, params: &RiskParams) -> PairRisk {
    let p = params.resolve(i.speed(), i.width, j.width);
    pair_risk_with(i, j, &p)
}

/// [`pair_risk`] with already resolved field parameters.
pub fn pair_risk_with(i: &AgentState, j: &AgentState, p: &FieldParams) -> PairRisk {
    let d = [i.x - j.x, i.y - j.y];
    let w = [i.vx - j.vx, i.vy - j.vy];
    // d in i's frame
    let (dx, dy) = AgentFrame::heading(i.heading).vector(d[0], d[1]);
    let approach = closest_approach(d, w);
    let objective_log = match approach {
        Some((t_m, d_m)) if t_m >= 0.0 => Some(objective_log(t_m, d_m, p)),
        _ => None,
    };
    let norm = dx.hypot(dy);
    let direction = if norm > 0.0 {
        [-dx / norm, -dy / norm]
    } else {
        [0.0, 0.0]
    };
    PairRisk {
        subjective: subjective(dx, dy, p),
        objective: objective_log.map_or(0.0, f64::exp),
        objective_log,
        tca_s: approach.map(|a| a.0),
        dca_m: approach.map(|a| a.1),
        d_star: p.d_star,
        direction,
    }
}

/// Batch form: the risk `others[k]` causes `egos[k]`, for many pairs at once (in parallel).
/// The two slices must have the same length.
pub fn pair_risk_batch(
    egos: &[AgentState],
    others: &[AgentState],
    params: &RiskParams,
) -> Result<Vec<PairRisk>> {
    if egos.len() != others.len() {
        return Err(Error::usage(format!(
            "pair_risk_batch: {} egos but {} others",
            egos.len(),
            others.len()
        )));
    }
    Ok(egos
        .par_iter()
        .zip(others.par_iter())
        .with_min_len(1024)
        .map(|(i, j)| pair_risk(i, j, params))
        .collect())
}

/// The risk one agent perceives at one step from a set of other vehicles: sums, components,
/// the most critical neighbour and the earliest collision course.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Perceived {
    /// Sum of r_s.
    pub subjective: f64,
    /// Directional components of the subjective risk.
    pub subjective_components: Components,
    /// Sum of r_o.
    pub objective: f64,
    /// Directional components of the objective risk.
    pub objective_components: Components,
    /// Index (into the slice given) of the most critical neighbour: the approaching one
    /// (`t_m >= 0`) with the highest log objective risk; ties go to the lower index.
    pub critical: Option<usize>,
    /// t_m (s) of the most critical neighbour.
    pub tca_s: Option<f64>,
    /// d_m (m) of the most critical neighbour.
    pub dca_m: Option<f64>,
    /// The smallest t_m (s) over neighbours on a collision course (`t_m >= 0`, `d_m <= d*`).
    pub collision_tca_s: Option<f64>,
    /// Number of other vehicles summed over.
    pub count: usize,
}

/// Accumulates [`Perceived`] over the pairs (i, j) one at a time.
#[derive(Debug, Clone, Default)]
pub struct PerceivedAcc {
    out: Perceived,
    best_log: f64,
}

impl PerceivedAcc {
    /// Adds the pair with neighbour index `k`.
    pub fn add(&mut self, k: usize, r: &PairRisk) {
        let o = &mut self.out;
        o.count += 1;
        o.subjective += r.subjective;
        o.objective += r.objective;
        o.subjective_components.add(&r.subjective_components());
        o.objective_components.add(&r.objective_components());
        if let Some(log) = r.objective_log
            && (o.critical.is_none() || log > self.best_log)
        {
            self.best_log = log;
            o.critical = Some(k);
            o.tca_s = r.tca_s;
            o.dca_m = r.dca_m;
        }
        if r.collision_course() {
            let t = r.tca_s.unwrap_or(f64::INFINITY);
            o.collision_tca_s = Some(o.collision_tca_s.map_or(t, |c| c.min(t)));
        }
    }

    /// The accumulated result.
    pub fn finish(self) -> Perceived {
        self.out
    }
}

/// The risk `i` perceives from every vehicle in `others` (which must not contain `i`).
pub fn perceived(i: &AgentState, others: &[AgentState], params: &RiskParams) -> Perceived {
    let mut acc = PerceivedAcc::default();
    for (k, j) in others.iter().enumerate() {
        acc.add(k, &pair_risk(i, j, params));
    }
    acc.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent(x: f64, y: f64, vx: f64, vy: f64) -> AgentState {
        AgentState {
            x,
            y,
            vx,
            vy,
            heading: vy.atan2(vx),
            width: 2.0,
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn defaults_are_in_range_and_match_method_md() {
        let p = RiskParams::default();
        p.validate().unwrap();
        // gx(30) = 5.1053e-4*27000 - 3.7051e-2*900 + 1.0621*30 + 1.2925, by hand.
        let gx30 = 13.78431 - 33.3459 + 31.863 + 1.2925;
        assert!(close(p.gx(30.0), gx30, 1e-12));
        let bx30 = 0.599778 - 1.33506 + 0.290019 + 3.2589;
        assert!(close(p.bx(30.0), bx30, 1e-12));
        // The speed is clamped above the validated range.
        assert_eq!(p.gx(500.0), p.gx(70.0));
    }

    #[test]
    fn head_on_approach_in_closed_form() {
        // i at the origin heading +x at 20 m/s; j 100 m ahead, 1.5 m to the left, coming at
        // 20 m/s the other way: w = (40, 0), d = (-100, -1.5) -> t_m = 100/40, d_m = 1.5.
        let params = RiskParams::default();
        let i = agent(0.0, 0.0, 20.0, 0.0);
        let mut j = agent(100.0, 1.5, -20.0, 0.0);
        j.heading = std::f64::consts::PI;
        let r = pair_risk(&i, &j, &params);
        assert!(close(r.tca_s.unwrap(), 2.5, 1e-12));
        assert!(close(r.dca_m.unwrap(), 1.5, 1e-12));
        let d_star = 2.0; // (2 + 2) / 2
        let expect = (-(1.5f64 / d_star).powf(10.0)).exp() * (-(2.5f64 / 7.5).powi(2)).exp();
        assert!(
            close(r.objective, expect, 1e-12),
            "{} vs {expect}",
            r.objective
        );
        // general closed form for an oblique approach
        let (t, dm) = closest_approach([3.0, 4.0], [-1.0, -2.0]).unwrap();
        assert!(close(t, 11.0 / 5.0, 1e-12));
        assert!(close(dm, 2.0 / 5f64.sqrt(), 1e-12));
        assert!(r.collision_course());
    }

    #[test]
    fn side_by_side_at_equal_speed() {
        let params = RiskParams::default();
        let i = agent(0.0, 0.0, 30.0, 0.0);
        let j = agent(0.0, 3.5, 30.0, 0.0);
        let r = pair_risk(&i, &j, &params);
        assert_eq!(r.objective, 0.0);
        assert_eq!(r.tca_s, None);
        let expect = (-(3.5f64 / 1.4310).powf(4.9956)).exp();
        assert!(close(r.subjective, expect, 1e-12));
        let c = r.subjective_components();
        assert!(close(c.left, expect, 1e-12));
        assert_eq!((c.front, c.rear, c.right), (0.0, 0.0, 0.0));
    }

    #[test]
    fn receding_and_zero_relative_velocity_have_no_objective_risk() {
        let params = RiskParams::default();
        // j ahead and faster: diverging.
        let r = pair_risk(
            &agent(0.0, 0.0, 25.0, 0.0),
            &agent(10.0, 0.0, 30.0, 0.0),
            &params,
        );
        assert!(r.tca_s.unwrap() < 0.0);
        assert_eq!(r.objective, 0.0);
        assert_eq!(r.objective_log, None);
        assert!(!r.collision_course());
        // no relative motion, and a relative speed just under the threshold
        let r = pair_risk(
            &agent(0.0, 0.0, 25.0, 0.0),
            &agent(10.0, 0.0, 25.0, 0.0),
            &params,
        );
        assert_eq!((r.objective, r.tca_s, r.dca_m), (0.0, None, None));
        let r = pair_risk(
            &agent(0.0, 0.0, 25.0, 0.0),
            &agent(10.0, 0.0, 24.9995, 0.0),
            &params,
        );
        assert_eq!(r.objective, 0.0);
        // subjective still there: dx = -10 with gx(25), bx(25)
        let v = 25.0;
        let expect = (-(10.0 / params.gx(v)).powf(params.bx(v))).exp();
        assert!(close(r.subjective, expect, 1e-12));
    }

    #[test]
    fn straight_ahead_is_front_and_left_is_left_in_the_ego_frame() {
        let params = RiskParams::default();
        // Rotated scene: i heading 30 degrees; j 15 m ahead along that heading, slower.
        let h = 30f64.to_radians();
        let (s, c) = h.sin_cos();
        let i = AgentState {
            x: 5.0,
            y: -2.0,
            vx: 30.0 * c,
            vy: 30.0 * s,
            heading: h,
            width: 1.8,
        };
        let j = AgentState {
            x: 5.0 + 15.0 * c,
            y: -2.0 + 15.0 * s,
            vx: 20.0 * c,
            vy: 20.0 * s,
            heading: h,
            width: 2.2,
        };
        let r = pair_risk(&i, &j, &params);
        assert!(r.objective > 0.0 && r.subjective > 0.0);
        assert!(close(r.tca_s.unwrap(), 1.5, 1e-12));
        let (cs, co) = (r.subjective_components(), r.objective_components());
        assert!(close(cs.front, r.subjective, 1e-12) && close(co.front, r.objective, 1e-12));
        assert!(cs.rear.abs() + cs.left.abs() + cs.right.abs() < 1e-12 * r.subjective);
        assert!(co.rear.abs() + co.left.abs() + co.right.abs() < 1e-12 * r.objective);
        // j 2 m to the left of i, closing sideways
        let k = AgentState {
            x: i.x - 2.0 * s,
            y: i.y + 2.0 * c,
            vx: i.vx + 1.0 * s,
            vy: i.vy - 1.0 * c,
            heading: h,
            width: 2.2,
        };
        let r = pair_risk(&i, &k, &params);
        let co = r.objective_components();
        assert!(close(r.tca_s.unwrap(), 2.0, 1e-12) && r.dca_m.unwrap() < 1e-9);
        assert!(close(co.left, r.objective, 1e-12) && r.objective > 0.0);
        assert!(co.front.abs() + co.rear.abs() + co.right.abs() < 1e-12);
    }

    #[test]
    fn symmetric_under_swap_where_the_field_is() {
        let params = RiskParams::default();
        let mut state = 12345u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            let i = AgentState {
                x: rnd() * 40.0 - 20.0,
                y: rnd() * 8.0 - 4.0,
                vx: 20.0 + rnd() * 15.0,
                vy: rnd() - 0.5,
                heading: 0.0,
                width: 1.5 + rnd(),
            };
            let mut j = AgentState {
                x: rnd() * 40.0 - 20.0,
                y: rnd() * 8.0 - 4.0,
                vx: 20.0 + rnd() * 15.0,
                vy: rnd() - 0.5,
                heading: 0.0,
                width: 1.5 + rnd(),
            };
            let (a, b) = (pair_risk(&i, &j, &params), pair_risk(&j, &i, &params));
            // The objective field depends on the pair only.
            assert!(close(a.objective, b.objective, 1e-12));
            assert_eq!(a.tca_s.is_some(), b.tca_s.is_some());
            // The subjective field is symmetric when both share speed and heading.
            j.vx = i.vx;
            j.vy = i.vy;
            let (a, b) = (pair_risk(&i, &j, &params), pair_risk(&j, &i, &params));
            assert!(close(a.subjective, b.subjective, 1e-12));
            // and the components mirror: i's front is j's rear
            let (ca, cb) = (a.subjective_components(), b.subjective_components());
            assert!(close(ca.front, cb.rear, 1e-12) && close(ca.left, cb.right, 1e-12));
        }
    }

    #[test]
    fn perceived_sums_and_picks_the_critical_one() {
        let params = RiskParams::default();
        let i = agent(0.0, 0.0, 30.0, 0.0);
        let others = [
            agent(30.0, 0.0, 35.0, 0.0),  // ahead, receding
            agent(40.0, 0.3, 25.0, 0.0),  // ahead, closing at 5 m/s: t_m 8, d_m 0.3
            agent(-20.0, 0.0, 40.0, 0.0), // behind, closing at 10 m/s: t_m 2, d_m 0
            agent(0.0, 3.5, 30.0, 0.0),   // alongside
        ];
        let p = perceived(&i, &others, &params);
        let singles: Vec<PairRisk> = others.iter().map(|j| pair_risk(&i, j, &params)).collect();
        assert_eq!(p.count, 4);
        assert!(close(
            p.subjective,
            singles.iter().map(|r| r.subjective).sum(),
            1e-12
        ));
        assert!(close(
            p.objective,
            singles.iter().map(|r| r.objective).sum(),
            1e-12
        ));
        assert_eq!(p.critical, Some(2));
        assert!(close(p.tca_s.unwrap(), 2.0, 1e-12));
        assert_eq!(p.collision_tca_s, Some(2.0));
        // rear gets the vehicle behind only
        assert!(close(
            p.objective_components.rear,
            singles[2].objective,
            1e-12
        ));
        let batch = pair_risk_batch(&[i; 4], &others, &params).unwrap();
        assert_eq!(batch, singles);
        assert!(pair_risk_batch(&[i; 3], &others, &params).is_err());
        assert_eq!(perceived(&i, &[], &params), Perceived::default());
    }

    #[test]
    fn out_of_range_parameters_are_refused() {
        let ok = RiskParams::default();
        for (p, what) in [
            (
                RiskParams {
                    gy_m: 0.0,
                    ..ok.clone()
                },
                "gy_m",
            ),
            (
                RiskParams {
                    by: 1.9,
                    ..ok.clone()
                },
                "`by`",
            ),
            (
                RiskParams {
                    bt: 1.0,
                    ..ok.clone()
                },
                "`bt`",
            ),
            (
                RiskParams {
                    t_star_s: -1.0,
                    ..ok.clone()
                },
                "t_star_s",
            ),
            (
                RiskParams {
                    bx_poly: [1.9, 0.0, 0.0, 0.0],
                    ..ok.clone()
                },
                "bx_poly",
            ),
            // dips below zero inside the range only (min at v = 10): 100 - 20 v + v^2 - 1
            (
                RiskParams {
                    gx_poly: [99.0, -20.0, 1.0, 0.0],
                    ..ok.clone()
                },
                "gx_poly",
            ),
            (
                RiskParams {
                    bp: f64::NAN,
                    ..ok.clone()
                },
                "finite",
            ),
        ] {
            let err = p.validate().unwrap_err().to_string();
            assert!(err.contains(what), "{err}");
        }
        RiskParams {
            gx_poly: [101.0, -20.0, 1.0, 0.0],
            ..ok
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn loads_json_and_toml_with_defaults_for_missing_fields() {
        let dir = tempfile::tempdir().unwrap();
        let j = dir.path().join("p.json");
        std::fs::write(&j, r#"{"t_star_s": 5.0}"#).unwrap();
        let p = RiskParams::load(&j).unwrap();
        assert_eq!(p.t_star_s, 5.0);
        assert_eq!(p.bp, 10.0);
        let t = dir.path().join("p.toml");
        std::fs::write(&t, "bp = 4.0\ngx_poly = [2.0, 0.0, 0.0, 0.0]\n").unwrap();
        let p = RiskParams::load(&t).unwrap();
        assert_eq!((p.bp, p.gx(20.0)), (4.0, 2.0));
        std::fs::write(&t, "bp = 1.5\n").unwrap();
        let err = RiskParams::load(&t).unwrap_err().to_string();
        assert!(
            err.contains("p.toml") && err.contains("`bp` is 1.5"),
            "{err}"
        );
        std::fs::write(&j, r#"{"gamma": 1.0}"#).unwrap();
        assert!(
            RiskParams::load(&j)
                .unwrap_err()
                .to_string()
                .contains("unknown field")
        );
    }
}
