//! The authors' neighbour selection (their highD preprocessing, `AUTHORS-CODE.md` 1.1), in this
//! project's frames: on the ego's road at t0, the vehicles whose *selection field* passes the
//! candidate threshold, the [`PAPER_PER_SLOT`] nearest (centre distance) in each of the
//! [`PAPER_SLOTS`] slots left / same / right lane x ahead / behind, up to [`PAPER_NEIGHBOURS`].
//!
//! The selection field is its own small function, [`selection_fields`], with the constants of
//! that preprocessing; it is not the risk field of the windows' features (`crate::risk`).
//! How the authors' rule maps onto our frames, and where it cannot be reproduced exactly
//! (their boxes' corners, their image axes), is in `docs/sampling.md`.
use rhp_schemas::features::{
    LANELESS_LANE_WIDTH_M, PAPER_CANDIDATE_THRESHOLD, PAPER_NEIGHBOURS, PAPER_PER_SLOT, PAPER_SLOTS,
};

/// A vehicle at t0 in the ego's agent-centric frame (x along the ego's heading, y to its left;
/// centre of the vehicle), m and m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameState {
    /// Longitudinal position of the centre (m).
    pub x: f64,
    /// Lateral position of the centre, to the ego's left (m).
    pub y: f64,
    /// Longitudinal velocity (m/s).
    pub vx: f64,
    /// Lateral velocity (m/s).
    pub vy: f64,
    /// Length, along x (m).
    pub length: f64,
    /// Width, along y (m).
    pub width: f64,
}

/// The authors' selection fields `(subjective, objective)` of `other` as seen by `ego`, both
/// in the ego's frame, with the constants of their highD preprocessing, written as they
/// evaluate it (so signed zeros and the caps behave the same):
/// - bumper gaps `gx = sgn(dx) max(|dx| - (l_e + l_o)/2, 0)`, `gy` likewise with the widths,
///   where `d = ego - other` and `sgn(a) = a / (|a| + 0.01)`;
/// - closing speeds `wx = -(vx_e - vx_o) sgn(gx)`, `wy = -(vy_e - vy_o) sgn(gy)`;
/// - subjective `exp(-|gx / sx|^bx - |gy / sy|^5.5)` with `s = |vx_e|`, `sx = 1.5 s + 2`,
///   `sy = 0.03 s + 1`, `bx = 0.04 s + 2`;
/// - objective `exp(-(dm2 / 3)^5) exp(-(td / 5)^4)` with `v = max(|w|, 1e-4)`,
///   `dm2 = (wx gy - wy gx)^2 / v^2`, `td = -(w . g) / v^2` then `td = 1 / max(1 / td, 1e-4)`
///   (a negative `td` becomes 1e4 s).
///
/// Their rule has quirks that are kept: `td` is positive where the ego is faster along x,
/// whether `other` is ahead or behind (the gap signs cancel), and two vehicles with exactly the
/// same velocity have `td = dm2 = 0`, an objective field of 1, at any distance.
pub fn selection_fields(ego: &FrameState, other: &FrameState) -> (f64, f64) {
    let unit = |a: f64| a / (a.abs() + 1e-2);
    let dx0 = ego.x - other.x;
    let dy0 = ego.y - other.y;
    let gx = (dx0.abs() - 0.5 * (ego.length + other.length)).max(0.0) * unit(dx0);
    let gy = (dy0.abs() - 0.5 * (ego.width + other.width)).max(0.0) * unit(dy0);
    let wx = -(ego.vx - other.vx) * unit(gx);
    let wy = -(ego.vy - other.vy) * unit(gy);
    let s = ego.vx.abs();
    let (sx, sy, bx) = (1.5 * s + 2.0, 0.03 * s + 1.0, 0.04 * s + 2.0);
    let subjective = (-(gx / sx).abs().powf(bx) - (gy / sy).abs().powf(5.5)).exp();
    let v = wx.hypot(wy).max(1e-4);
    let dm2 = (wx * gy - wy * gx).powi(2) / (v * v);
    let td = -(wx * gx + wy * gy) / (v * v);
    // f64::max, like MATLAB's max, returns the other operand where one is NaN.
    let td = 1.0 / (1.0 / td).max(1e-4);
    let objective = (-(dm2 / 3.0).powi(5)).exp() * (-(td / 5.0).powi(4)).exp();
    (subjective, objective)
}

/// Whether `other` is a candidate of the authors' rule: either selection field above
/// [`PAPER_CANDIDATE_THRESHOLD`].
pub fn is_candidate(ego: &FrameState, other: &FrameState) -> bool {
    let (s, o) = selection_fields(ego, other);
    s > PAPER_CANDIDATE_THRESHOLD || o > PAPER_CANDIDATE_THRESHOLD
}

/// The lane of a vehicle relative to the ego's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// A lane to the ego's left.
    Left,
    /// The ego's lane.
    Same,
    /// A lane to the ego's right.
    Right,
}

/// The lane of a vehicle relative to the ego's: with lane ids on both (highD), the same id is
/// the same lane and otherwise the side of the vehicle's centre (`y` in the ego's frame);
/// without (SHRP2), the same lane is within half a [`LANELESS_LANE_WIDTH_M`] of the ego's
/// centre laterally.
pub fn lane_of(ego_lane: Option<i32>, other_lane: Option<i32>, y: f64) -> Lane {
    let same = match (ego_lane, other_lane) {
        (Some(a), Some(b)) => a == b,
        _ => y.abs() < 0.5 * LANELESS_LANE_WIDTH_M,
    };
    if same {
        Lane::Same
    } else if y > 0.0 {
        Lane::Left
    } else {
        Lane::Right
    }
}

/// The slot index in the authors' order: left-ahead 0, right-ahead 1, same-ahead 2,
/// left-behind 3, right-behind 4, same-behind 5. Ahead is a centre ahead of the ego's
/// (`x > 0`); level counts as behind, as in their rule.
pub fn slot(lane: Lane, x: f64) -> usize {
    let side = match lane {
        Lane::Left => 0,
        Lane::Right => 1,
        Lane::Same => 2,
    };
    if x > 0.0 { side } else { 3 + side }
}

/// A vehicle on the ego's road at t0, offered to [`select`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offered {
    /// Agent id (breaks distance ties).
    pub id: i64,
    /// Lane id, where the dataset has lanes.
    pub lane: Option<i32>,
    /// The state in the ego's frame.
    pub state: FrameState,
}

/// The authors' selection among `offered` (the ego excluded by the caller): the candidates,
/// the [`PAPER_PER_SLOT`] nearest of each slot by centre distance (ties by id), merged and
/// ordered nearest first (ties by id), at most `max` (the window's N; all of them at
/// N >= [`PAPER_NEIGHBOURS`]). Returns indices into `offered`.
pub fn select(
    ego: &FrameState,
    ego_lane: Option<i32>,
    offered: &[Offered],
    max: usize,
) -> Vec<usize> {
    let mut slots: [Vec<(f64, i64, usize)>; PAPER_SLOTS] = Default::default();
    for (i, o) in offered.iter().enumerate() {
        if !is_candidate(ego, &o.state) {
            continue;
        }
        let (x, y) = (o.state.x - ego.x, o.state.y - ego.y);
        let k = slot(lane_of(ego_lane, o.lane, y), x);
        slots[k].push((x.hypot(y), o.id, i));
    }
    let order =
        |a: &(f64, i64, usize), b: &(f64, i64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let mut chosen = Vec::with_capacity(PAPER_NEIGHBOURS);
    for mut s in slots {
        s.sort_unstable_by(order);
        chosen.extend(s.into_iter().take(PAPER_PER_SLOT));
    }
    chosen.sort_unstable_by(order);
    chosen.truncate(max);
    chosen.into_iter().map(|c| c.2).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car(x: f64, y: f64, vx: f64) -> FrameState {
        FrameState {
            x,
            y,
            vx,
            vy: 0.0,
            length: 4.5,
            width: 2.0,
        }
    }

    fn offered(id: i64, lane: i32, x: f64, y: f64, vx: f64) -> Offered {
        Offered {
            id,
            lane: Some(lane),
            state: car(x, y, vx),
        }
    }

    #[test]
    fn fields_by_hand() {
        let ego = car(0.0, 0.0, 30.0);
        // 20 m ahead in the lane, 25 m/s: bumper gap g = 15.5 * 20 / 20.01 (the rule's smooth
        // sign); s = 30: sx = 47, bx = 3.2. wx = 5 g / (g + 0.01), td = g / wx, dm2 = 0 (gy = 0).
        let (s, o) = selection_fields(&ego, &car(20.0, 0.0, 25.0));
        let g: f64 = 15.5 * 20.0 / 20.01;
        let td = g / (5.0 * g / (g + 0.01));
        assert!((s - (-(g / 47.0).powf(3.2)).exp()).abs() < 1e-12, "{s}");
        assert!((o - (-(td / 5.0).powi(4)).exp()).abs() < 1e-12, "{o}");
        // The same vehicle behind: the gap's sign cancels, the fields are the same.
        let (s2, o2) = selection_fields(&ego, &car(-20.0, 0.0, 25.0));
        assert!((s2 - s).abs() < 1e-12 && (o2 - o).abs() < 1e-12);
        // A faster one ahead: td < 0 becomes 1e4 s, no objective field.
        let (_, o3) = selection_fields(&ego, &car(20.0, 0.0, 35.0));
        assert_eq!(o3, 0.0);
        // Exactly the same velocity, 500 m ahead: the quirk of the rule, an objective field of 1.
        let (s4, o4) = selection_fields(&ego, &car(500.0, 0.0, 30.0));
        assert_eq!((s4, o4), (0.0, 1.0));
        // One lane over (3.5 m), alongside: gy = 1.5 * 3.5 / 3.51 m, sy = 1.9 m, no x term.
        let (s5, _) = selection_fields(&ego, &car(2.0, 3.5, 25.0));
        let gy: f64 = 1.5 * 3.5 / 3.51;
        assert!((s5 - (-(gy / 1.9).powf(5.5)).exp()).abs() < 1e-12, "{s5}");
    }

    #[test]
    fn lanes_and_slots() {
        assert_eq!(lane_of(Some(2), Some(2), 0.4), Lane::Same);
        assert_eq!(lane_of(Some(2), Some(1), 3.5), Lane::Left);
        assert_eq!(lane_of(Some(2), Some(3), -3.5), Lane::Right);
        // Without lane ids: bands of 3.66 m around the ego's centre.
        assert_eq!(lane_of(None, None, 1.8), Lane::Same);
        assert_eq!(lane_of(None, None, 1.9), Lane::Left);
        assert_eq!(lane_of(None, Some(1), -2.0), Lane::Right);
        assert_eq!(slot(Lane::Left, 1.0), 0);
        assert_eq!(slot(Lane::Right, 1.0), 1);
        assert_eq!(slot(Lane::Same, 1.0), 2);
        assert_eq!(slot(Lane::Left, 0.0), 3);
        assert_eq!(slot(Lane::Same, -1.0), 5);
    }

    /// The ego at 30 m/s in lane 2 of three; the others at 25 m/s unless said. Thresholds by
    /// hand (s = 30: sx = 47, bx = 3.2, sy = 1.9; ln(1 / 0.005) = 5.298):
    /// - same lane: subjective above the threshold for a bumper gap below
    ///   47 * 5.298^(1 / 3.2) = 79.1 m; objective for td = gap / 5 below 5 * 5.298^(1/4) = 7.6 s;
    /// - adjacent lane (3.5 m, gy = 1.5 m, lateral term 0.2725): gap below
    ///   47 * 5.025^(1 / 3.2) = 77.8 m; two lanes over (7 m): never (lateral term 205, dm2 = 25).
    #[test]
    fn selection_by_hand() {
        let ego = car(0.0, 0.0, 30.0);
        let mut v = Vec::new();
        // Same lane ahead at 10..70 m (gaps 5.5..65.5 m, all candidates) and 100 m (95.5 m: no).
        for (k, x) in [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 100.0]
            .into_iter()
            .enumerate()
        {
            v.push(offered(10 + k as i64, 2, x, 0.0, 25.0));
        }
        // Same lane behind: 15 m (yes), 90 m (gap 85.5 m, td 17 s: no).
        v.push(offered(30, 2, -15.0, 0.0, 25.0));
        v.push(offered(31, 2, -90.0, 0.0, 25.0));
        // Left lane: alongside at 5 m (yes, ahead), 60 m (gap 55.5: yes), -85 m (gap 80.5: no).
        v.push(offered(40, 1, 5.0, 3.5, 25.0));
        v.push(offered(41, 1, 60.0, 3.5, 25.0));
        v.push(offered(42, 1, -85.0, 3.5, 25.0));
        // Right lane, 20 m ahead at the ego's speed (yes); two lanes over on the left (no).
        v.push(offered(50, 3, 20.0, -3.5, 30.0));
        v.push(offered(60, 0, 8.0, 7.0, 25.0));
        let ids = |sel: Vec<usize>| sel.iter().map(|&i| v[i].id).collect::<Vec<_>>();
        // Same-ahead keeps its 5 nearest (10..50 m); nearest first overall:
        // 40 (6.1 m), 10, 30 (15 m), 11 (20 m), 50 (20.3 m), 12, 13, 14, 41 (60.1 m).
        assert_eq!(
            ids(select(&ego, Some(2), &v, 30)),
            [40, 10, 30, 11, 50, 12, 13, 14, 41]
        );
        // A smaller N keeps the nearest of the selection.
        assert_eq!(ids(select(&ego, Some(2), &v, 3)), [40, 10, 30]);
    }
}
