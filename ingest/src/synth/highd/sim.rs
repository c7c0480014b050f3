//! A microscopic simulation of one highway section with two driving directions: IDM car
//! following, MOBIL lane changes with smooth lateral motion, Poisson arrivals, and now and then
//! a hard brake or an aggressive cut-in, so the risk field later sees low, medium and high risk.
//!
//! Each direction is simulated in its own road frame (s along the direction of travel from the
//! entry, y to the driver's left), which is the frame `tracks` uses after ingest.
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};
use rhp_schemas::enums::AgentClass;

/// Simulation step: highD's 25 Hz.
pub const FRAME_RATE: u32 = 25;
const DT: f64 = 1.0 / FRAME_RATE as f64;
/// Length of the visible road section, m.
pub const SECTION_LENGTH: f64 = 420.0;
const WARM_UP_S: f64 = 40.0;
const MAX_DECEL: f64 = 9.0;

/// One road (driving direction) of the section.
#[derive(Debug, Clone)]
pub struct Road {
    /// highD driving direction: 1 (upper lanes, towards -x) or 2 (lower lanes, towards +x).
    pub direction: i32,
    /// Lane boundaries as road-frame y, ascending; lane i lies between `bounds[i]` and
    /// `bounds[i + 1]`, lane 0 being the driver's rightmost.
    pub bounds: Vec<f64>,
}

impl Road {
    fn lanes(&self) -> usize {
        self.bounds.len() - 1
    }

    fn centre(&self, lane: usize) -> f64 {
        (self.bounds[lane] + self.bounds[lane + 1]) / 2.0
    }

    fn lane_of(&self, y: f64) -> usize {
        let k = self.bounds.iter().filter(|b| **b <= y).count();
        k.clamp(1, self.lanes()) - 1
    }
}

/// The eight highD neighbours of a vehicle at one frame (simulation indices of recorded ids).
pub type Neighbours = [Option<u32>; 8];

/// One recorded frame of one vehicle, in the road frame.
#[derive(Debug, Clone)]
pub struct Sample {
    /// 1-based frame.
    pub frame: i64,
    /// Centre along the road (road frame x), m.
    pub x: f64,
    /// Centre to the driver's left (road frame y), m.
    pub y: f64,
    /// Velocity, m/s.
    pub vx: f64,
    /// Lateral velocity, m/s.
    pub vy: f64,
    /// Acceleration, m/s^2.
    pub ax: f64,
    /// Lateral acceleration, m/s^2.
    pub ay: f64,
    /// Lane index on its road (0 = rightmost).
    pub lane: usize,
    /// highD neighbour ids (precedingId .. rightFollowingId).
    pub neighbours: Neighbours,
    /// Gap to the preceding vehicle (front bumper to rear bumper), m; 0 without one.
    pub dhw: f64,
    /// Velocity of the preceding vehicle along the road, m/s; 0 without one.
    pub preceding_v: f64,
    /// Distance from the front bumper to the end of the section, m.
    pub front_sight: f64,
    /// Distance from the rear bumper to the start of the section, m.
    pub back_sight: f64,
}

/// A recorded vehicle.
#[derive(Debug, Clone)]
pub struct Track {
    /// highD id (1-based, in order of appearance).
    pub id: u32,
    /// Car or truck.
    pub class: AgentClass,
    /// Length, m.
    pub length: f64,
    /// Width, m.
    pub width: f64,
    /// Index into [`Simulation::roads`].
    pub road: usize,
    /// Frames in order.
    pub samples: Vec<Sample>,
}

/// The outcome of a simulated recording.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The two roads: index 0 is direction 1, index 1 direction 2.
    pub roads: [Road; 2],
    /// Image-frame lane markings of the upper (direction 1) and lower (direction 2) lanes.
    pub markings: [Vec<f64>; 2],
    /// Recorded vehicles by id order.
    pub tracks: Vec<Track>,
    /// Number of recorded frames.
    pub frames: i64,
}

#[derive(Debug, Clone)]
struct Driver {
    v0: f64,
    time_gap: f64,
    a_max: f64,
    b_comf: f64,
    s0: f64,
    politeness: f64,
    b_safe: f64,
}

#[derive(Debug, Clone)]
struct LaneChange {
    from_y: f64,
    to_y: f64,
    elapsed: f64,
    duration: f64,
}

#[derive(Debug, Clone)]
struct Vehicle {
    road: usize,
    class: AgentClass,
    length: f64,
    width: f64,
    driver: Driver,
    s: f64,
    y: f64,
    v: f64,
    a: f64,
    vy: f64,
    ay: f64,
    lane: usize,
    change: Option<LaneChange>,
    brake: Option<(f64, f64)>,
    phase: u32,
    track: Option<usize>,
}

fn idm(v: f64, d: &Driver, leader: Option<(f64, f64)>) -> f64 {
    let free = 1.0 - (v / d.v0).powi(4);
    let interaction = match leader {
        Some((gap, lead_v)) => {
            let dv = v - lead_v;
            let s_star =
                d.s0 + (v * d.time_gap + v * dv / (2.0 * (d.a_max * d.b_comf).sqrt())).max(0.0);
            (s_star / gap.max(0.1)).powi(2)
        }
        None => 0.0,
    };
    (d.a_max * (free - interaction)).max(-MAX_DECEL)
}

/// Simulates recording `index` for `frames` frames from `rng`.
pub fn simulate(rng: &mut ChaCha8Rng, frames: i64) -> Simulation {
    let lanes = if rng.random_bool(0.5) { 2 } else { 3 };
    let lane_width = round2(rng.random_range(3.6..4.1));
    let top = round2(rng.random_range(6.0..10.0));
    let median = rng.random_range(2.5..5.0);
    let upper: Vec<f64> = (0..=lanes)
        .map(|i| round2(top + i as f64 * lane_width))
        .collect();
    let lower_top = upper[lanes] + median;
    let lower: Vec<f64> = (0..=lanes)
        .map(|i| round2(lower_top + i as f64 * lane_width))
        .collect();
    // Direction 1 keeps image y as road y; direction 2 negates it (FORMATS.md).
    let mut road2_bounds: Vec<f64> = lower.iter().map(|y| -y).collect();
    road2_bounds.reverse();
    let roads = [
        Road {
            direction: 1,
            bounds: upper.clone(),
        },
        Road {
            direction: 2,
            bounds: road2_bounds,
        },
    ];
    let flows = [rng.random_range(0.5..1.1), rng.random_range(0.5..1.1)];
    let truck_share = rng.random_range(0.12..0.25);
    let brake_rate = 1.0 / rng.random_range(500.0..900.0);

    let mut vehicles: Vec<Vehicle> = Vec::new();
    let mut tracks: Vec<Track> = Vec::new();
    let mut next_arrival: Vec<Vec<f64>> = roads
        .iter()
        .map(|r| (0..r.lanes()).map(|_| 0.0).collect())
        .collect();
    let warm_up_steps = (WARM_UP_S / DT) as i64;
    let mut phase_counter = 0u32;
    for step in 0..warm_up_steps + frames {
        let time = step as f64 * DT;
        // Arrivals, per lane, a Poisson process with more traffic on the right.
        for (r, road) in roads.iter().enumerate() {
            for (lane, next) in next_arrival[r].iter_mut().enumerate() {
                if time < *next {
                    continue;
                }
                let weight = lane_weight(lane, road.lanes());
                let rate = flows[r] * weight;
                let gap = Exp::new(rate).map(|e| e.sample(rng)).unwrap_or(10.0);
                *next = time + gap.max(0.5);
                let is_truck = lane == 0 && rng.random_bool((truck_share * 2.0f64).min(0.9));
                let (class, length, width, driver) = new_vehicle(rng, is_truck);
                let leader = vehicles
                    .iter()
                    .filter(|o| o.road == r && o.lane == lane)
                    .min_by(|a, b| a.s.total_cmp(&b.s));
                // (a scan per arrival, a few per second: cheap)
                let mut v = driver.v0 * rng.random_range(0.9..1.0);
                if let Some(l) = leader {
                    let gap = l.s - l.length / 2.0 - length / 2.0;
                    if gap < (v.min(l.v) * driver.time_gap).max(12.0) {
                        continue; // the lane is full at the entry: this arrival is lost
                    }
                    if gap < 150.0 {
                        v = v.min(l.v + 1.0);
                    }
                }
                phase_counter = phase_counter.wrapping_add(7);
                vehicles.push(Vehicle {
                    road: r,
                    class,
                    length,
                    width,
                    driver,
                    s: 0.0,
                    y: road.centre(lane) + rng.random_range(-0.15..0.15),
                    v,
                    a: 0.0,
                    vy: 0.0,
                    ay: 0.0,
                    lane,
                    change: None,
                    brake: None,
                    phase: phase_counter % FRAME_RATE,
                    track: None,
                });
            }
        }

        // Longitudinal accelerations from the current state.
        let buckets = Buckets::build(&vehicles, &roads, |v| v.lane);
        let leaders: Vec<Option<usize>> = (0..vehicles.len())
            .map(|i| buckets.ahead(&vehicles, i, vehicles[i].lane))
            .collect();
        let mut accel = vec![0.0; vehicles.len()];
        for i in 0..vehicles.len() {
            let me = &vehicles[i];
            let mut a = idm(
                me.v,
                &me.driver,
                leaders[i].map(|l| gap_and_speed(me, &vehicles[l])),
            );
            if let Some(change) = &me.change {
                // While changing lanes, also keep clear of the leader in the lane being left.
                let from_lane = roads[me.road].lane_of(change.from_y);
                if let Some(l) = buckets.ahead(&vehicles, i, from_lane) {
                    a = a.min(idm(me.v, &me.driver, Some(gap_and_speed(me, &vehicles[l]))));
                }
            }
            if let Some((decel, _)) = me.brake {
                a = a.min(-decel);
            }
            accel[i] = a;
        }

        // Lane-change decisions (MOBIL), once a second per vehicle.
        let mut starts: Vec<(usize, usize)> = Vec::new();
        for i in 0..vehicles.len() {
            let me = &vehicles[i];
            if me.change.is_some()
                || me.brake.is_some()
                || (step as u32 % FRAME_RATE) != me.phase
                || me.s < 30.0
            {
                continue;
            }
            let road = &roads[me.road];
            let mut best: Option<(f64, usize)> = None;
            for (target, bias) in [(me.lane + 1, -0.1), (me.lane.wrapping_sub(1), 0.25)] {
                if target >= road.lanes()
                    || (me.class == AgentClass::Truck && road.lanes() == 3 && target == 2)
                {
                    continue;
                }
                if let Some(gain) = mobil_gain(&vehicles, &buckets, i, target, accel[i]) {
                    let score = gain + bias;
                    if score > 0.15 && best.is_none_or(|(b, _)| score > b) {
                        best = Some((score, target));
                    }
                }
            }
            if let Some((_, target)) = best {
                starts.push((i, target));
            }
        }
        for (i, target) in starts {
            let centre = roads[vehicles[i].road].centre(target);
            let duration = rng.random_range(3.5..6.0);
            let v = &mut vehicles[i];
            v.change = Some(LaneChange {
                from_y: v.y,
                to_y: centre,
                elapsed: 0.0,
                duration,
            });
            v.lane = target;
        }

        // Occasional hard brakes.
        for v in vehicles.iter_mut() {
            if v.brake.is_none() && v.s > 60.0 && rng.random_bool((brake_rate * DT).min(1.0)) {
                v.brake = Some((rng.random_range(3.0..7.5), rng.random_range(0.8..2.5)));
            }
        }

        // Integrate.
        for (i, v) in vehicles.iter_mut().enumerate() {
            let a = if v.v + accel[i] * DT < 0.0 {
                -v.v / DT
            } else {
                accel[i]
            };
            v.s += v.v * DT + 0.5 * a * DT * DT;
            v.v = (v.v + a * DT).max(0.0);
            v.a = a;
            if let Some((decel, left)) = v.brake {
                v.brake = (left > DT).then_some((decel, left - DT));
            }
            match &mut v.change {
                Some(c) => {
                    c.elapsed += DT;
                    let k = std::f64::consts::PI / c.duration;
                    let p = (c.elapsed / c.duration).min(1.0);
                    let span = c.to_y - c.from_y;
                    v.y = c.from_y + span * (1.0 - (std::f64::consts::PI * p).cos()) / 2.0;
                    v.vy = if p < 1.0 {
                        span * k / 2.0 * (k * c.elapsed).sin()
                    } else {
                        0.0
                    };
                    v.ay = if p < 1.0 {
                        span * k * k / 2.0 * (k * c.elapsed).cos()
                    } else {
                        0.0
                    };
                    if p >= 1.0 {
                        v.change = None;
                    }
                }
                None => {
                    v.vy = 0.0;
                    v.ay = 0.0;
                }
            }
        }
        // Keep vehicles in a lane from passing through each other after extreme events.
        let buckets = Buckets::build(&vehicles, &roads, |v| v.lane);
        for i in 0..vehicles.len() {
            if let Some(l) = buckets.ahead(&vehicles, i, vehicles[i].lane) {
                let (lead_rear, lead_v) = (vehicles[l].s - vehicles[l].length / 2.0, vehicles[l].v);
                let me = &mut vehicles[i];
                if me.s + me.length / 2.0 > lead_rear - 0.2 {
                    me.s = lead_rear - 0.2 - me.length / 2.0;
                    me.v = me.v.min(lead_v);
                }
            }
        }
        vehicles.retain(|v| v.s <= SECTION_LENGTH);

        // Record.
        let frame = step - warm_up_steps + 1;
        if frame < 1 {
            continue;
        }
        let mut order: Vec<usize> = (0..vehicles.len())
            .filter(|&i| vehicles[i].track.is_none())
            .collect();
        order.sort_by(|&a, &b| vehicles[b].s.total_cmp(&vehicles[a].s));
        for i in order {
            let v = &mut vehicles[i];
            v.track = Some(tracks.len());
            tracks.push(Track {
                id: tracks.len() as u32 + 1,
                class: v.class,
                length: round2(v.length),
                width: round2(v.width),
                road: v.road,
                samples: Vec::new(),
            });
        }
        let by_position = Buckets::build(&vehicles, &roads, |v| roads[v.road].lane_of(v.y));
        for i in 0..vehicles.len() {
            let sample = sample_of(&vehicles, &by_position, &roads, i, frame, &tracks);
            if let Some(t) = vehicles[i].track {
                tracks[t].samples.push(sample);
            }
        }
    }
    Simulation {
        roads,
        markings: [upper, lower],
        tracks,
        frames,
    }
}

fn lane_weight(lane: usize, lanes: usize) -> f64 {
    let weights: &[f64] = if lanes == 2 {
        &[0.55, 0.45]
    } else {
        &[0.4, 0.35, 0.25]
    };
    weights[lane]
}

fn new_vehicle(rng: &mut ChaCha8Rng, truck: bool) -> (AgentClass, f64, f64, Driver) {
    let normal = |m: f64, s: f64, rng: &mut ChaCha8Rng| {
        Normal::new(m, s).map(|n| n.sample(rng)).unwrap_or(m)
    };
    let aggressive = rng.random_bool(0.08);
    if truck {
        let length = normal(15.0, 2.5, rng).clamp(8.0, 18.75);
        let width = normal(2.5, 0.05, rng).clamp(2.3, 2.6);
        let driver = Driver {
            v0: normal(24.0, 1.2, rng).clamp(21.0, 27.0),
            time_gap: normal(1.7, 0.25, rng).clamp(1.1, 2.5),
            a_max: 0.6,
            b_comf: 1.5,
            s0: 3.0,
            politeness: 0.5,
            b_safe: 3.0,
        };
        (AgentClass::Truck, length, width, driver)
    } else {
        let length = normal(4.6, 0.35, rng).clamp(3.5, 5.6);
        let width = normal(1.92, 0.1, rng).clamp(1.6, 2.2);
        let driver = Driver {
            v0: normal(34.0, 4.0, rng).clamp(24.0, 46.0),
            time_gap: if aggressive {
                rng.random_range(0.5..0.8)
            } else {
                normal(1.3, 0.25, rng).clamp(0.8, 2.2)
            },
            a_max: if aggressive { 2.0 } else { 1.2 },
            b_comf: 2.0,
            s0: 2.0,
            politeness: if aggressive { 0.0 } else { 0.3 },
            b_safe: if aggressive { 7.0 } else { 4.0 },
        };
        (AgentClass::Car, length, width, driver)
    }
}

fn gap_and_speed(me: &Vehicle, leader: &Vehicle) -> (f64, f64) {
    (
        leader.s - leader.length / 2.0 - (me.s + me.length / 2.0),
        leader.v,
    )
}

/// Vehicle indices per road and lane, sorted by position along the road, so neighbour look-ups
/// are binary searches instead of scans.
struct Buckets(Vec<Vec<Vec<usize>>>);

impl Buckets {
    fn build(vehicles: &[Vehicle], roads: &[Road; 2], lane_of: impl Fn(&Vehicle) -> usize) -> Self {
        let mut b: Vec<Vec<Vec<usize>>> =
            roads.iter().map(|r| vec![Vec::new(); r.lanes()]).collect();
        for (i, v) in vehicles.iter().enumerate() {
            b[v.road][lane_of(v)].push(i);
        }
        for lanes in &mut b {
            for lane in lanes {
                lane.sort_by(|&x, &y| vehicles[x].s.total_cmp(&vehicles[y].s));
            }
        }
        Buckets(b)
    }

    fn lane(&self, road: usize, lane: usize) -> &[usize] {
        self.0
            .get(road)
            .and_then(|r| r.get(lane))
            .map_or(&[], |l| l.as_slice())
    }

    /// The nearest vehicle other than `i` ahead of `i` (larger s) in `lane` of its road.
    fn ahead(&self, vehicles: &[Vehicle], i: usize, lane: usize) -> Option<usize> {
        let me = &vehicles[i];
        let l = self.lane(me.road, lane);
        let k = l.partition_point(|&j| vehicles[j].s <= me.s);
        // Equal positions sort before `k`; the vehicle itself is never ahead of itself.
        l[k..].iter().copied().find(|&j| j != i)
    }

    /// The nearest vehicle other than `i` at or behind `i` in `lane` of its road.
    fn behind(&self, vehicles: &[Vehicle], i: usize, lane: usize) -> Option<usize> {
        let me = &vehicles[i];
        let l = self.lane(me.road, lane);
        let k = l.partition_point(|&j| vehicles[j].s <= me.s);
        l[..k].iter().rev().copied().find(|&j| j != i)
    }
}

/// MOBIL: the acceleration gain of moving `i` to `target`, or `None` when unsafe.
fn mobil_gain(
    vehicles: &[Vehicle],
    buckets: &Buckets,
    i: usize,
    target: usize,
    current: f64,
) -> Option<f64> {
    let me = &vehicles[i];
    let leader = buckets.ahead(vehicles, i, target);
    let follower = buckets.behind(vehicles, i, target);
    let new_me = idm(
        me.v,
        &me.driver,
        leader.map(|l| gap_and_speed(me, &vehicles[l])),
    );
    if let Some(l) = leader
        && gap_and_speed(me, &vehicles[l]).0 < 2.0
    {
        return None;
    }
    let mut follower_loss = 0.0;
    if let Some(f) = follower {
        let fv = &vehicles[f];
        let gap = me.s - me.length / 2.0 - (fv.s + fv.length / 2.0);
        if gap < 2.0 {
            return None;
        }
        let with_me = idm(fv.v, &fv.driver, Some((gap, me.v)));
        if with_me < -me.driver.b_safe {
            return None;
        }
        let without = idm(
            fv.v,
            &fv.driver,
            leader.map(|l| gap_and_speed(fv, &vehicles[l])),
        );
        follower_loss = without - with_me;
    }
    Some(new_me - current - me.driver.politeness * follower_loss)
}

fn sample_of(
    vehicles: &[Vehicle],
    buckets: &Buckets,
    roads: &[Road; 2],
    i: usize,
    frame: i64,
    tracks: &[Track],
) -> Sample {
    let me = &vehicles[i];
    let road = &roads[me.road];
    let lane = road.lane_of(me.y);
    let id_of = |j: usize| vehicles[j].track.map(|t| tracks[t].id);
    let (front, rear) = (me.s + me.length / 2.0, me.s - me.length / 2.0);
    let mut neighbours: Neighbours = [None; 8];
    // Same lane: nearest ahead and behind by centre.
    let ahead = buckets.ahead(vehicles, i, lane);
    let behind = buckets.behind(vehicles, i, lane);
    neighbours[0] = ahead.and_then(id_of);
    neighbours[1] = behind.and_then(id_of);
    // Adjacent lanes: preceding (wholly ahead), alongside (overlapping), following (wholly behind).
    for (side, adjacent) in [(2usize, Some(lane + 1)), (5usize, lane.checked_sub(1))] {
        let Some(adj) = adjacent.filter(|l| *l < road.lanes()) else {
            continue;
        };
        let others = buckets.lane(me.road, adj);
        let prec = others
            .iter()
            .copied()
            .find(|&j| vehicles[j].s - vehicles[j].length / 2.0 > front);
        let foll = others
            .iter()
            .rev()
            .copied()
            .find(|&j| vehicles[j].s + vehicles[j].length / 2.0 < rear);
        let along = others
            .iter()
            .copied()
            .filter(|&j| {
                vehicles[j].s - vehicles[j].length / 2.0 <= front
                    && vehicles[j].s + vehicles[j].length / 2.0 >= rear
            })
            .min_by(|&a, &b| {
                (vehicles[a].s - me.s)
                    .abs()
                    .total_cmp(&(vehicles[b].s - me.s).abs())
            });
        neighbours[side] = prec.and_then(id_of);
        neighbours[side + 1] = along.and_then(id_of);
        neighbours[side + 2] = foll.and_then(id_of);
    }
    let (dhw, preceding_v) = match ahead.map(|j| &vehicles[j]) {
        Some(o) => ((o.s - o.length / 2.0 - front).max(0.0), o.v),
        None => (0.0, 0.0),
    };
    let x = if road.direction == 2 {
        me.s
    } else {
        me.s - SECTION_LENGTH
    };
    Sample {
        frame,
        x,
        y: me.y,
        vx: me.v,
        vy: me.vy,
        ax: me.a,
        ay: me.ay,
        lane,
        neighbours,
        dhw,
        preceding_v,
        front_sight: (SECTION_LENGTH - front).max(0.0),
        back_sight: rear.max(0.0),
    }
}

/// Rounds to the CSV's two decimals.
pub fn round2(v: f64) -> f64 {
    (v * 100.0).round() / 100.0
}
