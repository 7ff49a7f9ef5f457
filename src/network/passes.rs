//! The leave-one-out passes of selective communication (spec §3.3).
//!
//! Agent `i` is evaluated once with its own observation and once per agent `j` in its 9×9 field of
//! view with `j` erased. Passes are ordered row-major over `(i, j)`, `j` ascending, the self pass
//! at its place — the order the reference uses and the ONNX contract expects. Building them scans
//! each agent's window on the occupancy index: O(81·N), never O(N²).

use crate::grid::{Grid, Pos};
use crate::observe::{Occupancy, FOV, FOV_RADIUS};

/// Window cell of the agent itself.
pub const SELF_CELL: i64 = (FOV * FOV / 2) as i64;

#[derive(Clone, Debug, Default)]
pub struct Passes {
    /// Observer `i` of each pass.
    pub agent: Vec<i64>,
    /// Agent `j` erased in each pass (`j == i` for the self pass).
    pub other: Vec<i64>,
    /// Window cell `9·(Δrow+4) + (Δcol+4)` of `j` in `i`'s view.
    pub cell: Vec<i64>,
    /// Index of each agent's self pass.
    pub self_pass: Vec<i64>,
    scratch: Vec<(usize, i64)>,
}

impl Passes {
    pub fn len(&self) -> usize {
        self.agent.len()
    }

    pub fn is_empty(&self) -> bool {
        self.agent.is_empty()
    }

    /// Rebuilds the pass lists for agents at `pos` (`occupancy` must hold `pos`).
    pub fn build(&mut self, grid: &Grid, pos: &[Pos], occupancy: &Occupancy) {
        self.agent.clear();
        self.other.clear();
        self.cell.clear();
        self.self_pass.clear();
        for (i, &p) in pos.iter().enumerate() {
            self.scratch.clear();
            for wr in 0..FOV as i32 {
                for wc in 0..FOV as i32 {
                    let q = Pos::new(p.row - FOV_RADIUS + wr, p.col - FOV_RADIUS + wc);
                    if !grid.in_bounds(q) {
                        continue;
                    }
                    if let Some(j) = occupancy.agent_at(grid.index(q)) {
                        self.scratch.push((j, (wr * FOV as i32 + wc) as i64));
                    }
                }
            }
            self.scratch.sort_unstable_by_key(|&(j, _)| j);
            for &(j, cell) in &self.scratch {
                if j == i {
                    self.self_pass.push(self.agent.len() as i64);
                }
                self.agent.push(i as i64);
                self.other.push(j as i64);
                self.cell.push(cell);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_are_row_major_with_self_in_place() {
        let grid = Grid::open(20, 20);
        // Agents 0 and 2 see each other; agent 1 is far away.
        let pos = [Pos::new(5, 5), Pos::new(18, 18), Pos::new(3, 9)];
        let mut occ = Occupancy::new(&grid);
        occ.set(&grid, &pos);
        let mut p = Passes::default();
        p.build(&grid, &pos, &occ);
        assert_eq!(p.agent, vec![0, 0, 1, 2, 2]);
        assert_eq!(p.other, vec![0, 2, 1, 0, 2]);
        assert_eq!(p.self_pass, vec![0, 2, 4]);
        // Agent 2 seen from 0: Δ = (-2, +4) → cell 9·2 + 8 = 26; and the reverse: Δ = (2, -4).
        assert_eq!(p.cell, vec![SELF_CELL, 26, SELF_CELL, 9 * 6, SELF_CELL]);
    }
}
