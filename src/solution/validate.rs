//! Independent plan validator. It shares no code with the stepping logic: it reads positions
//! only and checks them against the MAPF rules from scratch.
//!
//! A plan is `paths[i][t]`, agent `i`'s cell at time `t = 0..=T`; all paths have length `T + 1 ≥ 1`.
//!
//! **Order of checks** (the first violation found is reported):
//! 1. shape: `starts`, `goals` and `paths` have the same length ([`Violation::AgentCount`]);
//!    each path is non-empty ([`Violation::EmptyPath`]) and as long as path 0
//!    ([`Violation::LengthMismatch`]); agents in index order;
//! 2. for `t = 0, 1, ..., T` ascending:
//!    - per agent, in index order: at `t = 0` the start ([`Violation::WrongStart`]); then bounds
//!      ([`Violation::OutOfBounds`]), obstacle ([`Violation::Obstacle`]); for `t > 0` a unit move
//!      or a stay from `t − 1` ([`Violation::Jump`]);
//!    - then vertex conflicts at `t` ([`Violation::VertexConflict`]): the lowest agent `j` whose
//!      cell a lower agent `i < j` already holds, reported as `(i, j)`;
//!    - then, for `t > 0`, swap conflicts on the edge `t − 1 → t` ([`Violation::SwapConflict`]):
//!      the lowest agent `i` that moves into the cell a higher agent `j > i` leaves while `j`
//!      moves into `i`'s;
//! 3. if `require_goals`, every agent on its goal at `T`, in index order ([`Violation::GoalNotReached`]).

use std::collections::HashMap;
use std::fmt;

use crate::grid::{Grid, Pos};

/// The first way a plan breaks the rules. Agents are 0-based indices; `time` is the step index
/// into the paths.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Violation {
    /// `starts`, `goals` and `paths` disagree on the number of agents.
    AgentCount {
        starts: usize,
        goals: usize,
        paths: usize,
    },
    /// A path with no positions (it must hold at least the start).
    EmptyPath { agent: usize },
    /// A path whose length differs from path 0's.
    LengthMismatch {
        agent: usize,
        len: usize,
        expected: usize,
    },
    /// `paths[agent][0]` is not the agent's start.
    WrongStart {
        agent: usize,
        expected: Pos,
        found: Pos,
    },
    OutOfBounds {
        agent: usize,
        time: usize,
        cell: Pos,
    },
    Obstacle {
        agent: usize,
        time: usize,
        cell: Pos,
    },
    /// From `time − 1` to `time` the agent moved more than one 4-connected step.
    Jump {
        agent: usize,
        time: usize,
        from: Pos,
        to: Pos,
    },
    /// Agents `first < second` on the same cell at `time`.
    VertexConflict {
        time: usize,
        first: usize,
        second: usize,
        cell: Pos,
    },
    /// Agents `first < second` swapped cells between `time − 1` and `time`: `first` went from
    /// `first_from` to `second_from` and `second` the other way.
    SwapConflict {
        time: usize,
        first: usize,
        second: usize,
        first_from: Pos,
        second_from: Pos,
    },
    /// The agent is not on its goal at the last time step.
    GoalNotReached {
        agent: usize,
        time: usize,
        cell: Pos,
        goal: Pos,
    },
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Violation::AgentCount { starts, goals, paths } => write!(
                f,
                "agent count mismatch: {starts} starts, {goals} goals, {paths} paths"
            ),
            Violation::EmptyPath { agent } => write!(f, "agent {agent}: path is empty"),
            Violation::LengthMismatch {
                agent,
                len,
                expected,
            } => write!(
                f,
                "agent {agent}: path has {len} positions, agent 0's has {expected}"
            ),
            Violation::WrongStart {
                agent,
                expected,
                found,
            } => write!(
                f,
                "agent {agent}: path starts at {found}, but its start is {expected}"
            ),
            Violation::OutOfBounds { agent, time, cell } => {
                write!(f, "t={time}: agent {agent} at {cell} is off the grid")
            }
            Violation::Obstacle { agent, time, cell } => {
                write!(f, "t={time}: agent {agent} at {cell} is on an obstacle")
            }
            Violation::Jump {
                agent,
                time,
                from,
                to,
            } => write!(
                f,
                "t={time}: agent {agent} jumped from {from} to {to} (not a unit move or stay)"
            ),
            Violation::VertexConflict {
                time,
                first,
                second,
                cell,
            } => write!(
                f,
                "t={time}: vertex conflict: agents {first} and {second} both at {cell}"
            ),
            Violation::SwapConflict {
                time,
                first,
                second,
                first_from,
                second_from,
            } => write!(
                f,
                "t={time}: swap conflict: agents {first} and {second} exchanged {first_from} and {second_from} between t={} and t={time}",
                time - 1
            ),
            Violation::GoalNotReached {
                agent,
                time,
                cell,
                goal,
            } => write!(
                f,
                "t={time}: agent {agent} is at {cell}, not on its goal {goal}"
            ),
        }
    }
}

impl std::error::Error for Violation {}

/// Checks a plan; see the module documentation for the rules and the order of checks.
pub fn validate(
    grid: &Grid,
    starts: &[Pos],
    goals: &[Pos],
    paths: &[Vec<Pos>],
    require_goals: bool,
) -> Result<(), Violation> {
    let n = starts.len();
    if goals.len() != n || paths.len() != n {
        return Err(Violation::AgentCount {
            starts: n,
            goals: goals.len(),
            paths: paths.len(),
        });
    }
    if n == 0 {
        return Ok(());
    }
    for (agent, p) in paths.iter().enumerate() {
        if p.is_empty() {
            return Err(Violation::EmptyPath { agent });
        }
        if p.len() != paths[0].len() {
            return Err(Violation::LengthMismatch {
                agent,
                len: p.len(),
                expected: paths[0].len(),
            });
        }
    }
    let horizon = paths[0].len();
    let mut occupied: HashMap<Pos, usize> = HashMap::with_capacity(n);
    for t in 0..horizon {
        for (agent, p) in paths.iter().enumerate() {
            let cell = p[t];
            if t == 0 && cell != starts[agent] {
                return Err(Violation::WrongStart {
                    agent,
                    expected: starts[agent],
                    found: cell,
                });
            }
            let in_bounds = cell.row >= 0
                && cell.col >= 0
                && (cell.row as usize) < grid.height()
                && (cell.col as usize) < grid.width();
            if !in_bounds {
                return Err(Violation::OutOfBounds {
                    agent,
                    time: t,
                    cell,
                });
            }
            if grid.cells()[cell.row as usize * grid.width() + cell.col as usize] {
                return Err(Violation::Obstacle {
                    agent,
                    time: t,
                    cell,
                });
            }
            if t > 0 {
                let from = p[t - 1];
                if from.row.abs_diff(cell.row) + from.col.abs_diff(cell.col) > 1 {
                    return Err(Violation::Jump {
                        agent,
                        time: t,
                        from,
                        to: cell,
                    });
                }
            }
        }
        occupied.clear();
        for (agent, p) in paths.iter().enumerate() {
            if let Some(&first) = occupied.get(&p[t]) {
                return Err(Violation::VertexConflict {
                    time: t,
                    first,
                    second: agent,
                    cell: p[t],
                });
            }
            occupied.insert(p[t], agent);
        }
        if t > 0 {
            // `occupied` maps each cell at t−1 → its agent (rebuilt), then look for the reverse edge.
            occupied.clear();
            for (agent, p) in paths.iter().enumerate() {
                occupied.insert(p[t - 1], agent);
            }
            for (i, p) in paths.iter().enumerate() {
                let (from, to) = (p[t - 1], p[t]);
                if from == to {
                    continue;
                }
                if let Some(&j) = occupied.get(&to) {
                    if j != i && paths[j][t] == from {
                        let (first, second) = (i.min(j), i.max(j));
                        return Err(Violation::SwapConflict {
                            time: t,
                            first,
                            second,
                            first_from: paths[first][t - 1],
                            second_from: paths[second][t - 1],
                        });
                    }
                }
            }
        }
    }
    if require_goals {
        let last = horizon - 1;
        for (agent, p) in paths.iter().enumerate() {
            if p[last] != goals[agent] {
                return Err(Violation::GoalNotReached {
                    agent,
                    time: last,
                    cell: p[last],
                    goal: goals[agent],
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ```text
    /// . . . .
    /// . @ . .
    /// ```
    fn grid() -> Grid {
        Grid::new(
            2,
            4,
            vec![false, false, false, false, false, true, false, false],
        )
    }

    fn p(r: i32, c: i32) -> Pos {
        Pos::new(r, c)
    }

    fn check(paths: &[Vec<Pos>], goals_required: bool) -> Result<(), Violation> {
        let starts: Vec<Pos> = paths.iter().map(|q| q[0]).collect();
        let goals: Vec<Pos> = paths.iter().map(|q| *q.last().unwrap()).collect();
        validate(&grid(), &starts, &goals, paths, goals_required)
    }

    #[test]
    fn valid_plans_pass() {
        // Agent 0 goes right along row 0 while agent 1 follows it (moving into a cell being
        // vacated is allowed).
        let paths = vec![
            vec![p(0, 1), p(0, 2), p(0, 3)],
            vec![p(0, 0), p(0, 1), p(0, 2)],
        ];
        assert_eq!(check(&paths, true), Ok(()));
        // A single-position plan, and zero agents.
        assert_eq!(check(&[vec![p(0, 0)]], true), Ok(()));
        assert_eq!(validate(&grid(), &[], &[], &[], true), Ok(()));
    }

    #[test]
    fn agent_count() {
        let v = validate(&grid(), &[p(0, 0)], &[], &[vec![p(0, 0)]], false).unwrap_err();
        assert_eq!(
            v,
            Violation::AgentCount {
                starts: 1,
                goals: 0,
                paths: 1
            }
        );
        assert_eq!(
            v.to_string(),
            "agent count mismatch: 1 starts, 0 goals, 1 paths"
        );
    }

    #[test]
    fn empty_path_and_length_mismatch() {
        let s = [p(0, 0), p(0, 2)];
        let v = validate(&grid(), &s, &s, &[vec![p(0, 0)], vec![]], false).unwrap_err();
        assert_eq!(v, Violation::EmptyPath { agent: 1 });
        let v = validate(
            &grid(),
            &s,
            &s,
            &[vec![p(0, 0)], vec![p(0, 2), p(0, 2)]],
            false,
        )
        .unwrap_err();
        assert_eq!(
            v.to_string(),
            "agent 1: path has 2 positions, agent 0's has 1"
        );
    }

    #[test]
    fn wrong_start() {
        let v = validate(&grid(), &[p(0, 0)], &[p(0, 1)], &[vec![p(0, 1)]], false).unwrap_err();
        assert_eq!(
            v.to_string(),
            "agent 0: path starts at (row 0, col 1), but its start is (row 0, col 0)"
        );
    }

    #[test]
    fn out_of_bounds() {
        let v = check(&[vec![p(0, 3), p(0, 4)]], false).unwrap_err();
        assert_eq!(
            v,
            Violation::OutOfBounds {
                agent: 0,
                time: 1,
                cell: p(0, 4)
            }
        );
        let v = check(&[vec![p(0, 0)], vec![p(0, 2), p(-1, 2)]], false);
        assert!(v.is_err()); // length mismatch comes first
        let v = check(&[vec![p(0, 0), p(0, 0)], vec![p(0, 2), p(-1, 2)]], false).unwrap_err();
        assert_eq!(
            v.to_string(),
            "t=1: agent 1 at (row -1, col 2) is off the grid"
        );
    }

    #[test]
    fn obstacle() {
        let v = check(&[vec![p(0, 1), p(1, 1)]], false).unwrap_err();
        assert_eq!(
            v.to_string(),
            "t=1: agent 0 at (row 1, col 1) is on an obstacle"
        );
    }

    #[test]
    fn jump() {
        let v = check(&[vec![p(0, 0), p(1, 0), p(0, 1)]], false);
        assert!(v.is_err(), "(1,0)→(0,1) is diagonal");
        assert_eq!(
            v.unwrap_err(),
            Violation::Jump {
                agent: 0,
                time: 2,
                from: p(1, 0),
                to: p(0, 1)
            }
        );
        let v = check(&[vec![p(0, 0), p(0, 2)]], false).unwrap_err();
        assert_eq!(
            v.to_string(),
            "t=1: agent 0 jumped from (row 0, col 0) to (row 0, col 2) (not a unit move or stay)"
        );
    }

    #[test]
    fn vertex_conflict() {
        let paths = vec![
            vec![p(0, 0), p(0, 1)],
            vec![p(0, 3), p(0, 3)],
            vec![p(0, 2), p(0, 1)],
        ];
        let v = check(&paths, false).unwrap_err();
        assert_eq!(
            v,
            Violation::VertexConflict {
                time: 1,
                first: 0,
                second: 2,
                cell: p(0, 1)
            }
        );
        assert_eq!(
            v.to_string(),
            "t=1: vertex conflict: agents 0 and 2 both at (row 0, col 1)"
        );
        // Same start cell: a vertex conflict at t = 0.
        let v = check(&[vec![p(0, 0)], vec![p(0, 0)]], false).unwrap_err();
        assert!(matches!(v, Violation::VertexConflict { time: 0, .. }));
    }

    #[test]
    fn swap_conflict() {
        let paths = vec![
            vec![p(1, 3), p(1, 3), p(1, 3)],
            vec![p(0, 0), p(0, 1), p(0, 2)],
            vec![p(0, 3), p(0, 2), p(0, 1)],
        ];
        let v = check(&paths, false).unwrap_err();
        assert_eq!(
            v,
            Violation::SwapConflict {
                time: 2,
                first: 1,
                second: 2,
                first_from: p(0, 1),
                second_from: p(0, 2)
            }
        );
        assert_eq!(
            v.to_string(),
            "t=2: swap conflict: agents 1 and 2 exchanged (row 0, col 1) and (row 0, col 2) between t=1 and t=2"
        );
    }

    #[test]
    fn goal_not_reached() {
        let paths = vec![vec![p(0, 0), p(0, 1)]];
        let v = validate(&grid(), &[p(0, 0)], &[p(0, 2)], &paths, true).unwrap_err();
        assert_eq!(
            v.to_string(),
            "t=1: agent 0 is at (row 0, col 1), not on its goal (row 0, col 2)"
        );
        assert_eq!(
            validate(&grid(), &[p(0, 0)], &[p(0, 2)], &paths, false),
            Ok(())
        );
    }

    #[test]
    fn ordering_per_agent_before_pairwise_and_time_first() {
        // At t=1 agent 1 jumps and agents 0 and 2 collide: the per-agent jump is reported.
        let paths = vec![
            vec![p(0, 0), p(0, 1)],
            vec![p(1, 0), p(1, 2)],
            vec![p(0, 2), p(0, 1)],
        ];
        assert!(matches!(
            check(&paths, false).unwrap_err(),
            Violation::Jump { agent: 1, .. }
        ));
        // An earlier vertex conflict beats a later obstacle.
        let paths = vec![
            vec![p(0, 0), p(0, 1), p(1, 1)],
            vec![p(0, 2), p(0, 1), p(0, 2)],
        ];
        assert!(matches!(
            check(&paths, false).unwrap_err(),
            Violation::VertexConflict { time: 1, .. }
        ));
        // Vertex before swap at the same t.
        let paths = vec![
            vec![p(0, 0), p(0, 1)],
            vec![p(0, 1), p(0, 0)],
            vec![p(1, 2), p(0, 2)],
            vec![p(0, 3), p(0, 2)],
        ];
        assert!(matches!(
            check(&paths, false).unwrap_err(),
            Violation::VertexConflict {
                time: 1,
                first: 2,
                second: 3,
                ..
            }
        ));
    }
}
