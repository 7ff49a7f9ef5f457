//! Q-priority conflict resolution: the reference's `Environment.conflict_checker` (spec §4.4).
//!
//! "Re-choose b" below means: `Q[b][act[b]] = −∞`, `act[b] = argmax(Q[b])` (first maximum, a row
//! of only −∞ gives 0 = up), `next[b] = pos[b] + move(act[b])`. The new move is not checked
//! against the map when it is chosen. `moving` is the ordered list of agents with `act != stay`
//! after phase A; every scan walks it from the start and **restarts from the start after each
//! fix**, as the reference's `while not no_conflict: for ...: ... break` loops do.
//!
//! - A: static masking, agents in index order.
//! - B: `moving`, `next = pos + move(act)`.
//! - C: swaps by Q, no pass limit (see [`Stuck`]).
//! - D: vertex conflicts by Q, at most [`VERTEX_PASS_LIMIT`] passes.
//! - E: off-map/obstacle targets → stay; agents whose act is stay leave `moving`.
//! - F: remaining swaps → both stay.
//! - G: (only if a cell is still shared) remaining vertex conflicts → lowest index moves.
//!
//! Every scan pass is O(N): "who stands on `next[a]`" and "who else aims at `next[a]`" are
//! answered in O(1) by a cell → agent index of the current positions (`Occupancy`), because any
//! agent aiming at a cell stands on it or next to it.

use std::fmt;

use crate::grid::{Action, Grid, Pos};
use crate::strategies::{
    argmax, has_shared_cell, shared_cells_stay, swaps_stay, Movers, Occupancy,
};

/// One agent's five Q-values in network action order (up, down, left, right, stay).
pub type QRow = [f32; 5];

/// Phase D's pass limit (`MAX_ITERS` in `conflict_checker`).
pub const VERTEX_PASS_LIMIT: usize = 100;

/// What one resolution did, per agent and in total.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ResolveReport {
    /// Re-chosen at least once in phase A, C or D.
    pub rechosen: Vec<bool>,
    /// Sent back to its current cell in phase E, F or G.
    pub forced_stay: Vec<bool>,
    /// Re-choices made in phase C.
    pub swap_rechoices: usize,
    /// Re-choices made in phase D.
    pub vertex_rechoices: usize,
    /// Phase D stopped at its pass limit with a conflict still open (phases E–G settled it).
    pub vertex_pass_cap_hit: bool,
}

impl ResolveReport {
    fn reset(&mut self, n: usize) {
        self.rechosen.clear();
        self.rechosen.resize(n, false);
        self.forced_stay.clear();
        self.forced_stay.resize(n, false);
        self.swap_rechoices = 0;
        self.vertex_rechoices = 0;
        self.vertex_pass_cap_hit = false;
    }
}

/// The reference would never terminate (quirk 2): phase C re-chose `agent` without changing its
/// Q row or its action, so every later scan repeats the same conflict forever.
///
/// Why this test is exact. Phase C's state is `(act, Q, next)` (`moving` does not change in C, and
/// `next[b] = pos[b] + move(act[b])` holds for every agent throughout C). A scan is a
/// deterministic function of that state: it finds the first conflict in `moving` order and
/// re-chooses one agent `b`. If that re-choice leaves `Q[b]` and `act[b]` as they were (the masked
/// entry was already −∞ and the argmax is unchanged, which happens exactly when `Q[b]` is all −∞
/// and `act[b]` is 0 = up), the state after the fix equals the state before the scan, so the next
/// scan finds the same conflict and the loop never ends: the reference hangs. Conversely, every
/// other re-choice either masks an entry that was not −∞ (the count of such entries, at most
/// 5N, only falls), or masks an already −∞ entry while changing the action; after that
/// `act[b] = argmax(Q[b])` points at a non-−∞ entry, so `b`'s next re-choice masks one, unless
/// the row is all −∞, in which case `act[b] = 0` and `b`'s next re-choice is the unchanged kind.
/// So at most 5N + (5N + N) re-choices happen before C either ends or meets an unchanged
/// re-choice: detecting that re-choice decides termination exactly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stuck {
    pub agent: usize,
    pub phase: &'static str,
}

impl fmt::Display for Stuck {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "conflict resolution phase {} cannot terminate (agent {} re-chose without any change; the reference loops forever here)",
            self.phase, self.agent
        )
    }
}

impl std::error::Error for Stuck {}

/// Reusable buffers for [`Resolver::resolve`].
#[derive(Clone, Debug)]
pub struct Resolver {
    occ: Occupancy,
    movers: Movers,
    seen: Vec<u32>,
    seen_gen: u32,
}

/// Re-choose `b`: mask its current action, take the first best remaining one. Returns whether the
/// call changed nothing (the masked entry was already −∞ and the action stayed).
#[inline]
fn rechoose(b: usize, pos: &[Pos], act: &mut [Action], q: &mut [QRow], next: &mut [Pos]) -> bool {
    let old = act[b];
    let was_neg_inf = q[b][old.index()] == f32::NEG_INFINITY;
    q[b][old.index()] = f32::NEG_INFINITY;
    act[b] = Action::from_index(argmax(&q[b]));
    next[b] = pos[b].step(act[b]);
    was_neg_inf && act[b] == old
}

impl Resolver {
    pub fn new(grid: &Grid, num_agents: usize) -> Resolver {
        Resolver {
            occ: Occupancy::new(grid),
            movers: Movers {
                list: Vec::with_capacity(num_agents),
                flag: Vec::with_capacity(num_agents),
            },
            seen: Vec::new(),
            seen_gen: 0,
        }
    }

    /// Resolves the tentative actions `act` of agents at `pos` (distinct cells on the map) with Q
    /// priorities. `act` and `q` are changed in place exactly as the reference does (masking =
    /// set −∞, argmax = first max, all −∞ → 0); the resulting next positions, distinct cells on
    /// the map, are written into `next`.
    ///
    /// `act` ends as the reference leaves its action list: phase A–D re-choices are in it, phase
    /// E–G send-backs are not. Returns [`Stuck`] where the reference never terminates.
    pub fn resolve(
        &mut self,
        grid: &Grid,
        pos: &[Pos],
        act: &mut [Action],
        q: &mut [QRow],
        next: &mut Vec<Pos>,
        report: &mut ResolveReport,
    ) -> Result<(), Stuck> {
        let n = pos.len();
        assert!(
            act.len() == n && q.len() == n,
            "pos, act and q must have one entry per agent"
        );
        report.reset(n);
        self.occ.fill(grid, pos);

        // Phase A: mask unavailable moves. The reference gives up after more than 4 maskings and
        // restores the first action; with stay never masked here that cannot happen for finite Q.
        for a in 0..n {
            if act[a] == Action::Stay {
                continue;
            }
            let initial = act[a];
            // Guard: at most 5 iterations (`count > 4` restores the first action and stops).
            let mut count = 0;
            while !grid.is_free(pos[a].step(act[a])) {
                count += 1;
                if count > 4 {
                    act[a] = initial;
                    break;
                }
                q[a][act[a].index()] = f32::NEG_INFINITY;
                act[a] = Action::from_index(argmax(&q[a]));
                report.rechosen[a] = true;
            }
        }

        // Phase B.
        next.clear();
        next.extend(pos.iter().zip(act.iter()).map(|(&p, &m)| p.step(m)));
        self.movers.reset(n, |a| act[a] != Action::Stay);

        // Phase C: swaps by Q. `t` is whoever currently stands on next[a]; an agent that re-chose
        // stay matches itself (t == a) and, the comparison being a tie, is re-chosen again
        // (quirk 1).
        // Bound: at most 11N re-choices before the scan finds no swap, or a re-choice that
        // changes nothing, which returns `Stuck` (proof at [`Stuck`]).
        'swap: loop {
            for i in 0..self.movers.list.len() {
                let a = self.movers.list[i] as usize;
                let Some(t) = self.occ.at(next[a]) else {
                    continue;
                };
                if next[t] != pos[a] {
                    continue;
                }
                debug_assert!(self.movers.contains(t));
                let b = if q[a][act[a].index()] < q[t][act[t].index()] {
                    a
                } else {
                    t
                };
                let unchanged = rechoose(b, pos, act, q, next);
                report.rechosen[b] = true;
                report.swap_rechoices += 1;
                if unchanged {
                    return Err(Stuck {
                        agent: b,
                        phase: "C",
                    });
                }
                continue 'swap;
            }
            break;
        }

        // Phase D: vertex conflicts by Q. The pass counter is checked before each pass.
        // Guard: at most VERTEX_PASS_LIMIT passes of O(N); phases E–G settle what is left.
        let mut passes = 0;
        'vertex: loop {
            passes += 1;
            if passes > VERTEX_PASS_LIMIT {
                report.vertex_pass_cap_hit = true;
                break;
            }
            for i in 0..self.movers.list.len() {
                let a = self.movers.list[i] as usize;
                let group = self.occ.group_with_next(next[a], next);
                if group.len() < 2 {
                    continue;
                }
                let ids = group.as_slice();
                if ids.iter().all(|&b| self.movers.contains(b as usize)) {
                    // Python's max over a dict in index order: replaced only by a strictly larger
                    // value, so ties go to the lowest index.
                    let value = |b: u32| q[b as usize][act[b as usize].index()];
                    let mut winner = ids[0];
                    for &b in &ids[1..] {
                        if value(b) > value(winner) {
                            winner = b;
                        }
                    }
                    for &b in ids {
                        if b != winner {
                            rechoose(b as usize, pos, act, q, next);
                            report.rechosen[b as usize] = true;
                            report.vertex_rechoices += 1;
                        }
                    }
                } else {
                    // Someone who is not moving holds (or aims at) the cell: every mover re-chooses.
                    for &b in ids {
                        if self.movers.contains(b as usize) {
                            rechoose(b as usize, pos, act, q, next);
                            report.rechosen[b as usize] = true;
                            report.vertex_rechoices += 1;
                        }
                    }
                }
                continue 'vertex;
            }
            break;
        }

        // Phase E: re-chosen moves off the map or onto an obstacle stay; re-chosen stays leave.
        for i in 0..self.movers.list.len() {
            let a = self.movers.list[i] as usize;
            if !grid.is_free(next[a]) {
                next[a] = pos[a];
                self.movers.flag[a] = false;
                report.forced_stay[a] = true;
            }
            if act[a] == Action::Stay {
                self.movers.flag[a] = false;
            }
        }
        self.movers.compact();

        // Phase F: swaps that D created → both stay.
        swaps_stay(
            &self.occ,
            pos,
            next,
            &mut self.movers,
            &mut report.forced_stay,
        );

        // Phase G, only if some cell is still shared: lowest index moves.
        if has_shared_cell(&self.occ, next, &mut self.seen, &mut self.seen_gen) {
            shared_cells_stay(
                &self.occ,
                pos,
                next,
                &mut self.movers,
                &mut report.forced_stay,
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Action::*;

    const NI: f32 = f32::NEG_INFINITY;

    fn p(r: i32, c: i32) -> Pos {
        Pos::new(r, c)
    }

    /// Greedy actions from q, then resolve. Returns (act, q, next, report).
    fn run(
        grid: &Grid,
        pos: &[Pos],
        q: &[QRow],
    ) -> (Vec<Action>, Vec<QRow>, Vec<Pos>, ResolveReport) {
        let mut act: Vec<Action> = q.iter().map(|r| Action::from_index(argmax(r))).collect();
        run_with(grid, pos, &mut act, q)
    }

    fn run_with(
        grid: &Grid,
        pos: &[Pos],
        act: &mut [Action],
        q: &[QRow],
    ) -> (Vec<Action>, Vec<QRow>, Vec<Pos>, ResolveReport) {
        let mut q = q.to_vec();
        let mut next = Vec::new();
        let mut rep = ResolveReport::default();
        let mut r = Resolver::new(grid, pos.len());
        r.resolve(grid, pos, act, &mut q, &mut next, &mut rep)
            .expect("terminates");
        (act.to_vec(), q, next, rep)
    }

    #[test]
    fn phase_a_masks_static_moves_in_q_order() {
        // 2×2 with an obstacle at (1,0); the agent at (0,0) prefers up, left, down (all blocked),
        // then right.
        let g = Grid::new(2, 2, vec![false, false, true, false]);
        let (act, q, next, rep) = run(&g, &[p(0, 0)], &[[0.9, 0.7, 0.8, 0.5, 0.1]]);
        assert_eq!(act, vec![Right]);
        assert_eq!(q[0], [NI, NI, NI, 0.5, 0.1]);
        assert_eq!(next, vec![p(0, 1)]);
        assert!(rep.rechosen[0] && !rep.forced_stay[0]);
        // Stay is never masked in phase A: when it beats the remaining moves, the agent stays.
        let (act, q, next, _) = run(&g, &[p(0, 0)], &[[0.9, 0.7, 0.8, 0.1, 0.5]]);
        assert_eq!(
            (act[0], q[0], next[0]),
            (Stay, [NI, NI, NI, 0.1, 0.5], p(0, 0))
        );
    }

    #[test]
    fn swap_lower_q_rechooses_and_follows() {
        let g = Grid::open(1, 3);
        // 0 → right (0.9), 1 → left (0.5), second best right (0.3): 1 loses and moves on; 0 follows.
        let q = [[0.0, 0.0, 0.0, 0.9, 0.1], [0.0, 0.0, 0.5, 0.3, 0.1]];
        let (act, q, next, rep) = run(&g, &[p(0, 0), p(0, 1)], &q);
        assert_eq!(act, vec![Right, Right]);
        assert_eq!(q[1], [0.0, 0.0, NI, 0.3, 0.1]);
        assert_eq!(next, vec![p(0, 1), p(0, 2)]);
        assert_eq!(rep.swap_rechoices, 1);
        // Now the scanning agent (0) has the lower Q: 0 is re-chosen. Right masked → stay (0.1)
        // → matches itself → stay masked → up (first of the 0.0s), off the map. E resets 0, and G
        // then sends 1 back because it aims at 0's cell.
        let q = [[0.0, 0.0, 0.0, 0.4, 0.1], [0.0, 0.0, 0.5, 0.3, 0.1]];
        let (act, q, next, rep) = run(&g, &[p(0, 0), p(0, 1)], &q);
        assert_eq!(act, vec![Up, Left]);
        assert_eq!(q[0], [0.0, 0.0, 0.0, NI, NI]);
        assert_eq!(next, vec![p(0, 0), p(0, 1)]);
        assert_eq!(rep.swap_rechoices, 2);
        assert_eq!(rep.forced_stay, vec![true, true]);
    }

    #[test]
    fn swap_tie_goes_against_the_target() {
        let g = Grid::open(1, 3);
        // Equal Q: the scanning agent (0) keeps its move, its target (1) is re-chosen.
        let q = [[0.0, 0.0, 0.0, 0.5, 0.1], [0.0, 0.0, 0.5, 0.3, 0.1]];
        let (act, _, next, _) = run(&g, &[p(0, 0), p(0, 1)], &q);
        assert_eq!(act, vec![Right, Right]);
        assert_eq!(next, vec![p(0, 1), p(0, 2)]);
        // Same with the agents' places exchanged: agent 0 still scans first and wins the tie.
        let q = [[0.0, 0.0, 0.5, 0.0, 0.1], [0.0, 0.0, 0.1, 0.5, 0.1]];
        let (act, q2, next, _) = run(&g, &[p(0, 1), p(0, 0)], &q);
        assert_eq!(act, vec![Left, Left]);
        // 1's right is masked; left (0.1, first of the two 0.1s) leaves the map → E resets 1 and
        // G sends 0 back, as it aims at 1's cell.
        assert_eq!(q2[1], [0.0, 0.0, 0.1, NI, 0.1]);
        assert_eq!(next, vec![p(0, 1), p(0, 0)]);
    }

    /// Quirk 1, the spec's 3×3 example: the swap loser with Q = [0.1, 0.2, 0, 5, 4] first re-chooses
    /// stay, then matches itself, loses the tie against itself and moves down.
    #[test]
    fn swap_loser_cannot_stay() {
        let g = Grid::open(3, 3);
        let pos = [p(1, 1), p(1, 2)];
        let q = [[0.1, 0.2, 0.0, 5.0, 4.0], [0.0, 0.0, 9.0, 0.0, 0.0]];
        let (act, q, next, rep) = run(&g, &pos, &q);
        assert_eq!(act, vec![Down, Left]);
        assert_eq!(q[0], [0.1, 0.2, 0.0, NI, NI]);
        assert_eq!(next, vec![p(2, 1), p(1, 1)]);
        assert_eq!(rep.swap_rechoices, 2);
        assert_eq!(rep.forced_stay, vec![false, false]);
    }

    #[test]
    fn vertex_conflict_winner_by_q_ties_to_lowest_index() {
        let g = Grid::open(3, 3);
        // Three agents aim at the centre; second choice is stay for all.
        let pos = [p(0, 1), p(1, 0), p(1, 2)];
        let q = [
            [0.0, 0.7, 0.0, 0.0, 0.5],
            [0.0, 0.0, 0.0, 0.6, 0.5],
            [0.0, 0.0, 0.8, 0.0, 0.5],
        ];
        let (act, _, next, rep) = run(&g, &pos, &q);
        assert_eq!(act, vec![Stay, Stay, Left]);
        assert_eq!(next, vec![p(0, 1), p(1, 0), p(1, 1)]);
        assert_eq!(rep.vertex_rechoices, 2);
        // All equal: agent 0 wins.
        let q = [
            [0.0, 0.7, 0.0, 0.0, 0.5],
            [0.0, 0.0, 0.0, 0.7, 0.5],
            [0.0, 0.0, 0.7, 0.0, 0.5],
        ];
        let (act, _, next, _) = run(&g, &pos, &q);
        assert_eq!(act, vec![Down, Stay, Stay]);
        assert_eq!(next, vec![p(1, 1), p(1, 0), p(1, 2)]);
        // Ties between 1 and 2 above a lower 0: agent 1 wins.
        let q = [
            [0.0, 0.6, 0.0, 0.0, 0.5],
            [0.0, 0.0, 0.0, 0.7, 0.5],
            [0.0, 0.0, 0.7, 0.0, 0.5],
        ];
        let (act, _, _, _) = run(&g, &pos, &q);
        assert_eq!(act, vec![Stay, Right, Stay]);
    }

    #[test]
    fn non_moving_occupant_makes_every_mover_rechoose() {
        let g = Grid::open(3, 3);
        // Agent 2 stays in the centre; 0 and 1 aim at it with high Q. Both re-choose: 0 goes left
        // (free), 1's second choice is stay.
        let pos = [p(0, 1), p(1, 0), p(1, 1)];
        let q = [
            [0.0, 0.9, 0.5, 0.0, 0.1],
            [0.0, 0.0, 0.0, 0.9, 0.5],
            [0.0, 0.0, 0.0, 0.0, 1.0],
        ];
        let (act, q, next, rep) = run(&g, &pos, &q);
        assert_eq!(act, vec![Left, Stay, Stay]);
        assert_eq!(q[0][1], NI);
        assert_eq!(q[1][3], NI);
        assert_eq!(next, vec![p(0, 0), p(1, 0), p(1, 1)]);
        assert_eq!(rep.vertex_rechoices, 2);
    }

    #[test]
    fn phase_d_cap_then_phase_g_lets_lowest_index_move() {
        // Agent 0's row is all −∞, so it always re-chooses "up" into the cell agent 1 wins by Q:
        // phase D spins until its 100-pass limit (exactly 100 re-choices: the counter is checked
        // before each pass). Phase G then lets the lowest index (agent 0) move, whatever its Q.
        let g = Grid::open(2, 2);
        let pos = [p(1, 0), p(0, 1)];
        let q = [[NI; 5], [0.0, 0.0, 9.0, 0.0, 0.0]];
        let (act, _, next, rep) = run(&g, &pos, &q);
        assert!(rep.vertex_pass_cap_hit);
        assert_eq!(rep.vertex_rechoices, VERTEX_PASS_LIMIT);
        assert_eq!(act, vec![Up, Left]);
        assert_eq!(next, vec![p(0, 0), p(0, 1)]);
        assert_eq!(rep.forced_stay, vec![false, true]);
    }

    #[test]
    fn phase_d_cap_with_non_mover_and_g_cascade() {
        // 2×3: agent 0 (all −∞) at (1,0) aims up at (0,0) forever against agent 1 (left, finite);
        // agent 2 at (0,2) follows agent 1 into (0,1). After the cap, G sends agent 1 back, which
        // then blocks agent 2's follow: agent 2 goes back too.
        let g = Grid::open(2, 3);
        let pos = [p(1, 0), p(0, 1), p(0, 2)];
        let q = [
            [NI; 5],
            [0.0, 0.0, 9.0, 0.0, 0.0],
            [0.0, 0.0, 9.0, 0.0, 0.0],
        ];
        let (_, _, next, rep) = run(&g, &pos, &q);
        assert!(rep.vertex_pass_cap_hit);
        assert_eq!(next, vec![p(0, 0), p(0, 1), p(0, 2)]);
        assert_eq!(rep.forced_stay, vec![false, true, true]);
        // A mover stuck against a stayer: G sends every mover back.
        let g = Grid::open(2, 1);
        let pos = [p(0, 0), p(1, 0)];
        let q = [[0.0, 0.0, 0.0, 0.0, 1.0], [NI; 5]];
        let (act, _, next, rep) = run(&g, &pos, &q);
        assert!(rep.vertex_pass_cap_hit);
        assert_eq!(act, vec![Stay, Up]);
        assert_eq!(next, pos.to_vec());
        assert_eq!(rep.forced_stay, vec![false, true]);
    }

    #[test]
    fn phase_e_resets_rechosen_moves_off_the_map() {
        // 2×1: agent 1 aims up at the stayer 0; its second choice (down) leaves the map.
        let g = Grid::open(2, 1);
        let pos = [p(0, 0), p(1, 0)];
        let q = [[0.0, 0.0, 0.0, 0.0, 1.0], [0.9, 0.8, 0.0, 0.0, 0.1]];
        let (act, q, next, rep) = run(&g, &pos, &q);
        assert_eq!(act, vec![Stay, Down]); // last_act keeps the attempted move (quirk 8)
        assert_eq!(q[1], [NI, 0.8, 0.0, 0.0, 0.1]);
        assert_eq!(next, pos.to_vec());
        assert_eq!(rep.forced_stay, vec![false, true]);
    }

    #[test]
    fn phase_f_swap_created_by_phase_d_means_both_stay() {
        // 2×2: 0 at (0,0) down (9) loses (1,0) to agent 2 (10) and re-chooses right (8) into (0,1),
        // whose occupant 1 moves left into (0,0): a swap after C has finished.
        let g = Grid::open(2, 2);
        let pos = [p(0, 0), p(0, 1), p(1, 1)];
        let q = [
            [0.0, 9.0, 0.0, 8.0, 0.0],
            [0.0, 0.0, 5.0, 0.0, 0.0],
            [0.0, 0.0, 10.0, 0.0, 0.0],
        ];
        let (act, _, next, rep) = run(&g, &pos, &q);
        assert_eq!(act, vec![Right, Left, Left]);
        assert_eq!(next, vec![p(0, 0), p(0, 1), p(1, 0)]);
        assert_eq!(rep.forced_stay, vec![true, true, false]);
        assert_eq!((rep.swap_rechoices, rep.vertex_rechoices), (0, 1));
    }

    #[test]
    fn rotations_and_following_are_allowed() {
        let g = Grid::open(2, 2);
        let pos = [p(0, 0), p(0, 1), p(1, 1), p(1, 0)];
        let mut act = vec![Right, Down, Left, Up];
        let q = [[1.0; 5]; 4];
        let (_, _, next, rep) = run_with(&g, &pos, &mut act, &q);
        assert_eq!(next, vec![p(0, 1), p(1, 1), p(1, 0), p(0, 0)]);
        assert_eq!(
            rep,
            ResolveReport {
                rechosen: vec![false; 4],
                forced_stay: vec![false; 4],
                ..Default::default()
            }
        );
        let g = Grid::open(1, 4);
        let pos = [p(0, 0), p(0, 1), p(0, 2)];
        let mut act = vec![Right, Right, Right];
        let (_, _, next, _) = run_with(&g, &pos, &mut act, &[[1.0; 5]; 3]);
        assert_eq!(next, vec![p(0, 1), p(0, 2), p(0, 3)]);
    }

    /// An agent hemmed in by four neighbours that all want its cell: it loses every swap, then
    /// its own stay (quirk 1), its row is all −∞, "up" is re-chosen without any change → the
    /// reference loops forever; we report it.
    #[test]
    fn endless_phase_c_is_detected() {
        let g = Grid::open(3, 3);
        let pos = [p(1, 1), p(0, 1), p(1, 0), p(2, 1), p(1, 2)];
        let q = [
            [0.5, 0.4, 0.3, 0.2, 0.1],
            [0.0, 0.9, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.9, 0.0],
            [0.9, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.9, 0.0, 0.0],
        ];
        let mut act: Vec<Action> = q.iter().map(|r| Action::from_index(argmax(r))).collect();
        let mut qm = q.to_vec();
        let (mut next, mut rep) = (Vec::new(), ResolveReport::default());
        let mut r = Resolver::new(&g, 5);
        let err = r
            .resolve(&g, &pos, &mut act, &mut qm, &mut next, &mut rep)
            .unwrap_err();
        assert_eq!(
            err,
            Stuck {
                agent: 0,
                phase: "C"
            }
        );
        // up→down→left→right→stay→(self) up→up: six re-choices, the last one a no-op.
        assert_eq!(rep.swap_rechoices, 6);
        assert_eq!(qm[0], [NI; 5]);
        assert_eq!(act[0], Up);
        // With one neighbour missing the agent escapes through the gap: no hang.
        let pos4 = &pos[..4];
        let mut act: Vec<Action> = q[..4]
            .iter()
            .map(|r| Action::from_index(argmax(r)))
            .collect();
        let mut qm = q[..4].to_vec();
        r.resolve(&g, pos4, &mut act, &mut qm, &mut next, &mut rep)
            .unwrap();
        assert_eq!(act[0], Right);
        assert_eq!(next[0], p(1, 2));
    }

    #[test]
    fn buffers_are_reused_across_calls_and_grids() {
        let g = Grid::open(1, 3);
        let mut r = Resolver::new(&g, 2);
        let (mut next, mut rep) = (Vec::new(), ResolveReport::default());
        for _ in 0..3 {
            let mut act = vec![Right, Left];
            let mut q = vec![[0.0, 0.0, 0.0, 0.9, 0.1], [0.0, 0.0, 0.5, 0.3, 0.1]];
            r.resolve(
                &g,
                &[p(0, 0), p(0, 1)],
                &mut act,
                &mut q,
                &mut next,
                &mut rep,
            )
            .unwrap();
            assert_eq!(next, vec![p(0, 1), p(0, 2)]);
        }
        let g2 = Grid::open(2, 2);
        let mut act = vec![Down];
        r.resolve(
            &g2,
            &[p(0, 0)],
            &mut act,
            &mut [[0.0, 1.0, 0.0, 0.0, 0.0]],
            &mut next,
            &mut rep,
        )
        .unwrap();
        assert_eq!(next, vec![p(1, 0)]);
        assert_eq!(rep.rechosen, vec![false]);
    }
}
