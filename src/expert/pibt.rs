//! PIBT — Priority Inheritance with Backtracking (Okumura et al., AIJ 2022): one collision-free
//! step for all agents at once.
//!
//! Each step, agents are served in decreasing priority. An agent takes the free neighbouring cell
//! (or its own) closest to its goal; if another, not yet planned agent stands there, that agent
//! inherits the priority and must move first, recursively, and a failed child makes the parent
//! try its next cell (backtracking). Moving into the caller's current cell is forbidden, so no
//! two agents swap. Priorities grow by one every step an agent is off its goal and reset when it
//! arrives; a fixed fractional part per agent breaks ties deterministically.
//!
//! ```
//! use std::sync::Arc;
//! use eph::expert::Pibt;
//! use eph::observe::GoalFields;
//! use eph::{Grid, Pos};
//!
//! let grid = Arc::new(Grid::open(1, 4));
//! let goals = [Pos::new(0, 3), Pos::new(0, 0)];
//! let fields = GoalFields::new(grid.clone(), &goals);
//! let mut pibt = Pibt::new(&grid, goals.len());
//! let mut pos = vec![Pos::new(0, 0), Pos::new(0, 3)];
//! let mut next = Vec::new();
//! pibt.step(&grid, &fields, &pos, &goals, &mut next);
//! // On a 1×4 corridor the two agents cannot pass each other; PIBT never lets them collide.
//! assert_ne!(next[0], next[1]);
//! ```

use crate::grid::{Grid, Pos};
use crate::observe::GoalFields;

const NONE: u32 = u32::MAX;

/// Reusable PIBT state for one episode (priorities persist across steps).
#[derive(Clone, Debug)]
pub struct Pibt {
    priority: Vec<f64>,
    occupied_now: Vec<u32>,
    occupied_next: Vec<u32>,
    planned: Vec<bool>,
    order: Vec<usize>,
    touched: Vec<usize>,
}

impl Pibt {
    pub fn new(grid: &Grid, num_agents: usize) -> Pibt {
        Pibt {
            // Distinct fractional parts in (0, 1): a fixed, deterministic tie-break.
            priority: (0..num_agents)
                .map(|i| (num_agents - i) as f64 / (num_agents + 1) as f64)
                .collect(),
            occupied_now: vec![NONE; grid.len()],
            occupied_next: vec![NONE; grid.len()],
            planned: vec![false; num_agents],
            order: Vec::with_capacity(num_agents),
            touched: Vec::new(),
        }
    }

    /// Plans one step from `pos` (distinct free cells) and writes it to `next`; updates the
    /// priorities from the agents' positions before the step.
    pub fn step(
        &mut self,
        grid: &Grid,
        fields: &GoalFields,
        pos: &[Pos],
        goals: &[Pos],
        next: &mut Vec<Pos>,
    ) {
        let n = pos.len();
        for i in 0..n {
            if pos[i] == goals[i] {
                self.priority[i] -= self.priority[i].floor();
            } else {
                self.priority[i] += 1.0;
            }
        }
        next.clear();
        next.extend_from_slice(pos);
        self.planned.iter_mut().for_each(|p| *p = false);
        for (i, &p) in pos.iter().enumerate() {
            self.occupied_now[grid.index(p)] = i as u32;
        }
        self.order.clear();
        self.order.extend(0..n);
        let prio = &self.priority;
        self.order
            .sort_by(|&a, &b| prio[b].total_cmp(&prio[a]).then(a.cmp(&b)));
        for k in 0..n {
            let i = self.order[k];
            if !self.planned[i] {
                self.plan(grid, fields, pos, i, None, next);
            }
        }
        for &p in pos {
            self.occupied_now[grid.index(p)] = NONE;
        }
        for &c in &self.touched {
            self.occupied_next[c] = NONE;
        }
        self.touched.clear();
    }

    /// `funcPIBT`: secures a cell for agent `i`; false if it had to stay where it is.
    fn plan(
        &mut self,
        grid: &Grid,
        fields: &GoalFields,
        pos: &[Pos],
        i: usize,
        caller: Option<usize>,
        next: &mut [Pos],
    ) -> bool {
        self.planned[i] = true;
        let here = grid.index(pos[i]);
        // Candidates: the agent's cell and its free neighbours, closest to the goal first; ties
        // prefer cells nobody stands on now, then the fixed order stay, up, down, left, right.
        let mut cand: [(u32, bool, usize); 5] = [(u32::MAX, true, usize::MAX); 5];
        let mut len = 0;
        let mut push = |c: usize| {
            cand[len] = (
                fields.distance(i, grid.pos(c)),
                self.occupied_now[c] != NONE && c != here,
                c,
            );
            len += 1;
        };
        push(here);
        grid.for_each_neighbour(here, |c| {
            if !grid.is_blocked_at(c) {
                push(c);
            }
        });
        let cand = &mut cand[..len];
        cand.sort_by_key(|&(d, occupied, _)| (d, occupied));
        for &(_, _, c) in cand.iter() {
            if self.occupied_next[c] != NONE {
                continue;
            }
            let j = self.occupied_now[c];
            if j != NONE && Some(j as usize) == caller {
                continue; // would swap with the agent that pushed us
            }
            self.occupied_next[c] = i as u32;
            self.touched.push(c);
            next[i] = grid.pos(c);
            if j != NONE
                && c != here
                && !self.planned[j as usize]
                && !self.plan(grid, fields, pos, j as usize, Some(i), next)
            {
                continue;
            }
            return true;
        }
        self.occupied_next[here] = i as u32;
        self.touched.push(here);
        next[i] = pos[i];
        false
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::solution::validate::validate;

    fn rollout(grid: Grid, starts: Vec<Pos>, goals: Vec<Pos>, cap: usize) -> (Vec<Vec<Pos>>, bool) {
        let grid = Arc::new(grid);
        let fields = GoalFields::new(grid.clone(), &goals);
        let mut pibt = Pibt::new(&grid, starts.len());
        let mut traj = vec![starts.clone()];
        let mut next = Vec::new();
        let mut pos = starts;
        for _ in 0..cap {
            if pos == goals {
                break;
            }
            pibt.step(&grid, &fields, &pos, &goals, &mut next);
            pos = next.clone();
            traj.push(pos.clone());
        }
        let paths: Vec<Vec<Pos>> = (0..goals.len())
            .map(|a| traj.iter().map(|s| s[a]).collect())
            .collect();
        let ok = pos == goals;
        validate(&grid, &traj[0], &goals, &paths, ok).expect("PIBT plans are valid");
        (traj, ok)
    }

    #[test]
    fn single_agent_follows_a_shortest_path() {
        let (traj, ok) = rollout(
            Grid::open(5, 5),
            vec![Pos::new(0, 0)],
            vec![Pos::new(4, 3)],
            20,
        );
        assert!(ok);
        assert_eq!(traj.len() - 1, 7);
    }

    #[test]
    fn agents_swap_ends_of_a_room() {
        // Two rows, so they can pass: PIBT is complete on graphs where every edge lies on a
        // cycle; on trees (a corridor with a pocket) it can livelock, as the paper notes.
        let (_, ok) = rollout(
            Grid::open(2, 5),
            vec![Pos::new(0, 0), Pos::new(0, 4)],
            vec![Pos::new(0, 4), Pos::new(0, 0)],
            40,
        );
        assert!(ok);
    }

    #[test]
    fn dense_open_grid_is_solved_without_collisions() {
        let n = 30;
        let starts: Vec<Pos> = (0..n).map(|i| Pos::new(i / 8, i % 8)).collect();
        let goals: Vec<Pos> = (0..n).map(|i| Pos::new(7 - i / 8, 7 - i % 8)).collect();
        let (_, ok) = rollout(Grid::open(8, 8), starts, goals, 200);
        assert!(ok);
    }
}
