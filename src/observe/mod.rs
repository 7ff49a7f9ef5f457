//! Observations: what each agent sees, exactly as the reference builds it (spec §2).
//!
//! Every agent gets a 6×9×9 float32 view centred on itself: other agents (own cell forced to 0),
//! obstacles (off-map cells read as free, quirk Q4), and four "this neighbour is strictly closer
//! to my goal" bits. The bits depend only on the static map and the goal, so they are computed
//! once per instance ([`GoalFields`]) and shared read-only by every ensemble member.

pub mod distance;

use std::sync::Arc;

use rayon::prelude::*;

use crate::grid::{Grid, Pos};
use distance::{bfs_distances, UNREACHABLE};

/// Half-side of the field of view.
pub const FOV_RADIUS: i32 = 4;
/// Side of the field of view.
pub const FOV: usize = 9;
/// Observation channels: agents, obstacles, heuristic up/down/left/right.
pub const CHANNELS: usize = 6;
/// Floats per agent observation.
pub const OBS_LEN: usize = CHANNELS * FOV * FOV;

/// Per-goal BFS distances and heuristic bits for every agent. They depend only on the static map
/// and the goals, so one value serves every ensemble member and every re-plan with new starts.
///
/// Memory: five bytes per (agent, cell) — 1000 agents on a 161×63 map take about 50 MB.
#[derive(Debug)]
pub struct GoalFields {
    grid: Arc<Grid>,
    /// `bits[agent * cells + cell]`: bit 0 up, 1 down, 2 left, 3 right.
    bits: Vec<u8>,
    /// `dist[agent * cells + cell]`: shortest distance to the agent's goal.
    dist: Vec<u32>,
    num_agents: usize,
}

impl GoalFields {
    /// Runs one BFS per goal (in parallel).
    pub fn new(grid: Arc<Grid>, goals: &[Pos]) -> GoalFields {
        let cells = grid.len();
        let per_agent: Vec<(Vec<u8>, Vec<u32>)> = goals
            .par_iter()
            .map(|&g| {
                let dist = bfs_distances(&grid, g);
                (direction_bits(&grid, &dist), dist)
            })
            .collect();
        let mut bits = Vec::with_capacity(cells * goals.len());
        let mut dist = Vec::with_capacity(cells * goals.len());
        for (b, d) in per_agent {
            bits.extend_from_slice(&b);
            dist.extend_from_slice(&d);
        }
        GoalFields {
            grid,
            bits,
            dist,
            num_agents: goals.len(),
        }
    }

    pub fn grid(&self) -> &Arc<Grid> {
        &self.grid
    }

    pub fn num_agents(&self) -> usize {
        self.num_agents
    }

    /// Shortest 4-connected distance from `p` to `agent`'s goal ([`UNREACHABLE`] if none or if
    /// `p` is off the map).
    pub fn distance(&self, agent: usize, p: Pos) -> u32 {
        if !self.grid.in_bounds(p) {
            return UNREACHABLE;
        }
        self.dist[agent * self.grid.len() + self.grid.index(p)]
    }

    /// Direction bits of `agent` at flat cell `cell`.
    #[inline]
    pub fn bits(&self, agent: usize, cell: usize) -> u8 {
        self.bits[agent * self.grid.len() + cell]
    }
}

/// The reference's strict-improvement bits: a free cell gets bit `k` when its neighbour in
/// direction `k` (up, down, left, right) is on the map and strictly closer to the goal.
pub fn direction_bits(grid: &Grid, dist: &[u32]) -> Vec<u8> {
    let (h, w) = (grid.height(), grid.width());
    let mut bits = vec![0u8; grid.len()];
    for i in 0..grid.len() {
        if grid.is_blocked_at(i) {
            continue;
        }
        let (r, c, d) = (i / w, i % w, dist[i]);
        let mut b = 0u8;
        if r > 0 && dist[i - w] < d {
            b |= 1;
        }
        if r + 1 < h && dist[i + w] < d {
            b |= 2;
        }
        if c > 0 && dist[i - 1] < d {
            b |= 4;
        }
        if c + 1 < w && dist[i + 1] < d {
            b |= 8;
        }
        bits[i] = b;
    }
    bits
}

/// Which agent stands on each cell; kept up to date by the episode loop in O(agents) per step.
#[derive(Clone, Debug)]
pub struct Occupancy {
    cell_agent: Vec<u32>,
    filled: Vec<usize>,
}

impl Occupancy {
    const EMPTY: u32 = u32::MAX;

    pub fn new(grid: &Grid) -> Occupancy {
        Occupancy {
            cell_agent: vec![Self::EMPTY; grid.len()],
            filled: Vec::new(),
        }
    }

    /// Replaces the contents with `pos` (all in bounds).
    pub fn set(&mut self, grid: &Grid, pos: &[Pos]) {
        for &c in &self.filled {
            self.cell_agent[c] = Self::EMPTY;
        }
        self.filled.clear();
        for (a, &p) in pos.iter().enumerate() {
            let c = grid.index(p);
            self.cell_agent[c] = a as u32;
            self.filled.push(c);
        }
    }

    /// The agent on flat cell `cell`, if any.
    #[inline]
    pub fn agent_at(&self, cell: usize) -> Option<usize> {
        let a = self.cell_agent[cell];
        (a != Self::EMPTY).then_some(a as usize)
    }
}

/// Writes the observations of all agents into `out` (`N × 6 × 9 × 9`, row-major), reusing its
/// allocation. `occupancy` must hold `pos`.
pub fn observe(fields: &GoalFields, pos: &[Pos], occupancy: &Occupancy, out: &mut Vec<f32>) {
    let grid = &*fields.grid;
    out.clear();
    out.resize(pos.len() * OBS_LEN, 0.0);
    const PLANE: usize = FOV * FOV;
    for (a, (&p, obs)) in pos.iter().zip(out.chunks_exact_mut(OBS_LEN)).enumerate() {
        for wr in 0..FOV {
            let r = p.row - FOV_RADIUS + wr as i32;
            if r < 0 || r as usize >= grid.height() {
                continue;
            }
            for wc in 0..FOV {
                let c = p.col - FOV_RADIUS + wc as i32;
                if c < 0 || c as usize >= grid.width() {
                    continue;
                }
                let cell = r as usize * grid.width() + c as usize;
                let k = wr * FOV + wc;
                if occupancy.agent_at(cell).is_some() && k != PLANE / 2 {
                    obs[k] = 1.0;
                }
                if grid.is_blocked_at(cell) {
                    obs[PLANE + k] = 1.0;
                    continue;
                }
                let b = fields.bits(a, cell);
                for bit in 0..4 {
                    if b & (1 << bit) != 0 {
                        obs[(2 + bit) * PLANE + k] = 1.0;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(obs: &[f32], agent: usize, ch: usize, r: usize, c: usize) -> f32 {
        obs[agent * OBS_LEN + ch * 81 + r * 9 + c]
    }

    /// 3×4 map:
    /// ```text
    /// . . . .
    /// . @ . .
    /// . . . .
    /// ```
    fn small() -> (Arc<Grid>, Vec<Pos>, Vec<Pos>) {
        let mut blocked = vec![false; 12];
        blocked[5] = true;
        (
            Arc::new(Grid::new(3, 4, blocked)),
            vec![Pos::new(0, 0), Pos::new(2, 3)],
            vec![Pos::new(2, 0), Pos::new(0, 3)],
        )
    }

    fn build() -> Vec<f32> {
        let (grid, starts, goals) = small();
        let fields = GoalFields::new(grid.clone(), &goals);
        let mut occ = Occupancy::new(&grid);
        occ.set(&grid, &starts);
        let mut out = Vec::new();
        observe(&fields, &starts, &occ, &mut out);
        out
    }

    #[test]
    fn agents_channel_hides_own_cell() {
        let obs = build();
        // Agent 0 at (0,0) sits at window (4,4); agent 1 at (2,3) is at window (6,7).
        assert_eq!(at(&obs, 0, 0, 4, 4), 0.0);
        assert_eq!(at(&obs, 0, 0, 6, 7), 1.0);
        assert_eq!(at(&obs, 1, 0, 4, 4), 0.0);
        assert_eq!(at(&obs, 1, 0, 2, 1), 1.0);
        let ones: f32 = obs[..81].iter().sum();
        assert_eq!(ones, 1.0);
    }

    #[test]
    fn obstacle_channel_reads_off_map_as_free() {
        let obs = build();
        // Obstacle (1,1) relative to agent 0 at (0,0) → window (5,5).
        assert_eq!(at(&obs, 0, 1, 5, 5), 1.0);
        // Off-map cell above the map.
        assert_eq!(at(&obs, 0, 1, 0, 0), 0.0);
        let ones: f32 = obs[81..162].iter().sum();
        assert_eq!(ones, 1.0);
    }

    #[test]
    fn heuristic_bits_are_strict_improvements() {
        let obs = build();
        // Agent 0's goal is (2,0). At (0,0) [window (4,4)] only "down" improves.
        assert_eq!(at(&obs, 0, 2, 4, 4), 0.0);
        assert_eq!(at(&obs, 0, 3, 4, 4), 1.0);
        assert_eq!(at(&obs, 0, 4, 4, 4), 0.0);
        assert_eq!(at(&obs, 0, 5, 4, 4), 0.0);
        // At (2,2) [window (6,6)] only "left" improves (up leads around the wall, no gain).
        assert_eq!(at(&obs, 0, 4, 6, 6), 1.0);
        assert_eq!(at(&obs, 0, 2, 6, 6), 0.0);
        // At (0,2) [window (4,6)]: dist 4; left (0,1) is 3 and down (1,2) is 3: two bits.
        assert_eq!(at(&obs, 0, 3, 4, 6), 1.0);
        assert_eq!(at(&obs, 0, 4, 4, 6), 1.0);
        // The goal (2,0) [window (6,4)] and the obstacle (1,1) have no bits.
        for ch in 2..6 {
            assert_eq!(at(&obs, 0, ch, 6, 4), 0.0);
            assert_eq!(at(&obs, 0, ch, 5, 5), 0.0);
        }
        // Off-map cells have no bits.
        for ch in 2..6 {
            assert_eq!(at(&obs, 0, ch, 0, 0), 0.0);
        }
    }

    #[test]
    fn unreachable_cells_have_no_bits() {
        // . @ .   goal (0,0); (0,2) is cut off.
        let grid = Arc::new(Grid::new(1, 3, vec![false, true, false]));
        let fields = GoalFields::new(grid, &[Pos::new(0, 0)]);
        assert_eq!(fields.bits(0, 2), 0);
        assert_eq!(fields.distance(0, Pos::new(0, 0)), 0);
        assert_eq!(fields.distance(0, Pos::new(0, 2)), UNREACHABLE);
    }
}
