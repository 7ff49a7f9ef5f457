//! Ensemble member 0's DHC-style `Environment.step(actions)` (spec §4.7): the network's greedy
//! actions, no Q priorities, no masking.
//!
//! 1. Movers are the agents with action ≠ stay; `next = pos + move`.
//! 2. Movers going off the map or onto an obstacle stay.
//! 3. Swaps (scan movers in order, restart after each fix): both stay.
//! 4. Shared cells (scan, restart): if all sharers move, the lowest index keeps its move and the
//!    rest stay; if a non-mover holds the cell, every mover stays.
//!
//! The reference's swap scan tests `if target_agent_id:` on a NumPy index array, so a target
//! agent 0 reads as "no agent" (NumPy < 2.2). This changes nothing: a swap needs both partners to
//! be movers, agent 0 is then the first mover of every scan, and its own scan finds the swap
//! (its target is the other agent, whose index is not 0) before the scan can reach the partner.
//! Non-movers have `next == pos`, so they are never in a swap. Hence the plain test is exact.

use crate::grid::{Action, Grid, Pos};
use crate::strategies::{shared_cells_stay, swaps_stay, Movers, Occupancy};

/// What the plain step did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PlainReport {
    /// Asked to move but kept its cell.
    pub forced_stay: Vec<bool>,
}

/// One `Environment.step`: writes the positions after the step into `next`. The environment
/// stores the *requested* `actions` as the next `last_act`, not the executed moves (quirk 8).
pub fn plain_step(
    grid: &Grid,
    pos: &[Pos],
    actions: &[Action],
    next: &mut Vec<Pos>,
    report: &mut PlainReport,
) {
    let n = pos.len();
    assert_eq!(actions.len(), n, "one action per agent");
    report.forced_stay.clear();
    report.forced_stay.resize(n, false);
    next.clear();
    next.extend(pos.iter().zip(actions).map(|(&p, &a)| p.step(a)));

    let mut movers = Movers::default();
    movers.reset(n, |a| actions[a] != Action::Stay);
    for a in 0..n {
        if movers.contains(a) && !grid.is_free(next[a]) {
            next[a] = pos[a];
            movers.flag[a] = false;
            report.forced_stay[a] = true;
        }
    }
    movers.compact();

    let mut occ = Occupancy::new(grid);
    occ.fill(grid, pos);
    swaps_stay(&occ, pos, next, &mut movers, &mut report.forced_stay);
    shared_cells_stay(&occ, pos, next, &mut movers, &mut report.forced_stay);
}

#[cfg(test)]
mod tests {
    use super::*;
    use Action::*;

    fn p(r: i32, c: i32) -> Pos {
        Pos::new(r, c)
    }

    fn run(grid: &Grid, pos: &[Pos], actions: &[Action]) -> (Vec<Pos>, Vec<bool>) {
        let (mut next, mut rep) = (Vec::new(), PlainReport::default());
        plain_step(grid, pos, actions, &mut next, &mut rep);
        (next, rep.forced_stay)
    }

    #[test]
    fn off_map_and_obstacle_stay() {
        // row 0: . @
        let g = Grid::new(1, 2, vec![false, true]);
        let (next, forced) = run(&g, &[p(0, 0)], &[Up]);
        assert_eq!((next, forced), (vec![p(0, 0)], vec![true]));
        let (next, forced) = run(&g, &[p(0, 0)], &[Right]);
        assert_eq!((next, forced), (vec![p(0, 0)], vec![true]));
        let (next, forced) = run(&g, &[p(0, 0)], &[Stay]);
        assert_eq!((next, forced), (vec![p(0, 0)], vec![false]));
    }

    #[test]
    fn swap_both_stay_including_agent_zero() {
        let g = Grid::open(1, 3);
        // Agent 0 swaps with agent 1 (the reference's `if target_agent_id:` blind spot for 0).
        let (next, forced) = run(&g, &[p(0, 1), p(0, 0)], &[Left, Right]);
        assert_eq!((next, forced), (vec![p(0, 1), p(0, 0)], vec![true, true]));
        let (next, _) = run(&g, &[p(0, 2), p(0, 0), p(0, 1)], &[Stay, Right, Left]);
        assert_eq!(next, vec![p(0, 2), p(0, 0), p(0, 1)]);
    }

    #[test]
    fn shared_cell_lowest_index_moves() {
        let g = Grid::open(3, 3);
        let pos = [p(1, 2), p(0, 1), p(1, 0)];
        let (next, forced) = run(&g, &pos, &[Left, Down, Right]);
        assert_eq!(next, vec![p(1, 1), p(0, 1), p(1, 0)]);
        assert_eq!(forced, vec![false, true, true]);
    }

    #[test]
    fn non_moving_occupant_sends_movers_back() {
        let g = Grid::open(3, 3);
        let pos = [p(1, 1), p(0, 1), p(1, 0)];
        let (next, forced) = run(&g, &pos, &[Stay, Down, Right]);
        assert_eq!(next, pos.to_vec());
        assert_eq!(forced, vec![false, true, true]);
    }

    #[test]
    fn cascades_and_following() {
        // 1×3, a line moving right: the head (2) would leave the map and stays, so 1 now shares
        // 2's cell and goes back, and then 0 shares 1's cell and goes back.
        let g = Grid::open(1, 3);
        let pos = [p(0, 0), p(0, 1), p(0, 2)];
        let (next, forced) = run(&g, &pos, &[Right, Right, Right]);
        assert_eq!(next, pos.to_vec());
        assert_eq!(forced, vec![true, true, true]);
        // Without the blocked head the whole line follows, and a rotation is fine too.
        let g = Grid::open(1, 4);
        let (next, _) = run(&g, &pos, &[Right, Right, Right]);
        assert_eq!(next, vec![p(0, 1), p(0, 2), p(0, 3)]);
        let g = Grid::open(2, 2);
        let pos = [p(0, 0), p(0, 1), p(1, 1), p(1, 0)];
        let (next, forced) = run(&g, &pos, &[Right, Down, Left, Up]);
        assert_eq!(next, vec![p(0, 1), p(1, 1), p(1, 0), p(0, 0)]);
        assert_eq!(forced, vec![false; 4]);
        // A swap sends 1 back, and 2 (following 1 into its old cell) must go back too.
        let g = Grid::open(1, 4);
        let pos = [p(0, 0), p(0, 1), p(0, 2)];
        let (next, forced) = run(&g, &pos, &[Right, Left, Left]);
        assert_eq!(next, pos.to_vec());
        assert_eq!(forced, vec![true, true, true]);
    }
}
