//! Why a solve failed: the member that got the most agents to their goals, the agents it left
//! off goal, and which of them are *walled in* — their goal reachable only through cells of
//! agents parked on their own goals. That is the usual end of a failed EPH episode (a parked
//! agent keeps still and the one behind it waits or oscillates), and it is what a model must
//! learn to resolve, so the solver reports it and the benchmark counts it.

use serde::Serialize;

use crate::ensemble::MemberRun;
use crate::grid::Pos;
use crate::observe::distance::{bfs_distances_avoiding, UNREACHABLE};
use crate::observe::GoalFields;

/// One agent off its goal at the end of a member's episode.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct LeftAgent {
    pub agent: usize,
    /// `[row, col]` at the end.
    pub at: [i32; 2],
    pub goal: [i32; 2],
    /// Shortest distance to the goal over the static map.
    pub distance: u32,
    /// Every path to the goal crosses a cell of an agent that sits on its own goal.
    pub walled_in: bool,
}

/// The diagnosis of a failed solve (see the module doc).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Diagnosis {
    /// The member diagnosed: the one with the most agents on goal at its end (ties to the
    /// first), as an index in the run list given to [`diagnose`] (the planner renumbers it
    /// like `Solution::members`).
    pub member: usize,
    /// Its model (an index into `Solution::models`; 0 with one model).
    pub model: usize,
    pub arrived: usize,
    pub left: Vec<LeftAgent>,
}

impl Diagnosis {
    pub fn walled_in(&self) -> usize {
        self.left.iter().filter(|a| a.walled_in).count()
    }
}

/// Diagnoses the run that got the most agents to their goals; None when `runs` is empty or a
/// run succeeded (nothing to explain).
pub fn diagnose(fields: &GoalFields, goals: &[Pos], runs: &[MemberRun]) -> Option<Diagnosis> {
    if runs.iter().any(|r| r.success) {
        return None;
    }
    // max_by_key keeps the last maximum; scanning in reverse makes ties go to the first run.
    let (member, run) = runs
        .iter()
        .enumerate()
        .rev()
        .max_by_key(|(_, r)| r.arrived)?;
    let end = run.trajectory.last()?;
    Some(Diagnosis {
        member,
        model: 0,
        arrived: run.arrived,
        left: left_agents(fields, goals, end),
    })
}

/// The agents of `end` that are not on their goals, with their static distance (from the
/// instance's per-goal fields) and whether they are walled in by the agents that are.
///
/// ```
/// use std::sync::Arc;
/// use eph::observe::GoalFields;
/// use eph::solution::diagnose::left_agents;
/// use eph::{Grid, Pos};
///
/// // A 1×4 corridor: agent 1 is parked on its goal (0, 2) between agent 0 and agent 0's goal.
/// let goals = [Pos::new(0, 3), Pos::new(0, 2)];
/// let fields = GoalFields::new(Arc::new(Grid::open(1, 4)), &goals);
/// let left = left_agents(&fields, &goals, &[Pos::new(0, 0), Pos::new(0, 2)]);
/// assert_eq!(left.len(), 1);
/// assert_eq!((left[0].agent, left[0].distance, left[0].walled_in), (0, 3, true));
/// ```
pub fn left_agents(fields: &GoalFields, goals: &[Pos], end: &[Pos]) -> Vec<LeftAgent> {
    let grid = fields.grid();
    let mut parked = vec![false; grid.len()];
    for (p, g) in end.iter().zip(goals) {
        if p == g && grid.in_bounds(*p) {
            parked[grid.index(*p)] = true;
        }
    }
    end.iter()
        .zip(goals)
        .enumerate()
        .filter(|(_, (p, g))| p != g)
        .map(|(agent, (&p, &g))| {
            let d = fields.distance(agent, p);
            let around = bfs_distances_avoiding(grid, g, &parked)[grid.index(p)];
            LeftAgent {
                agent,
                at: [p.row, p.col],
                goal: [g.row, g.col],
                distance: d,
                walled_in: d != UNREACHABLE && around == UNREACHABLE,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::grid::Grid;

    fn run(success: bool, end: Vec<Pos>, goals: &[Pos]) -> MemberRun {
        let arrived = crate::solution::arrived(&end, goals);
        MemberRun {
            success,
            steps: 1,
            num_comm: 0,
            arrived,
            trajectory: vec![end.clone(), end],
            stopped: None,
            cut: None,
            log: None,
        }
    }

    /// A dead-end pocket `a` behind a parked agent, and an open room beside it:
    /// ```text
    /// # # # . .
    /// a P . . .
    /// # # # . .
    /// ```
    fn pocket() -> Grid {
        let rows = ["###..", ".....", "###.."];
        let cells = rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect();
        Grid::new(3, 5, cells)
    }

    #[test]
    fn the_agent_behind_a_parked_one_is_walled_in_and_an_open_one_is_not() {
        // Agent 0's goal is the pocket (1,0); agent 1 is parked at its entrance (1,1); agent 2
        // is off goal in the open part, with an open way there.
        let goals = [Pos::new(1, 0), Pos::new(1, 1), Pos::new(0, 4)];
        let fields = GoalFields::new(Arc::new(pocket()), &goals);
        let end = [Pos::new(1, 3), Pos::new(1, 1), Pos::new(2, 3)];
        let left = left_agents(&fields, &goals, &end);
        assert_eq!(left.len(), 2);
        assert_eq!(
            (left[0].agent, left[0].distance, left[0].walled_in),
            (0, 3, true)
        );
        assert_eq!(
            (left[1].agent, left[1].distance, left[1].walled_in),
            (2, 3, false)
        );
        // Off its goal, agent 1 no longer walls anyone in.
        let end = [Pos::new(1, 3), Pos::new(0, 3), Pos::new(2, 3)];
        let left = left_agents(&fields, &goals, &end);
        assert_eq!(left.len(), 3);
        assert!(left.iter().all(|a| !a.walled_in));
    }

    #[test]
    fn the_run_with_most_agents_home_is_diagnosed_and_successes_need_none() {
        let goals = [Pos::new(1, 0), Pos::new(1, 1)];
        let fields = GoalFields::new(Arc::new(pocket()), &goals);
        let none_home = run(false, vec![Pos::new(1, 3), Pos::new(1, 4)], &goals);
        let one_home = run(false, vec![Pos::new(1, 3), Pos::new(1, 1)], &goals);
        let d = diagnose(
            &fields,
            &goals,
            &[none_home.clone(), one_home.clone(), one_home.clone()],
        )
        .expect("every run failed");
        assert_eq!((d.member, d.arrived, d.walled_in()), (1, 1, 1));
        let solved = run(true, vec![Pos::new(1, 0), Pos::new(1, 1)], &goals);
        assert_eq!(diagnose(&fields, &goals, &[one_home, solved]), None);
        assert_eq!(diagnose(&fields, &goals, &[]), None);
    }
}
