//! The reference's single-agent A\* (spec §4.3).
//!
//! The reference calls `od_mstar.find_path(world, [start], [goal])` with one agent. With a single
//! robot M\* never sees a collision and simply follows the individual policy of
//! `workspace_graph.Astar_Policy`: a *backward* A\* that starts at the goal and runs until the
//! start is popped. The first move is "start → the start's policy pointer". The details that decide
//! which of several shortest paths comes out, all reproduced here:
//!
//! - heuristic: Manhattan distance to the **start**; every step costs 1;
//! - open list keyed by f = g + h; among equal f the **most recently pushed** entry is expanded
//!   first (`SortedCollection.insert_right` + pop from the right);
//! - neighbours generated in the order stay, (+1,0), (0,+1), (−1,0), (0,−1);
//! - a neighbour is updated only on strict improvement and only if it is not closed; stale open
//!   entries are skipped when popped;
//! - the goal is seeded even when the world marks it blocked (quirk 13);
//! - a blocked or unreachable start gives no path (the reference catches `NoSolutionError`).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use crate::grid::{Action, Grid, Pos};

/// Which other agents the planning world treats as obstacles (the reference's `astar_type`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum AgentObstacles {
    /// Type 1 (A\*₁): every agent cell except the start.
    All,
    /// Type 2 (A\*₂): cells of agents standing on their own goal, except the start.
    OnGoal,
    /// Type 3 (A\*₀): no agents, static map only.
    None,
}

impl AgentObstacles {
    /// From the reference's numbering 1 / 2 / 3.
    pub fn from_reference(t: u8) -> Option<AgentObstacles> {
        match t {
            1 => Some(AgentObstacles::All),
            2 => Some(AgentObstacles::OnGoal),
            3 => Some(AgentObstacles::None),
            _ => Option::None,
        }
    }

    /// The reference's number for this type.
    pub fn reference_type(self) -> u8 {
        match self {
            AgentObstacles::All => 1,
            AgentObstacles::OnGoal => 2,
            AgentObstacles::None => 3,
        }
    }
}

/// Expansion order of `Astar_Policy`, in `workspace_graph.CONNECTED_4`.
const NEIGHBOURS: [(i32, i32); 5] = [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)];

/// One open-list entry.
///
/// The reference keeps its open list in a `SortedCollection` keyed by `-(g + h)`, inserts with
/// `insert_right` (after every equal key) and pops the rightmost item. So it expands the smallest
/// f first and, **among equal f, the entry pushed last** (LIFO). That tie-break picks which of
/// several shortest paths is returned, so it must be copied exactly. `Ord` here makes the
/// max-heap [`BinaryHeap`] pop in the same order: smaller `f` is "greater", and for equal `f` the
/// larger push sequence number is "greater".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct OpenEntry {
    f: u32,
    seq: u32,
    cell: u32,
}

impl Ord for OpenEntry {
    fn cmp(&self, other: &Self) -> Ordering {
        other.f.cmp(&self.f).then(self.seq.cmp(&other.seq))
    }
}

impl PartialOrd for OpenEntry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Reusable single-agent A\* over one grid: buffers sized to the grid, generation stamps instead
/// of clearing, no hash maps.
#[derive(Clone, Debug)]
pub struct Astar {
    height: usize,
    width: usize,
    /// `blocked[c] == generation`: extra obstacle in this call's world.
    blocked: Vec<u32>,
    /// `seen[c] == generation`: `g[c]` and `next_of[c]` are valid in this call.
    seen: Vec<u32>,
    /// `closed[c] == generation`: expanded in this call.
    closed: Vec<u32>,
    g: Vec<u32>,
    next_of: Vec<u32>,
    open: BinaryHeap<OpenEntry>,
    generation: u32,
}

impl Astar {
    pub fn new(grid: &Grid) -> Astar {
        let n = grid.len();
        Astar {
            height: grid.height(),
            width: grid.width(),
            blocked: vec![0; n],
            seen: vec![0; n],
            closed: vec![0; n],
            g: vec![0; n],
            next_of: vec![0; n],
            open: BinaryHeap::new(),
            generation: 0,
        }
    }

    fn next_generation(&mut self, grid: &Grid) {
        if self.height != grid.height() || self.width != grid.width() {
            *self = Astar::new(grid);
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.blocked.fill(0);
            self.seen.fill(0);
            self.closed.fill(0);
            self.generation = 1;
        }
        self.open.clear();
    }

    fn block(&mut self, grid: &Grid, p: Pos) {
        if grid.in_bounds(p) {
            let i = grid.index(p);
            self.blocked[i] = self.generation;
        }
    }

    /// First move from `start` toward `goal` in the planning world = static grid + the
    /// `extra_blocked` cells + the agent obstacles of `kind` taken from `agents` (positions; for
    /// [`AgentObstacles::OnGoal`] agent `i` counts when `agents[i] == goals[i]`; an agent cell equal
    /// to `start` never counts).
    ///
    /// Returns `None` when there is no path (start blocked, e.g. by `extra_blocked`, or not
    /// connected to the goal). Returns `Some(Action::Stay)` only when `start == goal`. The goal is
    /// searched from even when the world blocks it, so the first move can enter an occupied goal.
    ///
    /// ```
    /// use eph::grid::{Action, Grid, Pos};
    /// use eph::strategies::astar::{AgentObstacles, Astar};
    ///
    /// // 3×3 open grid, agent 0 at the top-left wants the bottom-right corner; agent 1 sits at (1, 0).
    /// let grid = Grid::open(3, 3);
    /// let agents = [Pos::new(0, 0), Pos::new(1, 0)];
    /// let goals = [Pos::new(2, 2), Pos::new(2, 0)];
    /// let mut astar = Astar::new(&grid);
    /// // Ignoring agents, the reference's tie-break sends it down first.
    /// let m = astar.first_move(&grid, &[], AgentObstacles::None, &agents, &goals, agents[0], goals[0]);
    /// assert_eq!(m, Some(Action::Down));
    /// // With every agent an obstacle, (1, 0) is blocked and it goes right.
    /// let m = astar.first_move(&grid, &[], AgentObstacles::All, &agents, &goals, agents[0], goals[0]);
    /// assert_eq!(m, Some(Action::Right));
    /// // Walling in the start leaves no path.
    /// let wall = [Pos::new(0, 1)];
    /// let m = astar.first_move(&grid, &wall, AgentObstacles::All, &agents, &goals, agents[0], goals[0]);
    /// assert_eq!(m, None);
    /// ```
    #[allow(clippy::too_many_arguments)]
    pub fn first_move(
        &mut self,
        grid: &Grid,
        extra_blocked: &[Pos],
        kind: AgentObstacles,
        agents: &[Pos],
        goals: &[Pos],
        start: Pos,
        goal: Pos,
    ) -> Option<Action> {
        if start == goal {
            return Some(Action::Stay);
        }
        if !grid.in_bounds(start) || !grid.in_bounds(goal) {
            return Option::None;
        }
        self.next_generation(grid);
        for &p in extra_blocked {
            self.block(grid, p);
        }
        match kind {
            AgentObstacles::All => {
                for &p in agents {
                    if p != start {
                        self.block(grid, p);
                    }
                }
            }
            AgentObstacles::OnGoal => {
                for (&p, &g) in agents.iter().zip(goals) {
                    if p == g && p != start {
                        self.block(grid, p);
                    }
                }
            }
            AgentObstacles::None => {}
        }
        let gen = self.generation;
        let is_blocked = |s: &Self, i: usize| grid.is_blocked_at(i) || s.blocked[i] == gen;
        let s = grid.index(start);
        if is_blocked(self, s) {
            return Option::None;
        }

        let goal_i = grid.index(goal);
        self.seen[goal_i] = gen;
        self.g[goal_i] = 0;
        self.next_of[goal_i] = goal_i as u32;
        let mut seq = 0u32;
        self.open.push(OpenEntry {
            f: 0,
            seq,
            cell: goal_i as u32,
        });

        // Bound: a cell is expanded at most once (`closed`) and pushed only on a strict
        // improvement by an expanding neighbour (5 entries in NEIGHBOURS, stay included), so at
        // most 5·cells + 1 pushes, and as many pops; `seq` (u32) stays below 5·MAX_MAP_CELLS.
        while let Some(OpenEntry { cell, .. }) = self.open.pop() {
            let n = cell as usize;
            if self.closed[n] == gen {
                continue;
            }
            self.closed[n] = gen;
            let g_next = self.g[n] + 1;
            let np = grid.pos(n);
            for (dr, dc) in NEIGHBOURS {
                let mp = Pos::new(np.row + dr, np.col + dc);
                if !grid.in_bounds(mp) {
                    continue;
                }
                let m = grid.index(mp);
                if is_blocked(self, m) || self.closed[m] == gen {
                    continue;
                }
                if self.seen[m] == gen && self.g[m] <= g_next {
                    continue;
                }
                self.seen[m] = gen;
                self.g[m] = g_next;
                self.next_of[m] = n as u32;
                seq += 1;
                self.open.push(OpenEntry {
                    f: g_next + mp.manhattan(start),
                    seq,
                    cell: m as u32,
                });
            }
            if n == s {
                let to = grid.pos(self.next_of[s] as usize);
                return Action::between(start, to);
            }
        }
        Option::None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: &[&str]) -> Grid {
        let h = rows.len();
        let w = rows[0].len();
        let cells = rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '@'))
            .collect();
        Grid::new(h, w, cells)
    }

    fn mv(astar: &mut Astar, g: &Grid, start: Pos, goal: Pos) -> Option<Action> {
        astar.first_move(g, &[], AgentObstacles::None, &[], &[], start, goal)
    }

    #[test]
    fn reference_numbering_round_trips() {
        for t in 1..=3 {
            assert_eq!(
                AgentObstacles::from_reference(t).unwrap().reference_type(),
                t
            );
        }
        assert_eq!(AgentObstacles::from_reference(0), Option::None);
        assert_eq!(AgentObstacles::from_reference(4), Option::None);
    }

    #[test]
    fn straight_line_and_start_equals_goal() {
        let g = Grid::open(1, 5);
        let mut a = Astar::new(&g);
        assert_eq!(
            mv(&mut a, &g, Pos::new(0, 0), Pos::new(0, 4)),
            Some(Action::Right)
        );
        assert_eq!(
            mv(&mut a, &g, Pos::new(0, 4), Pos::new(0, 0)),
            Some(Action::Left)
        );
        assert_eq!(
            mv(&mut a, &g, Pos::new(0, 2), Pos::new(0, 2)),
            Some(Action::Stay)
        );
    }

    /// Hand trace, start (0,0), goal (1,1) on an open 2×2 grid. Pop goal (1,1): pushes in order
    /// (0,1) [from (-1,0)] f=1+1=2 seq1, (1,0) [from (0,-1)] f=2 seq2. Equal f: LIFO pops (1,0)
    /// first, which pushes (0,0) f=2+0=2 seq3, popped next → start's pointer is (1,0): move Down.
    /// A FIFO tie-break would expand (0,1) first and answer Right.
    #[test]
    fn lifo_among_equal_f() {
        let g = Grid::open(2, 2);
        let mut a = Astar::new(&g);
        assert_eq!(
            mv(&mut a, &g, Pos::new(0, 0), Pos::new(1, 1)),
            Some(Action::Down)
        );
        // Mirror: start (1,1), goal (0,0). Goal pushes (1,0) [+1,0] seq1 then (0,1) [0,+1] seq2,
        // both f=2; LIFO expands (0,1), which reaches (1,1) first → pointer (0,1): move Up.
        assert_eq!(
            mv(&mut a, &g, Pos::new(1, 1), Pos::new(0, 0)),
            Some(Action::Up)
        );
        // start (0,1), goal (1,0): the goal pushes (1,1) seq1 then (0,0) seq2, both f=2; LIFO
        // expands (0,0), which reaches the start → move Left.
        assert_eq!(
            mv(&mut a, &g, Pos::new(0, 1), Pos::new(1, 0)),
            Some(Action::Left)
        );
    }

    /// When f differs the smaller one wins regardless of push order: a detour is never taken.
    #[test]
    fn smaller_f_first() {
        let g = grid(&["....", ".@@.", "...."]);
        let mut a = Astar::new(&g);
        // (1,0) → (1,3): the top and bottom routes around the wall are both 5 moves. The goal
        // pushes (2,3) seq1 and (0,3) seq2, both f=5; LIFO expands (0,3) and the whole top row
        // follows at f=5 before (2,3) is looked at again, so the start's pointer is (0,0): Up.
        assert_eq!(
            mv(&mut a, &g, Pos::new(1, 0), Pos::new(1, 3)),
            Some(Action::Up)
        );
        // Start (2,1): the bottom route (3 moves) has f=3 < 5, so it wins although pushed first.
        assert_eq!(
            mv(&mut a, &g, Pos::new(2, 1), Pos::new(1, 3)),
            Some(Action::Right)
        );
    }

    #[test]
    fn agent_obstacle_types() {
        let g = Grid::open(3, 3);
        // agent 0 at (0,0) → goal (2,0); agent 1 at (1,0) (not on its goal (2,2)), agent 2 on its goal (1,1)
        let agents = [Pos::new(0, 0), Pos::new(1, 0), Pos::new(1, 1)];
        let goals = [Pos::new(2, 0), Pos::new(2, 2), Pos::new(1, 1)];
        let mut a = Astar::new(&g);
        let run = |a: &mut Astar, k| a.first_move(&g, &[], k, &agents, &goals, agents[0], goals[0]);
        // A*0: straight down.
        assert_eq!(run(&mut a, AgentObstacles::None), Some(Action::Down));
        // A*2: only agent 2 (on goal) blocks (1,1); (1,0) is still free → down.
        assert_eq!(run(&mut a, AgentObstacles::OnGoal), Some(Action::Down));
        // A*1: (1,0) and (1,1) blocked → around via the right column.
        assert_eq!(run(&mut a, AgentObstacles::All), Some(Action::Right));
        // OnGoal with agent 1 moved onto its own goal blocks nothing new here; with agent 1 on
        // its goal at (1,0) it would: goals[1] = (1,0).
        let goals2 = [Pos::new(2, 0), Pos::new(1, 0), Pos::new(1, 1)];
        let m = a.first_move(
            &g,
            &[],
            AgentObstacles::OnGoal,
            &agents,
            &goals2,
            agents[0],
            goals2[0],
        );
        assert_eq!(m, Some(Action::Right));
    }

    #[test]
    fn agent_on_start_never_counts() {
        let g = Grid::open(1, 3);
        // The agent list includes the planning agent itself at the start (and a duplicate of it).
        let agents = [Pos::new(0, 0), Pos::new(0, 0)];
        let goals = [Pos::new(0, 0), Pos::new(0, 0)]; // "on goal" for OnGoal too
        let mut a = Astar::new(&g);
        for k in [AgentObstacles::All, AgentObstacles::OnGoal] {
            let m = a.first_move(&g, &[], k, &agents, &goals, Pos::new(0, 0), Pos::new(0, 2));
            assert_eq!(m, Some(Action::Right));
        }
    }

    #[test]
    fn blocked_goal_is_seeded() {
        let g = Grid::open(1, 3);
        // Another agent stands on the goal: A*1 still plans into it (quirk 13).
        let agents = [Pos::new(0, 0), Pos::new(0, 2)];
        let goals = [Pos::new(0, 2), Pos::new(0, 1)];
        let mut a = Astar::new(&g);
        let m = a.first_move(
            &g,
            &[],
            AgentObstacles::All,
            &agents,
            &goals,
            agents[0],
            goals[0],
        );
        assert_eq!(m, Some(Action::Right));
        // Also when the goal is blocked via extra_blocked and is adjacent.
        let m = a.first_move(
            &g,
            &[Pos::new(0, 1)],
            AgentObstacles::None,
            &[],
            &[],
            Pos::new(0, 0),
            Pos::new(0, 1),
        );
        assert_eq!(m, Some(Action::Right));
        // But the goal does not spread through a blocked neighbour.
        let m = a.first_move(
            &g,
            &[Pos::new(0, 1)],
            AgentObstacles::None,
            &[],
            &[],
            Pos::new(0, 0),
            Pos::new(0, 2),
        );
        assert_eq!(m, Option::None);
    }

    #[test]
    fn blocked_start_and_unreachable() {
        let g = grid(&["..@..", "..@.."]);
        let mut a = Astar::new(&g);
        assert_eq!(mv(&mut a, &g, Pos::new(0, 0), Pos::new(0, 4)), Option::None);
        let m = a.first_move(
            &g,
            &[Pos::new(0, 0)],
            AgentObstacles::None,
            &[],
            &[],
            Pos::new(0, 0),
            Pos::new(1, 1),
        );
        assert_eq!(m, Option::None);
        // Buffers are reused across calls: the same query after a failure still works.
        assert_eq!(
            mv(&mut a, &g, Pos::new(0, 0), Pos::new(1, 1)),
            Some(Action::Down)
        );
    }

    #[test]
    fn generation_wrap_resets_stamps() {
        let g = grid(&["...", ".@.", "..."]);
        let mut a = Astar::new(&g);
        a.generation = u32::MAX - 1;
        for _ in 0..4 {
            assert_eq!(
                mv(&mut a, &g, Pos::new(0, 0), Pos::new(2, 2)),
                Some(Action::Down)
            );
            let m = a.first_move(
                &g,
                &[Pos::new(1, 0)],
                AgentObstacles::None,
                &[],
                &[],
                Pos::new(0, 0),
                Pos::new(2, 2),
            );
            assert_eq!(m, Some(Action::Right));
        }
    }
}
