//! The plan validator against a naive re-implementation of its documented rules and order of
//! checks (`src/solution/validate.rs`): same verdict, same first violation, never a panic.
#![no_main]

use arbitrary::{Arbitrary, Unstructured};
use eph::grid::{Grid, Pos};
use eph::solution::validate::{validate, Violation};
use libfuzzer_sys::fuzz_target;

#[derive(Debug)]
struct Case {
    grid: Grid,
    starts: Vec<Pos>,
    goals: Vec<Pos>,
    paths: Vec<Vec<Pos>>,
    require_goals: bool,
}

/// Mostly small coordinates around the grid (one ring outside included), sometimes anything.
fn coord(u: &mut Unstructured, side: usize) -> arbitrary::Result<i32> {
    Ok(if u.ratio(1, 16)? {
        i32::arbitrary(u)?
    } else {
        u.int_in_range(-1..=side as i32)?
    })
}

fn pos(u: &mut Unstructured, g: &Grid) -> arbitrary::Result<Pos> {
    Ok(Pos::new(coord(u, g.height())?, coord(u, g.width())?))
}

impl<'a> Arbitrary<'a> for Case {
    fn arbitrary(u: &mut Unstructured<'a>) -> arbitrary::Result<Case> {
        let h = u.int_in_range(1..=6)?;
        let w = u.int_in_range(1..=6)?;
        let blocked = (0..h * w)
            .map(|_| u.ratio(1, 5))
            .collect::<arbitrary::Result<Vec<bool>>>()?;
        let grid = Grid::new(h, w, blocked);
        let n = u.int_in_range(0..=5)?;
        let mut starts = Vec::new();
        let mut goals = Vec::new();
        for _ in 0..n {
            starts.push(pos(u, &grid)?);
            goals.push(pos(u, &grid)?);
        }
        // Sometimes a shape error on purpose.
        if u.ratio(1, 32)? {
            goals.pop();
        }
        let horizon = u.int_in_range(0..=7)?;
        let mut paths = Vec::new();
        let agents = if u.ratio(1, 32)? { n + 1 } else { n };
        for a in 0..agents {
            let len = if u.ratio(1, 24)? {
                u.int_in_range(0..=8)?
            } else {
                horizon + 1
            };
            let mut p = Vec::with_capacity(len);
            for t in 0..len {
                // Mostly legal-looking moves: start first, then stay or a unit step.
                let cell = if t == 0 && a < n && !u.ratio(1, 16)? {
                    starts[a]
                } else if t > 0 && !u.ratio(1, 8)? {
                    let prev: Pos = p[t - 1];
                    let (dr, dc) = *u.choose(&[(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)])?;
                    Pos::new(prev.row.saturating_add(dr), prev.col.saturating_add(dc))
                } else {
                    pos(u, &grid)?
                };
                p.push(cell);
            }
            paths.push(p);
        }
        // Often make a path end on its goal, so that plans that pass exist.
        for (a, p) in paths.iter().enumerate() {
            if a < goals.len() && u.ratio(1, 2)? {
                if let Some(&last) = p.last() {
                    goals[a] = last;
                }
            }
        }
        Ok(Case {
            grid,
            starts,
            goals,
            paths,
            require_goals: bool::arbitrary(u)?,
        })
    }
}

/// The documented rules, checked the slow and obvious way.
fn naive(c: &Case) -> Result<(), Violation> {
    let (g, n, paths) = (&c.grid, c.starts.len(), &c.paths);
    if c.goals.len() != n || paths.len() != n {
        return Err(Violation::AgentCount {
            starts: n,
            goals: c.goals.len(),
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
    for t in 0..horizon {
        for agent in 0..n {
            let cell = paths[agent][t];
            if t == 0 && cell != c.starts[agent] {
                return Err(Violation::WrongStart {
                    agent,
                    expected: c.starts[agent],
                    found: cell,
                });
            }
            if !g.in_bounds(cell) {
                return Err(Violation::OutOfBounds {
                    agent,
                    time: t,
                    cell,
                });
            }
            if !g.is_free(cell) {
                return Err(Violation::Obstacle {
                    agent,
                    time: t,
                    cell,
                });
            }
            if t > 0 {
                let from = paths[agent][t - 1];
                let d = (from.row as i64 - cell.row as i64).abs()
                    + (from.col as i64 - cell.col as i64).abs();
                if d > 1 {
                    return Err(Violation::Jump {
                        agent,
                        time: t,
                        from,
                        to: cell,
                    });
                }
            }
        }
        for second in 0..n {
            for first in 0..second {
                if paths[first][t] == paths[second][t] {
                    return Err(Violation::VertexConflict {
                        time: t,
                        first,
                        second,
                        cell: paths[second][t],
                    });
                }
            }
        }
        if t > 0 {
            for i in 0..n {
                for j in 0..n {
                    let (pi, pj) = (&paths[i], &paths[j]);
                    if i != j && pi[t - 1] != pi[t] && pi[t] == pj[t - 1] && pj[t] == pi[t - 1] {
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
    if c.require_goals {
        let last = horizon - 1;
        for agent in 0..n {
            let cell = paths[agent][last];
            if cell != c.goals[agent] {
                return Err(Violation::GoalNotReached {
                    agent,
                    time: last,
                    cell,
                    goal: c.goals[agent],
                });
            }
        }
    }
    Ok(())
}

fuzz_target!(|c: Case| {
    let got = validate(&c.grid, &c.starts, &c.goals, &c.paths, c.require_goals);
    assert_eq!(got, naive(&c), "{c:?}");
    if let Err(v) = got {
        assert!(!v.to_string().is_empty());
    }
});
