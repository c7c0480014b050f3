//! The frame geometry of the pipeline, in one place: the road frame of `tracks` (x along the
//! road, y to the left, metres) and the agent-centric frame of a window or a risk pair (origin
//! at the agent, +x along its heading, +y to its left), on nalgebra's [`Isometry2`] and
//! [`Rotation2`].
//!
//! The arithmetic is exactly the scalar form it replaces (a road-frame vector `(x, y)` goes to
//! `(c x + s y, -s x + c y)` with `c, s` the cosine and sine of the heading, a position is first
//! taken relative to the origin), so the windows and the risk features keep every bit.
//!
//! ```
//! use rhp_schemas::geometry::AgentFrame;
//! // An agent at (10, 5) heading +y (90 degrees): a point 2 m further along +y is 2 m ahead.
//! let frame = AgentFrame::new(10.0, 5.0, std::f64::consts::FRAC_PI_2);
//! let (x, y) = frame.point(10.0, 7.0);
//! assert!((x - 2.0).abs() < 1e-12 && y.abs() < 1e-12);
//! // Facing +y, the road's -x is the agent's left (+y of its frame).
//! let (vx, vy) = frame.vector(-1.0, 0.0);
//! assert!(vx.abs() < 1e-12 && (vy - 1.0).abs() < 1e-12);
//! ```
use nalgebra::{Isometry2, Point2, Rotation2, Vector2};

/// The agent-centric frame of an agent at a road-frame position and heading: the agent's pose
/// as an isometry of the road frame, whose inverse maps road-frame points and vectors into the
/// agent's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentFrame {
    /// The agent's pose in the road frame (translation: its position; rotation: its heading).
    pose: Isometry2<f64>,
}

impl AgentFrame {
    /// The frame of an agent at `(x, y)` (road frame, m) heading `heading` (rad from +x).
    pub fn new(x: f64, y: f64, heading: f64) -> Self {
        AgentFrame {
            pose: Isometry2::new(Vector2::new(x, y), heading),
        }
    }

    /// The frame of an agent heading `heading` at the road frame's origin: for vectors only
    /// (relative positions, velocities), where the origin does not matter.
    pub fn heading(heading: f64) -> Self {
        Self::new(0.0, 0.0, heading)
    }

    /// A road-frame position `(x, y)` (m) in the agent's frame.
    #[inline]
    pub fn point(&self, x: f64, y: f64) -> (f64, f64) {
        let p = self.pose.inverse_transform_point(&Point2::new(x, y));
        (p.x, p.y)
    }

    /// A road-frame vector `(x, y)` (a velocity, an acceleration, a difference of positions)
    /// in the agent's frame.
    #[inline]
    pub fn vector(&self, x: f64, y: f64) -> (f64, f64) {
        let v = self.pose.inverse_transform_vector(&Vector2::new(x, y));
        (v.x, v.y)
    }

    /// An agent-frame position `(x, y)` (m) in the road frame (the inverse of [`Self::point`]).
    #[inline]
    pub fn road_point(&self, x: f64, y: f64) -> (f64, f64) {
        let p = self.pose.transform_point(&Point2::new(x, y));
        (p.x, p.y)
    }

    /// The rotation from road-frame vectors to agent-frame ones, `R(-heading)`, as a matrix
    /// (for callers that apply it to many vectors at once or compose it with other maps).
    pub fn to_agent(&self) -> Rotation2<f64> {
        self.pose.rotation.inverse().to_rotation_matrix()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scalar form the module replaced, bit for bit: `(c x + s y, -s x + c y)` after
    /// subtracting the origin, with `c = cos h` and `s = sin h`.
    fn scalar(o: (f64, f64), h: f64, x: f64, y: f64) -> (f64, f64) {
        let (c, s) = (h.cos(), h.sin());
        let (x, y) = (x - o.0, y - o.1);
        (c * x + s * y, -s * x + c * y)
    }

    /// Every point, vector and matrix entry equals the scalar form to the bit, over headings
    /// in every quadrant, values of every magnitude and both signs.
    #[test]
    fn equals_the_scalar_form_bit_for_bit() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            // xorshift64*: a fixed, dependency-free stream of test values.
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let u = state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
            u as f64 / (1u64 << 53) as f64
        };
        let pi = std::f64::consts::PI;
        // Signed zeros and axis-aligned headings, where an operation order could flip a sign.
        let mut cases: Vec<(f64, (f64, f64), f64, f64)> = Vec::new();
        for h in [0.0, -0.0, pi / 2.0, -pi / 2.0, pi, -pi] {
            for x in [0.0, -0.0, 1.5, -1.5] {
                for y in [0.0, -0.0, 2.5, -2.5] {
                    cases.push((h, (0.0, 0.0), x, y));
                    cases.push((h, (x, y), x, y));
                }
            }
        }
        for _ in 0..20_000 {
            let h = (next() - 0.5) * 4.0 * pi;
            let scale = 10f64.powf(next() * 6.0 - 2.0);
            let o = ((next() - 0.5) * 800.0, (next() - 0.5) * 40.0);
            cases.push((h, o, (next() - 0.5) * scale, (next() - 0.5) * scale));
        }
        for (h, o, x, y) in cases {
            let frame = AgentFrame::new(o.0, o.1, h);
            let bits = |p: (f64, f64)| (p.0.to_bits(), p.1.to_bits());
            assert_eq!(
                bits(frame.point(x, y)),
                bits(scalar(o, h, x, y)),
                "{h} {x} {y}"
            );
            assert_eq!(
                bits(frame.vector(x, y)),
                bits(scalar((0.0, 0.0), h, x, y)),
                "{h} {x} {y}"
            );
            assert_eq!(
                bits(AgentFrame::heading(h).vector(x, y)),
                bits(frame.vector(x, y))
            );
            let m = frame.to_agent();
            let (c, s) = (h.cos(), h.sin());
            let entries = [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]].map(f64::to_bits);
            assert_eq!(entries, [c, s, -s, c].map(f64::to_bits), "{h}");
        }
    }

    /// `road_point` is the inverse of `point`, and it is the rotation by the heading plus the
    /// origin computed independently.
    #[test]
    fn road_point_inverts_point() {
        for (k, h) in [0.0, 0.3, -1.2, 2.9, std::f64::consts::FRAC_PI_2]
            .iter()
            .enumerate()
        {
            let f = AgentFrame::new(12.5, -3.25, *h);
            let (px, py) = (4.0 + k as f64, -1.5);
            let (rx, ry) = f.road_point(px, py);
            let (c, s) = (h.cos(), h.sin());
            assert!((rx - (12.5 + c * px - s * py)).abs() < 1e-12);
            assert!((ry - (-3.25 + s * px + c * py)).abs() < 1e-12);
            let (bx, by) = f.point(rx, ry);
            assert!((bx - px).abs() < 1e-12 && (by - py).abs() < 1e-12);
        }
    }
}
