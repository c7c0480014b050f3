//! The SHRP2-format event generator: urban scenes simulated at 10 Hz and written as a release
//! folder in the exact layout [`crate::shrp2::run`] reads (pandas fixed-format `.h5` stores, the
//! metadata CSV, `event_counts.csv`, `ekf_parameters.csv`).
//!
//! Each event lasts 20 to 30 s; the ego starts at (0, 0) heading +x. Scenes: a lead that brakes,
//! a cut-in from the left lane, a stopped queue ahead, a left turn across an oncoming vehicle at
//! an intersection, a vehicle crossing from the right; 0 to 2 background vehicles in the left
//! lane. Objects follow scripts; the ego drives by the intelligent driver model along its path,
//! reacting to the objects in its path as it perceived them a reaction time earlier, with
//! moments of inattention and a limited braking capability drawn per driver. The label follows
//! from what happens: `Crash` where the ego's box overlaps an object's, `NearCrash` where the
//! minimum time-to-collision falls under [`NEAR_CRASH_TTC_S`] or the ego brakes harder than
//! [`NEAR_CRASH_BRAKE_MPS2`], `SafeBaseline` otherwise. The `event` flag marks the critical
//! window: from 3 s before to 1 s after the impact, the minimum time-to-collision or the hardest
//! braking (never set for safe events). Only objects ahead of the ego (forward radar: within
//! 100 m and 60 degrees of its heading) get surrounding rows. Deterministic for a seed.
//!
//! With `--truth`, `ground_truth/agents.csv` (every written sample's centre state) and
//! `ground_truth/events.csv` (scene, label, minimum TTC, hardest braking, impact and window)
//! are written beside the release for round-trip tests.
use crate::shrp2::h5::{Data, write_frame};
use crate::{Error, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;
use std::path::Path;

/// Sample interval (s).
pub const DT: f64 = 0.1;
/// Minimum time-to-collision (s) under which an event is a near crash.
pub const NEAR_CRASH_TTC_S: f64 = 1.5;
/// Ego braking (m/s^2, 0.5 g) beyond which an event is a near crash.
pub const NEAR_CRASH_BRAKE_MPS2: f64 = 0.5 * 9.80665;
/// Lane width of the scenes (m).
pub const LANE_M: f64 = 3.5;

/// Options of `rhp-ingest synth shrp2`.
#[derive(Debug, Clone)]
pub struct SynthShrp2Options {
    /// Output release folder.
    pub out: std::path::PathBuf,
    /// Number of events.
    pub events: usize,
    /// Random seed (the output is a function of the seed and the number of events).
    pub seed: u64,
    /// Also write the simulator's ground truth under `OUT/ground_truth/`.
    pub truth: bool,
}

impl SynthShrp2Options {
    /// Forty events into `out`, seed 1, without the ground truth.
    pub fn new(out: impl Into<std::path::PathBuf>) -> Self {
        SynthShrp2Options {
            out: out.into(),
            events: 40,
            seed: 1,
            truth: false,
        }
    }
}

/// The kind of scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scene {
    /// Following a lead that brakes.
    LeadBrakes,
    /// A vehicle cuts in from the left lane.
    CutIn,
    /// A stopped queue ahead.
    StoppedQueue,
    /// The ego turns left across an oncoming vehicle.
    LeftTurn,
    /// A vehicle crosses from the right.
    Crossing,
}

impl Scene {
    /// Every scene.
    pub const ALL: [Scene; 5] = [
        Scene::LeadBrakes,
        Scene::CutIn,
        Scene::StoppedQueue,
        Scene::LeftTurn,
        Scene::Crossing,
    ];

    /// Name in the ground truth.
    pub fn as_str(self) -> &'static str {
        match self {
            Scene::LeadBrakes => "lead_brakes",
            Scene::CutIn => "cut_in",
            Scene::StoppedQueue => "stopped_queue",
            Scene::LeftTurn => "left_turn",
            Scene::Crossing => "crossing",
        }
    }
}

/// One sample of an agent (centre, road frame of the event).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sample {
    /// 0-based 10 Hz frame.
    pub frame: i64,
    /// Centre x (m).
    pub x: f64,
    /// Centre y (m).
    pub y: f64,
    /// Heading (rad from +x).
    pub heading: f64,
    /// Speed (m/s).
    pub speed: f64,
    /// Longitudinal acceleration (m/s^2).
    pub acc: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Acceleration along x (m/s^2).
    pub ax: f64,
    /// Acceleration along y (m/s^2).
    pub ay: f64,
}

impl Sample {
    /// Velocity along x (m/s).
    pub fn vx(&self) -> f64 {
        self.speed * self.heading.cos()
    }
    /// Velocity along y (m/s).
    pub fn vy(&self) -> f64 {
        self.speed * self.heading.sin()
    }
}

/// A surrounding object of an event.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Dataset-wide unique target id.
    pub target_id: i64,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// The samples the radar saw (ahead of the ego).
    pub samples: Vec<Sample>,
}

/// One simulated event.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Event id.
    pub event_id: i64,
    /// Scene kind.
    pub scene: Scene,
    /// Release category: `Crash`, `NearCrash` or `SafeBaseline`.
    pub category: &'static str,
    /// Raw timestamp of the first sample (ms).
    pub ts0: i64,
    /// Ego length, width (m).
    pub ego_size: (f64, f64),
    /// Ego samples, one per frame.
    pub ego: Vec<Sample>,
    /// Surrounding objects.
    pub objects: Vec<Object>,
    /// The event's principal other vehicle (index into `objects`).
    pub target: usize,
    /// Minimum time-to-collision (s; infinite when never closing on an object in its path).
    pub min_ttc: f64,
    /// Hardest ego braking (m/s^2, positive).
    pub max_brake: f64,
    /// Frame of the first box overlap.
    pub impact_frame: Option<i64>,
    /// The `event` window (first, last frame), for crashes and near crashes.
    pub window: Option<(i64, i64)>,
}

/// A path: straight along +x, or a left turn of radius `r` beginning at arc length `s1`.
#[derive(Debug, Clone, Copy)]
struct Path2 {
    x0: f64,
    y0: f64,
    h0: f64,
    turn: Option<(f64, f64)>,
}

impl Path2 {
    /// Position, heading and curvature at arc length `s`.
    fn at(&self, s: f64) -> (f64, f64, f64, f64) {
        let (local, h, k) = match self.turn {
            Some((s1, r)) if s > s1 => {
                let quarter = r * std::f64::consts::FRAC_PI_2;
                if s <= s1 + quarter {
                    let phi = (s - s1) / r;
                    ((s1 + r * phi.sin(), r * (1.0 - phi.cos())), phi, 1.0 / r)
                } else {
                    (
                        (s1 + r, r + (s - s1 - quarter)),
                        std::f64::consts::FRAC_PI_2,
                        0.0,
                    )
                }
            }
            _ => ((s, 0.0), 0.0, 0.0),
        };
        let (sn, cs) = self.h0.sin_cos();
        (
            self.x0 + cs * local.0 - sn * local.1,
            self.y0 + sn * local.0 + cs * local.1,
            self.h0 + h,
            k,
        )
    }
}

/// A scripted object: a straight path, a speed profile and an optional lane change.
#[derive(Debug, Clone)]
struct Script {
    path: Path2,
    length: f64,
    width: f64,
    /// Braking: from time `t` at `decel` down to `v_min`.
    brake: Option<(f64, f64, f64)>,
    /// Lateral move: from time `t` over `duration` by `offset` (m, to the left of the path).
    lane_change: Option<(f64, f64, f64)>,
    // State.
    s: f64,
    v: f64,
    a: f64,
    stopped: bool,
}

impl Script {
    fn lateral(&self, t: f64) -> (f64, f64, f64) {
        match self.lane_change {
            Some((t0, dur, off)) if t > t0 => {
                if t >= t0 + dur {
                    (off, 0.0, 0.0)
                } else {
                    let u = (t - t0) / dur;
                    let w = std::f64::consts::PI / dur;
                    let p = std::f64::consts::PI * u;
                    (
                        off * 0.5 * (1.0 - p.cos()),
                        off * 0.5 * w * p.sin(),
                        off * 0.5 * w * w * p.cos(),
                    )
                }
            }
            _ => (0.0, 0.0, 0.0),
        }
    }

    /// The object's sample at time `t` (centre).
    fn sample(&self, frame: i64, t: f64) -> Sample {
        let (x, y, h, _) = self.path.at(self.s);
        let (l, dl, ddl) = if self.stopped {
            (self.lateral(t).0, 0.0, 0.0)
        } else {
            self.lateral(t)
        };
        let (sn, cs) = h.sin_cos();
        let px = x - sn * l;
        let py = y + cs * l;
        let vx = cs * self.v - sn * dl;
        let vy = sn * self.v + cs * dl;
        let ax = cs * self.a - sn * ddl;
        let ay = sn * self.a + cs * ddl;
        let speed = vx.hypot(vy);
        let heading = if speed > 1e-6 {
            vy.atan2(vx)
        } else {
            h + dl.atan2(self.v.max(1e-9))
        };
        let acc = if speed > 1e-6 {
            (vx * ax + vy * ay) / speed
        } else {
            0.0
        };
        let yaw_rate = if speed > 1e-6 {
            (vx * ay - vy * ax) / (speed * speed)
        } else {
            0.0
        };
        Sample {
            frame,
            x: px,
            y: py,
            heading,
            speed,
            acc,
            yaw_rate,
            ax,
            ay,
        }
    }

    /// Advances the script from `t` to `t + DT`.
    fn step(&mut self, t: f64) {
        if self.stopped {
            return;
        }
        let mut a = 0.0;
        if let Some((tb, decel, v_min)) = self.brake
            && t >= tb
            && self.v > v_min
        {
            a = -decel;
        }
        let a = a.max(-self.v / DT);
        self.a = a;
        self.s += self.v * DT + 0.5 * a * DT * DT;
        self.v = (self.v + a * DT).max(0.0);
    }
}

/// Corners of a box centred at (x, y) with heading h.
fn corners(x: f64, y: f64, h: f64, length: f64, width: f64) -> [(f64, f64); 4] {
    let (s, c) = h.sin_cos();
    let (hl, hw) = (0.5 * length, 0.5 * width);
    [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)]
        .map(|(a, b)| (x + c * a - s * b, y + s * a + c * b))
}

/// Whether two oriented boxes overlap (separating-axis test).
pub fn boxes_overlap(a: (f64, f64, f64, f64, f64), b: (f64, f64, f64, f64, f64)) -> bool {
    let ca = corners(a.0, a.1, a.2, a.3, a.4);
    let cb = corners(b.0, b.1, b.2, b.3, b.4);
    for h in [a.2, b.2] {
        for axis in [(h.cos(), h.sin()), (-h.sin(), h.cos())] {
            let proj = |c: &[(f64, f64); 4]| {
                let v = c.map(|p| p.0 * axis.0 + p.1 * axis.1);
                (
                    v.iter().cloned().fold(f64::INFINITY, f64::min),
                    v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                )
            };
            let (a0, a1) = proj(&ca);
            let (b0, b1) = proj(&cb);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

/// The object nearest ahead on the ego's path: (gap bumper to bumper in m, speed along the path
/// in m/s), looking `horizon` m ahead.
fn in_path(
    path: &Path2,
    s_ego: f64,
    ego: (f64, f64),
    objects: &[(Sample, f64, f64)],
    horizon: f64,
) -> Option<(f64, f64)> {
    let mut best: Option<(f64, f64)> = None;
    let mut ds = 0.0;
    while ds <= horizon {
        let (px, py, ph, _) = path.at(s_ego + ds);
        for (o, length, width) in objects {
            let dx = o.x - px;
            let dy = o.y - py;
            let lateral = (-ph.sin() * dx + ph.cos() * dy).abs();
            let along = ph.cos() * dx + ph.sin() * dy;
            if along.abs() <= 0.5 && lateral < 0.5 * (ego.1 + width) + 0.3 {
                let gap = ds - 0.5 * ego.0 - 0.5 * length;
                let v_along = o.vx() * ph.cos() + o.vy() * ph.sin();
                if best.is_none_or(|(g, _)| gap < g) {
                    best = Some((gap, v_along));
                }
            }
        }
        if best.is_some() {
            return best;
        }
        ds += 0.5;
    }
    best
}

/// Simulates event number `index` of a run with `seed`.
pub fn simulate(seed: u64, index: usize) -> Event {
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(index as u64),
    );
    let scene = Scene::ALL[rng.random_range(0..Scene::ALL.len())];
    let n = rng.random_range(200..=300usize);
    let v0: f64 = rng.random_range(10.0..15.0);
    let t_trig: f64 = rng.random_range(8.0..13.0);
    // Sizes to the centimetre, as the metadata writes them.
    let cm = |x: f64| (x * 100.0).round() / 100.0;
    let ego_size = (
        cm(rng.random_range(4.3..5.3)),
        cm(rng.random_range(1.75..2.0)),
    );
    let straight = Path2 {
        x0: 0.0,
        y0: 0.0,
        h0: 0.0,
        turn: None,
    };
    // The driver: reaction time, braking capability, inattention.
    let tau: f64 = rng.random_range(0.5..1.5);
    let b_max: f64 = rng.random_range(4.0..8.5);
    let distracted = rng.random_bool(0.35);
    let lapse = if distracted {
        let start = t_trig + rng.random_range(-2.5..0.5);
        Some((start, start + rng.random_range(1.0..3.0)))
    } else {
        None
    };
    let car = |rng: &mut ChaCha8Rng| {
        (
            cm(rng.random_range(3.9..5.2)),
            cm(rng.random_range(1.7..2.0)),
        )
    };
    let mut scripts: Vec<Script> = Vec::new();
    let script = |path: Path2, size: (f64, f64), speed: f64, s: f64| Script {
        path,
        length: size.0,
        width: size.1,
        brake: None,
        lane_change: None,
        s,
        v: speed,
        a: 0.0,
        stopped: false,
    };
    let mut ego_path = straight;
    let mut v_des = v0;
    match scene {
        Scene::LeadBrakes => {
            let size = car(&mut rng);
            let headway = rng.random_range(0.6..2.2);
            let mut lead = script(
                straight,
                size,
                v0,
                v0 * headway + 0.5 * (ego_size.0 + size.0) + 2.0,
            );
            lead.brake = Some((
                t_trig,
                rng.random_range(3.0..9.0),
                if rng.random_bool(0.5) {
                    0.0
                } else {
                    rng.random_range(2.0..6.0)
                },
            ));
            scripts.push(lead);
        }
        Scene::CutIn => {
            let size = car(&mut rng);
            let speed = v0 - rng.random_range(-1.0..4.0);
            let gap = rng.random_range(6.0..35.0);
            // At t_trig the object is `gap` ahead of where the ego would be at v0.
            let s = v0 * t_trig + gap + 0.5 * (ego_size.0 + size.0) - speed * t_trig;
            let mut o = script(
                Path2 {
                    y0: LANE_M,
                    ..straight
                },
                size,
                speed,
                s,
            );
            o.lane_change = Some((t_trig, rng.random_range(2.0..4.0), -LANE_M));
            if rng.random_bool(0.4) {
                o.brake = Some((
                    t_trig + 1.0,
                    rng.random_range(1.0..4.0),
                    rng.random_range(0.0..6.0),
                ));
            }
            scripts.push(o);
        }
        Scene::StoppedQueue => {
            let x_q = v0 * t_trig + rng.random_range(5.0..50.0);
            for k in 0..rng.random_range(2..=3) {
                let size = car(&mut rng);
                scripts.push(script(straight, size, 0.0, x_q + 7.0 * f64::from(k)));
            }
        }
        Scene::LeftTurn => {
            let r = rng.random_range(9.0..14.0);
            let s1 = v0 * t_trig;
            ego_path = Path2 {
                turn: Some((s1, r)),
                ..straight
            };
            v_des = v0;
            let size = car(&mut rng);
            let speed = rng.random_range(8.0..14.0);
            // The ego's arc meets the oncoming lane near x = s1 + r sin(phi), 1 - cos(phi) = LANE/r.
            let phi = (1.0 - LANE_M / r).acos();
            let x_conflict = s1 + r * phi.sin();
            let t_conflict = t_trig + r * phi / 7.0 + rng.random_range(-7.0..7.0);
            let x0 = x_conflict + speed * t_conflict;
            let path = Path2 {
                x0,
                y0: LANE_M,
                h0: std::f64::consts::PI,
                turn: None,
            };
            scripts.push(script(path, size, speed, 0.0));
        }
        Scene::Crossing => {
            let size = car(&mut rng);
            let speed = rng.random_range(7.0..13.0);
            let x_c = v0 * t_trig + rng.random_range(-5.0..5.0);
            let t_c = t_trig + rng.random_range(-4.0..4.0);
            let path = Path2 {
                x0: x_c,
                y0: -speed * t_c,
                h0: std::f64::consts::FRAC_PI_2,
                turn: None,
            };
            scripts.push(script(path, size, speed, 0.0));
        }
    }
    let target = 0;
    if scene != Scene::LeftTurn {
        for _ in 0..rng.random_range(0..=2) {
            let size = car(&mut rng);
            let speed = rng.random_range(v0 - 2.0..v0 + 2.0);
            let s = rng.random_range(10.0..70.0);
            scripts.push(script(
                Path2 {
                    y0: LANE_M,
                    ..straight
                },
                size,
                speed,
                s,
            ));
        }
    }

    // Simulation.
    let idm = |v: f64, v0: f64, lead: Option<(f64, f64)>, b_max: f64| -> f64 {
        let (a_max, b, s0, th) = (1.5, 2.0, 2.0, 1.2);
        // Above the desired speed (before a turn) slow down at no more than 2 m/s^2.
        let free = (1.0 - (v / v0.max(0.1)).powi(4)).max(-2.0 / a_max);
        let inter = match lead {
            Some((gap, v_lead)) => {
                let s_star = s0 + (v * th + v * (v - v_lead) / (2.0 * (a_max * b).sqrt())).max(0.0);
                (s_star / gap.max(0.1)).powi(2)
            }
            None => 0.0,
        };
        (a_max * (free - inter)).max(-b_max)
    };
    let delay = (tau / DT).round() as usize;
    let mut history: Vec<Vec<(Sample, f64, f64)>> = Vec::with_capacity(n);
    let (mut s_e, mut v_e) = (0.0f64, v0);
    let mut ego = Vec::with_capacity(n);
    let mut obj_samples: Vec<Vec<Sample>> = vec![Vec::new(); scripts.len()];
    let (mut min_ttc, mut t_min_ttc) = (f64::INFINITY, 0i64);
    let (mut max_brake, mut t_max_brake) = (0.0f64, 0i64);
    let mut impact: Option<i64> = None;
    let mut a_prev = 0.0f64;
    for k in 0..n as i64 {
        let t = k as f64 * DT;
        let now: Vec<(Sample, f64, f64)> = scripts
            .iter()
            .map(|o| (o.sample(k, t), o.length, o.width))
            .collect();
        history.push(now.clone());
        let (ex, ey, eh, kappa) = ego_path.at(s_e);
        // Turning speed: slow down for the arc.
        let mut target_v = v_des;
        if let Some((s1, r)) = ego_path.turn {
            let v_turn = (2.5 * r).sqrt();
            let to_arc = s1 - s_e;
            if to_arc < 60.0 && s_e < s1 + r * std::f64::consts::FRAC_PI_2 {
                target_v = v_turn.min(v_des);
            }
        }
        let attentive = lapse.is_none_or(|(a, b)| t < a || t > b);
        let a = if impact.is_some() {
            -v_e / DT
        } else {
            let seen = &history[(k as usize).saturating_sub(delay)];
            let lead = in_path(&ego_path, s_e, ego_size, seen, 80.0);
            if attentive {
                idm(v_e, target_v, lead, b_max)
            } else {
                a_prev.max(0.0).min(idm(v_e, target_v, None, b_max))
            }
        };
        let a = a.max(-v_e / DT);
        a_prev = a;
        let sample = Sample {
            frame: k,
            x: ex,
            y: ey,
            heading: eh,
            speed: v_e,
            acc: a,
            yaw_rate: v_e * kappa,
            ax: a * eh.cos() - v_e * v_e * kappa * eh.sin(),
            ay: a * eh.sin() + v_e * v_e * kappa * eh.cos(),
        };
        ego.push(sample);
        if impact.is_none() {
            if -a > max_brake {
                max_brake = -a;
                t_max_brake = k;
            }
            if let Some((gap, v_lead)) = in_path(&ego_path, s_e, ego_size, &now, 80.0) {
                let closing = v_e - v_lead;
                if closing > 0.1 {
                    let ttc = gap.max(0.0) / closing;
                    if ttc < min_ttc {
                        min_ttc = ttc;
                        t_min_ttc = k;
                    }
                }
            }
            for (o, length, width) in &now {
                if boxes_overlap(
                    (ex, ey, eh, ego_size.0, ego_size.1),
                    (o.x, o.y, o.heading, *length, *width),
                ) {
                    impact = Some(k);
                }
            }
        }
        // Radar: objects ahead of the ego.
        for (j, (o, ..)) in now.iter().enumerate() {
            let (dx, dy) = (o.x - ex, o.y - ey);
            let along = eh.cos() * dx + eh.sin() * dy;
            let lateral = -eh.sin() * dx + eh.cos() * dy;
            if along > 0.0
                && dx.hypot(dy) < 100.0
                && lateral.atan2(along).abs() < 60f64.to_radians()
            {
                obj_samples[j].push(*o);
            }
        }
        // Advance.
        if impact.is_some() {
            v_e = 0.0;
            for o in scripts.iter_mut() {
                if boxes_overlap(
                    (ex, ey, eh, ego_size.0, ego_size.1),
                    (
                        o.sample(k, t).x,
                        o.sample(k, t).y,
                        o.sample(k, t).heading,
                        o.length,
                        o.width,
                    ),
                ) {
                    o.stopped = true;
                    o.v = 0.0;
                    o.a = 0.0;
                }
            }
        } else {
            s_e += v_e * DT + 0.5 * a * DT * DT;
            v_e = (v_e + a * DT).max(0.0);
        }
        for o in scripts.iter_mut() {
            o.step(t);
        }
    }
    let near = min_ttc < NEAR_CRASH_TTC_S || max_brake > NEAR_CRASH_BRAKE_MPS2;
    let (category, critical) = match (impact, near) {
        (Some(k), _) => ("Crash", Some(k)),
        (None, true) => (
            "NearCrash",
            Some(if min_ttc < NEAR_CRASH_TTC_S {
                t_min_ttc
            } else {
                t_max_brake
            }),
        ),
        (None, false) => ("SafeBaseline", None),
    };
    let window = critical.map(|c| ((c - 30).max(0), (c + 10).min(n as i64 - 1)));
    let base = (index as i64 + 1) * 100;
    let objects = scripts
        .iter()
        .zip(obj_samples)
        .enumerate()
        .map(|(j, (s, samples))| Object {
            target_id: base + j as i64 + 1,
            length: s.length,
            width: s.width,
            samples,
        })
        .collect();
    Event {
        event_id: 1_000_000 + index as i64 + 1,
        scene,
        category,
        ts0: rng.random_range(0..3_000_000),
        ego_size,
        ego,
        objects,
        target,
        min_ttc,
        max_brake,
        impact_frame: impact,
        window,
    }
}

/// Simulates `events` events with `seed`.
pub fn generate(events: usize, seed: u64) -> Vec<Event> {
    use rayon::prelude::*;
    (0..events)
        .into_par_iter()
        .map(|i| simulate(seed, i))
        .collect()
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

/// Writes the ego and surrounding stores of `events` into `dir` with the file suffix `suffix`.
fn write_tables(dir: &Path, suffix: &str, events: &[&Event]) -> Result<(usize, usize)> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let (mut id, mut ts, mut time, mut x, mut y, mut psi, mut v, mut w, mut acc, mut flag) = (
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
    );
    for e in events {
        for s in &e.ego {
            id.push(e.event_id);
            ts.push(e.ts0 + 100 * s.frame);
            time.push(s.frame as f64 * DT);
            x.push(s.x);
            y.push(s.y);
            psi.push(s.heading);
            v.push(s.speed);
            w.push(s.yaw_rate);
            acc.push(s.acc);
            flag.push(i64::from(
                e.window.is_some_and(|(a, b)| s.frame >= a && s.frame <= b),
            ));
        }
    }
    let ego_rows = id.len();
    write_frame(
        &dir.join(format!("Ego_birdseye{suffix}.h5")),
        &[
            Data::I64("event_id", &id),
            Data::I64("timestamp", &ts),
            Data::F64("time", &time),
            Data::F64("x_ekf", &x),
            Data::F64("y_ekf", &y),
            Data::F64("psi_ekf", &psi),
            Data::F64("v_ekf", &v),
            Data::F64("omega_ekf", &w),
            Data::F64("acc_ekf", &acc),
            Data::I64("event", &flag),
        ],
    )?;
    let (mut id, mut target, mut ts, mut time, mut x, mut y, mut v, mut psi) = (
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
        vec![],
    );
    for e in events {
        for o in &e.objects {
            for s in &o.samples {
                let (sn, cs) = s.heading.sin_cos();
                id.push(e.event_id);
                target.push(o.target_id);
                ts.push(e.ts0 + 100 * s.frame);
                time.push(s.frame as f64 * DT);
                x.push(s.x + 0.5 * o.length * cs);
                y.push(s.y + 0.5 * o.length * sn);
                v.push(s.speed);
                psi.push(s.heading);
            }
        }
    }
    write_frame(
        &dir.join(format!("Surrounding_birdseye{suffix}.h5")),
        &[
            Data::I64("event_id", &id),
            Data::I64("target_id", &target),
            Data::I64("timestamp", &ts),
            Data::F64("time", &time),
            Data::F64("x_ekf", &x),
            Data::F64("y_ekf", &y),
            Data::F64("v_ekf", &v),
            Data::F64("psi_ekf", &psi),
        ],
    )?;
    Ok((ego_rows, id.len()))
}

/// Writes a release folder of `events` into `out`; returns (ego rows, surrounding rows).
pub fn write_release(out: &Path, events: &[Event], truth: bool) -> Result<(usize, usize)> {
    std::fs::create_dir_all(out).map_err(io(out))?;
    let mut rows = (0, 0);
    for category in ["Crash", "NearCrash", "SafeBaseline"] {
        let of: Vec<&Event> = events.iter().filter(|e| e.category == category).collect();
        if of.is_empty() {
            continue;
        }
        let dir = out.join(category);
        if category == "SafeBaseline" {
            let chunks = of.len().min(5);
            for c in 0..chunks {
                let part: Vec<&Event> = of.iter().copied().skip(c).step_by(chunks).collect();
                let r = write_tables(&dir, &format!("_{c}"), &part)?;
                rows = (rows.0 + r.0, rows.1 + r.1);
            }
        } else {
            let r = write_tables(&dir, "", &of)?;
            rows = (rows.0 + r.0, rows.1 + r.1);
        }
    }
    let mut meta = String::from(
        "event_id,event_category,ego_length,ego_width,target_id,target_length,target_width,impact_timestamp\n",
    );
    for e in events {
        let _ = write!(
            meta,
            "{},{},{},{},",
            e.event_id, e.category, e.ego_size.0, e.ego_size.1
        );
        if e.category == "SafeBaseline" {
            meta.push_str(",,,\n");
        } else {
            let t = &e.objects[e.target];
            let impact = e
                .impact_frame
                .map(|k| (e.ts0 + 100 * k).to_string())
                .unwrap_or_default();
            let _ = writeln!(meta, "{},{},{},{impact}", t.target_id, t.length, t.width);
        }
    }
    std::fs::write(out.join(crate::shrp2::METADATA_FILE), meta).map_err(io(out))?;
    let mut counts = String::from("event_category,count\n");
    for c in ["Crash", "NearCrash", "SafeBaseline"] {
        let _ = writeln!(
            counts,
            "{c},{}",
            events.iter().filter(|e| e.category == c).count()
        );
    }
    std::fs::write(out.join("event_counts.csv"), counts).map_err(io(out))?;
    std::fs::write(
        out.join("ekf_parameters.csv"),
        "parameter,value\nsample_interval_s,0.1\nprocess_noise_acc,0.5\nprocess_noise_yaw_rate,0.05\n",
    )
    .map_err(io(out))?;
    if truth {
        write_truth(&out.join("ground_truth"), events)?;
    }
    Ok(rows)
}

fn write_truth(dir: &Path, events: &[Event]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut a = String::from("event_id,agent_id,frame,x,y,vx,vy,ax,ay,heading,length,width\n");
    for e in events {
        let mut put = |agent: i64, s: &Sample, l: f64, w: f64| {
            let _ = writeln!(
                a,
                "{},{agent},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
                e.event_id,
                s.frame,
                s.x,
                s.y,
                s.vx(),
                s.vy(),
                s.ax,
                s.ay,
                s.heading,
                l,
                w
            );
        };
        for s in &e.ego {
            put(0, s, e.ego_size.0, e.ego_size.1);
        }
        for o in &e.objects {
            for s in &o.samples {
                put(o.target_id, s, o.length, o.width);
            }
        }
    }
    std::fs::write(dir.join("agents.csv"), a).map_err(io(dir))?;
    let mut ev = String::from(
        "event_id,scene,category,min_ttc,max_brake,impact_frame,window_start,window_end\n",
    );
    for e in events {
        let opt = |x: Option<i64>| x.map(|v| v.to_string()).unwrap_or_default();
        let _ = writeln!(
            ev,
            "{},{},{},{},{},{},{},{}",
            e.event_id,
            e.scene.as_str(),
            e.category,
            if e.min_ttc.is_finite() {
                e.min_ttc.to_string()
            } else {
                String::new()
            },
            e.max_brake,
            opt(e.impact_frame),
            opt(e.window.map(|w| w.0)),
            opt(e.window.map(|w| w.1))
        );
    }
    std::fs::write(dir.join("events.csv"), ev).map_err(io(dir))
}

/// Runs `rhp-ingest synth shrp2`; returns a one-line summary.
pub fn run(args: &SynthShrp2Options) -> Result<String> {
    if args.events == 0 {
        return Err(Error::usage("--events must be positive".into()));
    }
    let events = generate(args.events, args.seed);
    let (ego, sur) = write_release(&args.out, &events, args.truth)?;
    let count = |c: &str| events.iter().filter(|e| e.category == c).count();
    Ok(format!(
        "synth shrp2: {} events ({} SafeBaseline, {} NearCrash, {} Crash), {ego} ego rows, {sur} surrounding rows -> {}",
        events.len(),
        count("SafeBaseline"),
        count("NearCrash"),
        count("Crash"),
        args.out.display()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_of_boxes() {
        let a = (0.0, 0.0, 0.0, 4.0, 2.0);
        assert!(boxes_overlap(a, (3.9, 0.0, 0.0, 4.0, 2.0)));
        assert!(!boxes_overlap(a, (4.1, 0.0, 0.0, 4.0, 2.0)));
        // Rotated by 90 degrees: the other box spans x in [3 - 1, 3 + 1].
        assert!(boxes_overlap(
            a,
            (2.9, 0.0, std::f64::consts::FRAC_PI_2, 4.0, 2.0)
        ));
        assert!(!boxes_overlap(
            a,
            (3.1, 0.0, std::f64::consts::FRAC_PI_2, 4.0, 2.0)
        ));
    }

    #[test]
    fn turn_path_is_continuous() {
        let p = Path2 {
            x0: 0.0,
            y0: 0.0,
            h0: 0.0,
            turn: Some((10.0, 5.0)),
        };
        let q = 5.0 * std::f64::consts::FRAC_PI_2;
        let (x, y, h, _) = p.at(10.0 + q);
        assert!(
            (x - 15.0).abs() < 1e-9
                && (y - 5.0).abs() < 1e-9
                && (h - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
        let (x, y, ..) = p.at(10.0 + q + 2.0);
        assert!((x - 15.0).abs() < 1e-9 && (y - 7.0).abs() < 1e-9);
    }

    #[test]
    fn deterministic_and_labelled_by_outcome() {
        let a = generate(12, 5);
        assert_eq!(a, generate(12, 5));
        assert_ne!(a, generate(12, 6));
        for e in &a {
            assert_eq!(e.ego[0].x, 0.0);
            assert_eq!(e.ego[0].y, 0.0);
            assert_eq!(e.ego[0].heading, 0.0);
            assert!((200..=300).contains(&e.ego.len()));
            let near = e.min_ttc < NEAR_CRASH_TTC_S || e.max_brake > NEAR_CRASH_BRAKE_MPS2;
            let want = if e.impact_frame.is_some() {
                "Crash"
            } else if near {
                "NearCrash"
            } else {
                "SafeBaseline"
            };
            assert_eq!(e.category, want);
            assert_eq!(e.window.is_some(), e.category != "SafeBaseline");
        }
    }
}
