//! The spatial grid around an agent that both learned baselines pool over (CS-LSTM's 13 x 3
//! grid), in the window's agent-centric frame: x along the ego's heading at t0, y to its left.
//!
//! Deo and Trivedi's grid has 13 longitudinal cells of 15 ft (4.572 m) centred on the ego and
//! three lateral cells that are *lanes*: the ego's lane and the two beside it. The windows hold
//! positions, not lanes, so here the three lateral cells are strips of one lane width
//! (3.5 m by default) centred on the agent: a neighbour is "in the left lane" when its offset to
//! the left is between half a lane and one and a half lanes. See docs/baselines.md for what this
//! changes (an ego off its lane centre, curved roads, datasets without lanes such as SHRP2).
use burn::config::Config;

/// Geometry of the pooling grid.
#[derive(Config, Debug, PartialEq)]
pub struct GridConfig {
    /// Longitudinal cells (odd: the agent's cell in the middle).
    #[config(default = 13)]
    pub cells_long: usize,
    /// Lateral cells (odd; CS-LSTM's convolutions need 3).
    #[config(default = 3)]
    pub cells_lat: usize,
    /// Length of a cell along x (m): 15 ft, as in the paper.
    #[config(default = 4.572)]
    pub cell_length_m: f64,
    /// Width of a cell along y (m): one lane.
    #[config(default = 3.5)]
    pub cell_width_m: f64,
}

impl GridConfig {
    /// Cells in the grid.
    pub fn cells(&self) -> usize {
        self.cells_long * self.cells_lat
    }

    /// Checks that the grid is odd-sized, non-empty and has positive cell sizes.
    pub fn validate(&self) -> Result<(), String> {
        let odd = |n: usize| n % 2 == 1;
        if !(odd(self.cells_long) && odd(self.cells_lat)) {
            return Err(format!(
                "the grid needs an odd number of cells each way (got {} x {})",
                self.cells_long, self.cells_lat
            ));
        }
        if !(self.cell_length_m > 0.0 && self.cell_width_m > 0.0) {
            return Err("grid cells must have a positive length and width".into());
        }
        Ok(())
    }

    /// The cell of an offset `(dx, dy)` (m, agent frame) from the grid's centre agent, or `None`
    /// outside the grid. Cells are numbered `lat * cells_long + long`, `lat` from the right
    /// (`0`: the lane to the right) and `long` from behind (`0`: the rearmost cell).
    ///
    /// ```
    /// use rhp_model::baselines::grid::GridConfig;
    /// let g = GridConfig::new();
    /// assert_eq!(g.cell(0.0, 0.0), Some(13 + 6)); // the centre agent's own cell
    /// assert_eq!(g.cell(20.0, 3.4), Some(2 * 13 + 10)); // left lane, 4 cells ahead
    /// assert_eq!(g.cell(-30.0, 0.0), None); // beyond 6.5 cells behind
    /// ```
    pub fn cell(&self, dx: f64, dy: f64) -> Option<usize> {
        let index = |d: f64, size: f64, n: usize| -> Option<usize> {
            let k = (d / size).round() + (n / 2) as f64;
            (k >= 0.0 && k < n as f64).then_some(k as usize)
        };
        let long = index(dx, self.cell_length_m, self.cells_long)?;
        let lat = index(dy, self.cell_width_m, self.cells_lat)?;
        Some(lat * self.cells_long + long)
    }

    /// Which agent fills each cell around each centre agent, as row indices into a table of
    /// `b * a` per-agent rows (row `s * a + j` for agent `j` of sample `s`) plus one zero row at
    /// index `b * a` for empty cells: `[b, centres, cells]` row-major.
    ///
    /// `xy` holds the positions `[b, a, 2]` (m) and `present` which agents are there `[b, a]`;
    /// the centres are agents `0..centres` (1: the ego only). An agent never fills its own grid,
    /// and where two agents fall into one cell the one of the lower slot wins (the nearer to
    /// the ego: the windows order neighbours nearest first), so a cell holds one vehicle as in
    /// the paper's grids. An absent centre has an empty grid.
    pub fn occupancy(
        &self,
        xy: &[f32],
        present: &[bool],
        b: usize,
        a: usize,
        centres: usize,
    ) -> Vec<i64> {
        let cells = self.cells();
        let empty = (b * a) as i64;
        let mut rows = vec![empty; b * centres * cells];
        for s in 0..b {
            for i in 0..centres {
                if !present[s * a + i] {
                    continue;
                }
                let grid = &mut rows[(s * centres + i) * cells..(s * centres + i + 1) * cells];
                let (xi, yi) = (xy[(s * a + i) * 2], xy[(s * a + i) * 2 + 1]);
                for j in (0..a).filter(|j| *j != i && present[s * a + j]) {
                    let (xj, yj) = (xy[(s * a + j) * 2], xy[(s * a + j) * 2 + 1]);
                    if let Some(c) = self.cell((xj - xi) as f64, (yj - yi) as f64)
                        && grid[c] == empty
                    {
                        grid[c] = (s * a + j) as i64;
                    }
                }
            }
        }
        rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_centred_on_the_agent_and_bounded() {
        let g = GridConfig::new();
        // Cell boundaries at half cells: 2.28 m ahead is still the centre cell, 2.29 m is not.
        assert_eq!(g.cell(2.28, 0.0), Some(19));
        assert_eq!(g.cell(2.29, 0.0), Some(20));
        assert_eq!(g.cell(0.0, -1.76), Some(6), "the right lane's strip");
        assert_eq!(g.cell(0.0, 1.74), Some(19));
        // The outermost cells reach 6.5 cells (29.7 m) and 1.5 lanes (5.25 m).
        assert_eq!(g.cell(29.6, 5.2), Some(3 * 13 - 1));
        assert_eq!(g.cell(-29.6, -5.2), Some(0));
        assert_eq!(g.cell(29.8, 0.0), None);
        assert_eq!(g.cell(0.0, 5.3), None);
        assert!(GridConfig::new().with_cells_lat(2).validate().is_err());
        assert!(GridConfig::new().validate().is_ok());
    }

    #[test]
    fn occupancy_keeps_one_vehicle_per_cell_and_skips_absent_agents() {
        let g = GridConfig::new();
        // One sample, the ego and three neighbours: slots 1 and 2 share a cell (10 m ahead),
        // slot 3 is absent.
        let xy = [0.0, 0.0, 10.0, 0.2, 9.5, -0.3, -5.0, 3.5];
        let present = [true, true, true, false];
        let rows = g.occupancy(&xy, &present, 1, 4, 1);
        assert_eq!(rows.len(), 39);
        let filled: Vec<(usize, i64)> = rows
            .iter()
            .enumerate()
            .filter(|(_, r)| **r != 4)
            .map(|(c, r)| (c, *r))
            .collect();
        assert_eq!(
            filled,
            vec![(13 + 8, 1)],
            "the lower slot wins the shared cell"
        );
        // Every agent as a centre: slot 1 sees the ego 10 m behind, in its own lane strip.
        let rows = g.occupancy(&xy, &present, 1, 4, 4);
        assert_eq!(rows[39 + 13 + 4], 0);
        assert!(rows[3 * 39..].iter().all(|r| *r == 4), "an absent centre");
    }
}
