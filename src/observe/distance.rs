//! Shortest 4-connected distances to one goal over the static map (the reference's per-goal
//! "heuristic map"), computed once per instance and shared read-only by every ensemble member.

use std::collections::VecDeque;

use crate::grid::{Grid, Pos};

/// Distance of a cell that cannot reach the goal (or is an obstacle).
pub const UNREACHABLE: u32 = u32::MAX;

/// BFS distances from `goal` to every cell, row-major. Obstacles and cells in other components are
/// [`UNREACHABLE`]. A blocked goal still gets distance 0 but spreads nowhere.
pub fn bfs_distances(grid: &Grid, goal: Pos) -> Vec<u32> {
    bfs_distances_avoiding(grid, goal, &[])
}

/// [`bfs_distances`] with the cells flagged in `avoid` (row-major; shorter slices leave the rest
/// open) treated as obstacles too, e.g. the cells of agents that stay where they are.
pub fn bfs_distances_avoiding(grid: &Grid, goal: Pos, avoid: &[bool]) -> Vec<u32> {
    let mut dist = vec![UNREACHABLE; grid.len()];
    if !grid.in_bounds(goal) {
        return dist;
    }
    let mut queue = VecDeque::new();
    let g = grid.index(goal);
    dist[g] = 0;
    if grid.is_blocked_at(g) {
        return dist;
    }
    queue.push_back(g);
    while let Some(i) = queue.pop_front() {
        let d = dist[i] + 1;
        grid.for_each_neighbour(i, |j| {
            if !grid.is_blocked_at(j)
                && dist[j] == UNREACHABLE
                && !avoid.get(j).copied().unwrap_or(false)
            {
                dist[j] = d;
                queue.push_back(j);
            }
        });
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_go_around_walls() {
        // . . .
        // . @ .
        // . @ .
        let g = Grid::new(
            3,
            3,
            vec![false, false, false, false, true, false, false, true, false],
        );
        let d = bfs_distances(&g, Pos::new(2, 0));
        assert_eq!(d[g.index(Pos::new(2, 2))], 6);
        assert_eq!(d[g.index(Pos::new(1, 1))], UNREACHABLE);
        assert_eq!(d[g.index(Pos::new(2, 0))], 0);
    }
}
