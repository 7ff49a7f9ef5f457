//! Hybrid expert guidance (spec §4.2 step 2 and §2.3): agents with no live agent nearby follow
//! single-agent A\* for one step instead of the network's argmax.

use crate::grid::{Action, Grid, Pos};
use crate::strategies::astar::{AgentObstacles, Astar};

/// `no_live_agent_nearby[a]`: no OTHER agent that is not on its own goal stands within Chebyshev
/// distance `rho` of `a` (the reference's `observe_infer` window, clipped at the map border).
/// Judged from `pos`, the positions at the start of the step.
///
/// O(cells + N·(2ρ+1)²): live agents are marked on a cell map, then each agent's window is read.
pub fn free_of_live_agents(grid: &Grid, pos: &[Pos], goals: &[Pos], rho: u32, out: &mut Vec<bool>) {
    let n = pos.len();
    assert_eq!(goals.len(), n, "one goal per agent");
    out.clear();
    out.resize(n, true);
    let mut live = vec![false; grid.len()];
    for (p, g) in pos.iter().zip(goals) {
        if p != g {
            live[grid.index(*p)] = true;
        }
    }
    // Guard: the window is clipped at the map border, so any rho beyond the larger side gives the
    // same answer as that side; clamping keeps `p.row ± rho` far from i32 overflow for any u32
    // rho (library callers can pass anything; the CLI allows 1..=64).
    let side = grid.height().max(grid.width()).min(i32::MAX as usize / 4);
    let rho = rho.min(side as u32) as i32;
    let (h, w) = (grid.height() as i32, grid.width() as i32);
    for (a, &p) in pos.iter().enumerate() {
        let rows = (p.row - rho).max(0)..=(p.row + rho).min(h - 1);
        'window: for r in rows {
            let row = r as usize * grid.width();
            for c in (p.col - rho).max(0)..=(p.col + rho).min(w - 1) {
                if live[row + c as usize] && (r, c) != (p.row, p.col) {
                    out[a] = false;
                    break 'window;
                }
            }
        }
    }
}

/// For each agent `a` in index order with `free[a]` and `pos[a] != goals[a]`: single-agent A\* of
/// `kind` on the static map with the **current** positions as the agent set; if a path exists,
/// `act[a]` becomes its first move (the network's action is dropped; Q values are left alone).
/// `guided[a]` tells which agents got an A\* move.
#[allow(clippy::too_many_arguments)]
pub fn guide(
    grid: &Grid,
    pos: &[Pos],
    goals: &[Pos],
    free: &[bool],
    kind: AgentObstacles,
    astar: &mut Astar,
    act: &mut [Action],
    guided: &mut Vec<bool>,
) {
    let n = pos.len();
    assert!(
        goals.len() == n && free.len() == n && act.len() == n,
        "one entry per agent"
    );
    guided.clear();
    guided.resize(n, false);
    for a in 0..n {
        if !free[a] || pos[a] == goals[a] {
            continue;
        }
        if let Some(m) = astar.first_move(grid, &[], kind, pos, goals, pos[a], goals[a]) {
            act[a] = m;
            guided[a] = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Action::*;

    fn p(r: i32, c: i32) -> Pos {
        Pos::new(r, c)
    }

    #[test]
    fn live_agents_within_chebyshev_radius() {
        let g = Grid::open(6, 6);
        // 0 at (0,0); 1 at (2,2) (Chebyshev 2 from 0), live; 2 at (5,5) on its goal; 3 at (4,5).
        let pos = [p(0, 0), p(2, 2), p(5, 5), p(4, 5)];
        let goals = [p(3, 3), p(0, 5), p(5, 5), p(0, 1)];
        let mut out = Vec::new();
        free_of_live_agents(&g, &pos, &goals, 2, &mut out);
        // 0 sees 1; 1 sees 0; 2 sees 3 (live); 3 sees only 2, which is finished.
        assert_eq!(out, vec![false, false, false, true]);
        free_of_live_agents(&g, &pos, &goals, 1, &mut out);
        assert_eq!(out, vec![true, true, false, true]);
        // An agent never counts itself, live or not; radius 0 sees nobody.
        free_of_live_agents(&g, &pos, &goals, 0, &mut out);
        assert_eq!(out, vec![true; 4]);
        // Large radius clipped at the border: everyone but the finished agent 2 is seen.
        free_of_live_agents(&g, &pos, &goals, 9, &mut out);
        assert_eq!(out, vec![false; 4]);
    }

    #[test]
    fn guidance_overrides_free_agents_not_on_goal() {
        let g = Grid::open(3, 3);
        let pos = [p(0, 0), p(2, 2), p(1, 1), p(0, 2)];
        let goals = [p(2, 0), p(2, 2), p(0, 1), p(0, 0)];
        // Agent 0 free → guided down; 1 on goal → untouched; 2 not free → untouched; 3 free →
        // guided left, toward its goal (0,0) although agent 0 stands there (the goal is seeded).
        let free = [true, true, false, true];
        let mut act = vec![Stay, Up, Right, Stay];
        let (mut guided, mut astar) = (Vec::new(), Astar::new(&g));
        guide(
            &g,
            &pos,
            &goals,
            &free,
            AgentObstacles::All,
            &mut astar,
            &mut act,
            &mut guided,
        );
        assert_eq!(guided, vec![true, false, false, true]);
        assert_eq!(act, vec![Down, Up, Right, Left]);
    }

    #[test]
    fn no_path_keeps_the_network_action() {
        let g = Grid::open(1, 3);
        let pos = [p(0, 0), p(0, 1)];
        let goals = [p(0, 2), p(0, 0)];
        let free = [true, false];
        let mut act = vec![Stay, Left];
        let (mut guided, mut astar) = (Vec::new(), Astar::new(&g));
        // A*1: agent 1 blocks the corridor → no path, act[0] stays.
        guide(
            &g,
            &pos,
            &goals,
            &free,
            AgentObstacles::All,
            &mut astar,
            &mut act,
            &mut guided,
        );
        assert_eq!((act[0], guided[0]), (Stay, false));
        // A*0 ignores agent 1: right, into the occupied cell (resolution settles that later).
        guide(
            &g,
            &pos,
            &goals,
            &free,
            AgentObstacles::None,
            &mut astar,
            &mut act,
            &mut guided,
        );
        assert_eq!((act[0], guided[0]), (Right, true));
    }
}
