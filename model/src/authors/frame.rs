//! The authors' outputs in this project's conventions: their raw axes and feet to the window's
//! agent frame (origin at the ego's t0 position, x along its t0 heading) and metres.
use super::inputs::AxisSigns;
use super::{FT, MODES};
use rhp_schemas::features::FUTURE_STEPS;
use rhp_schemas::geometry::AgentFrame;

/// One window's prediction in this project's conventions: agent frame (origin at the ego's
/// t0 position, x along its t0 heading), metres.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePrediction {
    /// Per mode: 25 positions (m).
    pub mu: Vec<Vec<[f64; 2]>>,
    /// Per mode and step: (sigma_x, sigma_y, rho) of the effective Gaussian (m).
    pub spread: Vec<Vec<[f32; 3]>>,
    /// Mode probabilities.
    pub probability: Vec<f64>,
}

/// Converts one window of the network's output (`traj` `[6, 25, 7]` and `prob` `[6]`,
/// row-major) to the agent frame of heading `heading` (rad, road frame) given the raw-axis
/// signs of its road.
///
/// Positions: their (y, x) feet offsets from the ego's t0 position -> road frame
/// (`X = sx * x`, `Y = sy * y`) -> rotated by `-heading`. The spread is that of the Gaussian
/// their loss trains: the sigma channel is a log-std to it (std = `exp(min(sigma, 5))` feet),
/// rotated with the same map.
pub fn to_agent_frame(
    traj: &[f32],
    prob: &[f32],
    signs: AxisSigns,
    heading: f64,
) -> FramePrediction {
    // M = R(-heading) * diag(sx, sy).
    let r = AgentFrame::heading(heading).to_agent();
    let m = [
        [r[(0, 0)] * signs.sx, r[(0, 1)] * signs.sy],
        [r[(1, 0)] * signs.sx, r[(1, 1)] * signs.sy],
    ];
    let mut out = FramePrediction {
        mu: Vec::with_capacity(MODES),
        spread: Vec::with_capacity(MODES),
        probability: prob.iter().map(|p| *p as f64).collect(),
    };
    for k in 0..MODES {
        let mut mu = Vec::with_capacity(FUTURE_STEPS);
        let mut spread = Vec::with_capacity(FUTURE_STEPS);
        for t in 0..FUTURE_STEPS {
            let v = &traj[(k * FUTURE_STEPS + t) * 7..(k * FUTURE_STEPS + t + 1) * 7];
            let (dy, dx) = (v[0] as f64 * FT, v[1] as f64 * FT);
            mu.push([m[0][0] * dx + m[0][1] * dy, m[1][0] * dx + m[1][1] * dy]);
            let std = |sigma: f32| (sigma as f64).min(5.0).exp() * FT;
            let (sy, sx, rho) = (std(v[2]), std(v[3]), v[4] as f64);
            let cov = [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]];
            // M cov M^T.
            let mc = |i: usize, j: usize| m[i][0] * cov[0][j] + m[i][1] * cov[1][j];
            let r = |i: usize, j: usize| mc(i, 0) * m[j][0] + mc(i, 1) * m[j][1];
            let (a, b, d) = (r(0, 0), r(0, 1), r(1, 1));
            let (sa, sd) = (a.sqrt(), d.sqrt());
            spread.push([sa as f32, sd as f32, (b / (sa * sd)) as f32]);
        }
        out.mu.push(mu);
        out.spread.push(spread);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::authors::AuthorsDataset;

    /// highD direction 1 (raw x decreasing): a raw offset of -10 ft in x is 3.048 m ahead;
    /// raw +y (down) is to the driver's left there. The spread rotates with it.
    #[test]
    fn agent_frame_of_a_direction_one_window() {
        let mut traj = vec![0f32; MODES * FUTURE_STEPS * 7];
        traj[0] = 2.0; // dy ft
        traj[1] = -10.0; // dx ft
        traj[2] = 0.0; // log-std y: 1 ft
        traj[3] = (2f32).ln(); // log-std x: 2 ft
        traj[4] = 0.25;
        let prob = [1.0 / 6.0; 6];
        let signs = AxisSigns::of(AuthorsDataset::HighD, 1);
        let p = to_agent_frame(&traj, &prob, signs, 0.0);
        assert!((p.mu[0][0][0] - 3.048).abs() < 1e-9);
        assert!((p.mu[0][0][1] - 0.6096).abs() < 1e-9);
        let [sx, sy, rho] = p.spread[0][0];
        assert!((sx as f64 - 2.0 * FT).abs() < 1e-6 && (sy as f64 - FT).abs() < 1e-6);
        // Only x flips on direction 1: the correlation changes sign.
        assert!((rho + 0.25).abs() < 1e-6);
        // A quarter-turn heading swaps the axes.
        let q = to_agent_frame(
            &traj,
            &prob,
            AxisSigns { sx: 1.0, sy: 1.0 },
            std::f64::consts::FRAC_PI_2,
        );
        assert!((q.mu[0][0][0] - 0.6096).abs() < 1e-9 && (q.mu[0][0][1] - 3.048).abs() < 1e-9);
    }
}
