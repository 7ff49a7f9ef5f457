//! Advanced escape policy: the reference's `Environment.advanced_escape_policy` (spec §4.5).
//!
//! Runs after the first resolution, every step while AEP is on:
//!
//! 1. eligible = not on its goal, tentative cell not its goal, and oscillating per [`History`];
//! 2. priority list `P` = agents by max Q0 descending ([`escape_priority`]);
//! 3. for k in index order (quirk 3: the reference's loop unpacks `(agent, value)` from
//!    `enumerate(P)`, so the agent is `k` and `P[k]`, an agent index, serves as a prefix length):
//!    if agent k is eligible, block the static map plus `next[P[j]]` for every `j < P[k]` (current
//!    `next`, which already holds this loop's earlier updates and can include k's own cell), run
//!    A\* of the AEP type over that map with `next` as the agent positions, and take its first move;
//!    without a path, take the best-Q0 action among the available ones in 0..4 order (stay only if
//!    k's own cell is not blocked), or keep the current cell if none is available;
//! 4. `act2` = the moves implied by `next`, then a second full resolution with a fresh copy of
//!    the **unmasked** Q0; its changes reach `next` but not `act`;
//! 5. the history is shifted and the final `next` recorded.

use std::cmp::Ordering;

use crate::grid::{Action, Grid, Pos};
use crate::strategies::argmax;
use crate::strategies::astar::{AgentObstacles, Astar};
use crate::strategies::history::History;
use crate::strategies::resolve::{QRow, ResolveReport, Resolver, Stuck};

/// What AEP did this step.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct AepReport {
    /// Eligible agents, each of which got a new tentative move (A\*, Q fallback or keep).
    pub escaped: Vec<bool>,
    /// The second resolution.
    pub second: ResolveReport,
}

/// `torch.max(q, dim=1)` of one row: NaN propagates.
fn row_max(q: &QRow) -> f32 {
    q[argmax(q)]
}

/// Descending order where NaN is largest and −0.0 equals +0.0 (as float comparison in torch).
fn descending(x: f32, y: f32) -> Ordering {
    match (x.is_nan(), y.is_nan()) {
        (true, true) => Ordering::Equal,
        (true, false) => Ordering::Less,
        (false, true) => Ordering::Greater,
        (false, false) => y.partial_cmp(&x).unwrap_or(Ordering::Equal),
    }
}

/// The escape priority list: agent indices sorted by their best Q0 value, descending.
///
/// The reference uses `torch.argsort(descending=True)`, an unstable sort, so the order of exact
/// ties is unspecified there (quirk 15). Deliberate choice here: a **stable** sort, so among equal
/// values the lower index comes first. Exact float ties between agents are rare with network Q
/// values.
pub fn escape_priority(q0: &[QRow]) -> Vec<usize> {
    let best: Vec<f32> = q0.iter().map(row_max).collect();
    let mut order: Vec<usize> = (0..q0.len()).collect();
    order.sort_by(|&a, &b| descending(best[a], best[b]));
    order
}

/// Applies AEP to the tentative positions `next` of the first resolution (see the module docs).
///
/// `act` (the action list after the first resolution) receives AEP's per-agent overrides only:
/// this is what the reference stores as `last_actions`. `next` ends as the second resolution's
/// result, and `hist` has the step recorded. Returns [`Stuck`] if the second resolution would
/// never terminate in the reference.
#[allow(clippy::too_many_arguments)]
pub fn advanced_escape(
    grid: &Grid,
    pos: &[Pos],
    goals: &[Pos],
    next: &mut Vec<Pos>,
    q0: &[QRow],
    hist: &mut History,
    act: &mut [Action],
    kind: AgentObstacles,
    astar: &mut Astar,
    resolver: &mut Resolver,
) -> Result<AepReport, Stuck> {
    let n = pos.len();
    assert!(
        goals.len() == n && next.len() == n && q0.len() == n && act.len() == n && hist.len() == n,
        "one entry per agent everywhere"
    );
    let mut report = AepReport {
        escaped: vec![false; n],
        second: ResolveReport::default(),
    };

    // Eligibility is decided from the first resolution's result, before any update.
    let eligible: Vec<bool> = (0..n)
        .map(|a| pos[a] != goals[a] && next[a] != goals[a] && hist.oscillating(a))
        .collect();
    let priority = escape_priority(q0);

    let mut blocked: Vec<Pos> = Vec::with_capacity(n);
    for a in 0..n {
        if !eligible[a] {
            continue;
        }
        // Quirk 3: agent a uses the value priority[a] as a prefix length.
        blocked.clear();
        blocked.extend(priority[..priority[a]].iter().map(|&j| next[j]));
        let first = astar.first_move(grid, &blocked, kind, next, goals, pos[a], goals[a]);
        match first {
            // A path of at least two cells (start != goal here, so Stay never comes back).
            Some(m) if m != Action::Stay => {
                act[a] = m;
                next[a] = pos[a].step(m);
            }
            _ => {
                // Q fallback over the actions whose target is on the map and not blocked.
                let mut avail = [Action::Stay; 5];
                let mut values = [0f32; 5];
                let mut len = 0;
                for m in Action::ALL {
                    let t = pos[a].step(m);
                    if grid.is_free(t) && !blocked.contains(&t) {
                        avail[len] = m;
                        values[len] = q0[a][m.index()];
                        len += 1;
                    }
                }
                if len > 0 {
                    let m = avail[argmax(&values[..len])];
                    act[a] = m;
                    next[a] = pos[a].step(m);
                } else {
                    // Nothing available: keep the current cell, leave act as it was.
                    next[a] = pos[a];
                }
            }
        }
        report.escaped[a] = true;
    }

    let mut act2: Vec<Action> = pos
        .iter()
        .zip(next.iter())
        .map(|(&p, &q)| {
            Action::between(p, q).expect("tentative cell is the current cell or a neighbour")
        })
        .collect();
    let mut q = q0.to_vec();
    resolver.resolve(grid, pos, &mut act2, &mut q, next, &mut report.second)?;
    hist.push(next);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use Action::*;

    fn p(r: i32, c: i32) -> Pos {
        Pos::new(r, c)
    }

    struct Case {
        grid: Grid,
        pos: Vec<Pos>,
        goals: Vec<Pos>,
        next: Vec<Pos>,
        act: Vec<Action>,
        q0: Vec<QRow>,
        hist: History,
    }

    impl Case {
        fn run(&mut self, kind: AgentObstacles) -> AepReport {
            let mut astar = Astar::new(&self.grid);
            let mut resolver = Resolver::new(&self.grid, self.pos.len());
            advanced_escape(
                &self.grid,
                &self.pos,
                &self.goals,
                &mut self.next,
                &self.q0,
                &mut self.hist,
                &mut self.act,
                kind,
                &mut astar,
                &mut resolver,
            )
            .expect("terminates")
        }
    }

    #[test]
    fn priority_is_stable_descending_by_best_q() {
        let q = [
            [0.1, 0.5, 0.0, 0.0, 0.0],
            [0.9, 0.0, 0.0, 0.0, 0.0],
            [0.5, 0.2, 0.0, 0.0, 0.0],
            [-0.0, 0.0, 0.0, 0.0, 0.0],
        ];
        assert_eq!(escape_priority(&q), vec![1, 0, 2, 3]);
        let q = [[0.0; 5], [-0.0; 5], [0.0; 5]];
        assert_eq!(escape_priority(&q), vec![0, 1, 2]);
    }

    #[test]
    fn eligibility_on_goal_next_goal_and_oscillation() {
        let g = Grid::open(1, 6);
        let a0 = p(0, 0); // on its goal → skipped
        let a1 = p(0, 2); // tentative cell is its goal → skipped
        let a2 = p(0, 4); // not oscillating → skipped
        let a3 = p(0, 5); // eligible (sentinel history matches)
        let osc_no = [Some(a2), Some(p(0, 3)), Some(p(0, 3)), Some(a2)];
        let mut c = Case {
            grid: g,
            pos: vec![a0, a1, a2, a3],
            goals: vec![a0, p(0, 1), p(0, 3), p(0, 3)],
            next: vec![a0, p(0, 1), a2, a3],
            act: vec![Stay, Left, Stay, Stay],
            // P = [3, 2, 1, 0], so agent 3's prefix P[3] = 0 blocks nothing.
            q0: vec![
                [0.0, 0.0, 0.0, 0.0, 0.3],
                [0.0, 0.0, 0.5, 0.0, 0.1],
                [0.0, 0.0, 0.0, 0.0, 0.7],
                [0.0, 0.0, 0.9, 0.0, 0.1],
            ],
            hist: History::from_slots(vec![[None; 4], [None; 4], osc_no, [None; 4]]),
        };
        let rep = c.run(AgentObstacles::None);
        assert_eq!(rep.escaped, vec![false, false, false, true]);
        // Agent 3's A* (agents ignored) goes left into agent 2's cell; act keeps that override...
        assert_eq!(c.act, vec![Stay, Left, Stay, Left]);
        // ...while the second resolution sends it back (stayer 2 holds the cell; its re-choice
        // with the unmasked Q0 is stay).
        assert_eq!(c.next, vec![a0, p(0, 1), a2, a3]);
        assert_eq!(rep.second.vertex_rechoices, 1);
    }

    /// Quirk 3 on a 3×5 open grid, A* type 3. Max Q0: agent 2 (0.9) > agent 0 (0.5) > agent 1
    /// (0.3), so P = [2, 0, 1]. Agent 0 blocks next[P[0]], next[P[1]] = next[2], next[0] — its
    /// own cell, so A* fails, stay is unavailable and Q0 picks down. Agent 1 blocks nothing.
    /// Agent 2 blocks next[P[0]] = its own tentative cell (1,3) and has to go around (up, by the
    /// LIFO tie-break).
    #[test]
    fn index_order_and_prefix_length_quirk() {
        let mut c = Case {
            grid: Grid::open(3, 5),
            pos: vec![p(0, 0), p(2, 0), p(1, 2)],
            goals: vec![p(0, 4), p(2, 4), p(1, 4)],
            next: vec![p(0, 0), p(2, 0), p(1, 3)],
            act: vec![Stay, Stay, Right],
            q0: vec![
                [0.1, 0.3, 0.0, 0.2, 0.5],
                [0.0, 0.0, 0.0, 0.1, 0.3],
                [0.0, 0.0, 0.0, 0.9, 0.0],
            ],
            hist: History::new(3),
        };
        let rep = c.run(AgentObstacles::None);
        assert_eq!(rep.escaped, vec![true, true, true]);
        assert_eq!(c.act, vec![Down, Right, Up]);
        assert_eq!(c.next, vec![p(1, 0), p(2, 1), p(0, 2)]);
        assert_eq!(c.hist.slots(0), [Some(p(1, 0)), None, None, None]);
        assert!(!c.hist.oscillating(0));
    }

    /// Nothing available: agent 0's own cell and its only free neighbour are in its prefix, so
    /// it keeps its cell and its action stays what the first resolution left (right). Agent 2's
    /// prefix is its own cell: Q fallback among down/left/right picks down (0.9).
    #[test]
    fn keep_position_and_q_fallback() {
        // row 0: . . .   row 1: @ . .
        let g = Grid::new(2, 3, vec![false, false, false, true, false, false]);
        let mut c = Case {
            grid: g,
            pos: vec![p(0, 0), p(1, 2), p(0, 1)],
            goals: vec![p(0, 2), p(1, 2), p(1, 1)],
            next: vec![p(0, 0), p(1, 2), p(0, 1)],
            act: vec![Right, Stay, Stay],
            q0: vec![
                [0.0, 0.0, 0.0, 0.5, 0.0],
                [0.1, 0.0, 0.0, 0.0, 0.0],
                [0.0, 0.9, 0.3, 0.1, 0.0],
            ],
            hist: History::new(3),
        };
        let rep = c.run(AgentObstacles::All);
        assert_eq!(rep.escaped, vec![true, false, true]);
        assert_eq!(c.act, vec![Right, Stay, Down]);
        assert_eq!(c.next, vec![p(0, 0), p(1, 2), p(1, 1)]);
    }

    /// P = [1, 0]: agent 0 only avoids agent 1's old tentative cell, agent 1 avoids nothing, and
    /// both A* moves enter (0,1). The second resolution (unmasked Q0) lets agent 1 win; agent 0's
    /// re-choice (up, off the map) is reset. `act` keeps AEP's override for agent 0 (right).
    #[test]
    fn second_resolution_changes_next_not_act() {
        let mut c = Case {
            grid: Grid::open(3, 3),
            pos: vec![p(0, 0), p(1, 1)],
            goals: vec![p(0, 2), p(0, 1)],
            next: vec![p(0, 0), p(1, 1)],
            act: vec![Stay, Stay],
            q0: vec![[0.1, 0.1, 0.1, 0.2, 0.1], [0.5, 0.0, 0.0, 0.0, 0.3]],
            hist: History::new(2),
        };
        let rep = c.run(AgentObstacles::None);
        assert_eq!(c.act, vec![Right, Up]);
        assert_eq!(c.next, vec![p(0, 0), p(0, 1)]);
        assert_eq!(rep.second.forced_stay, vec![true, false]);
        assert_eq!(rep.second.vertex_rechoices, 1);
    }

    #[test]
    fn nobody_eligible_leaves_next_and_still_records_history() {
        let mut c = Case {
            grid: Grid::open(1, 3),
            pos: vec![p(0, 0), p(0, 2)],
            goals: vec![p(0, 1), p(0, 2)],
            next: vec![p(0, 1), p(0, 2)],
            act: vec![Right, Stay],
            q0: vec![[0.0, 0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0]],
            hist: History::new(2),
        };
        let rep = c.run(AgentObstacles::All);
        assert_eq!(rep.escaped, vec![false, false]);
        assert_eq!(c.next, vec![p(0, 1), p(0, 2)]);
        assert_eq!(c.act, vec![Right, Stay]);
        assert_eq!(c.hist.slots(1)[0], Some(p(0, 2)));
    }
}
