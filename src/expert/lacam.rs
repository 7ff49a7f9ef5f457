//! LaCAM — Lazy Constraints Addition search for MAPF (Okumura, AAAI 2023): a complete planner
//! that searches over joint configurations, using constrained PIBT to generate each successor
//! and adding low-level constraints ("agent i goes to cell v") only when a configuration is
//! revisited. It finds a solution whenever one exists (given enough nodes), not a shortest one.
//!
//! Used as the expert whose first step labels states for imitation learning, and as a baseline.
//!
//! ```
//! use std::sync::Arc;
//! use eph::expert::lacam::{lacam, Limits};
//! use eph::observe::GoalFields;
//! use eph::{Grid, Pos};
//!
//! // A corridor with one side pocket: plain PIBT livelocks here, LaCAM does not.
//! let mut blocked = vec![false; 10];
//! for c in [5, 6, 8, 9] { blocked[c] = true; }
//! let grid = Arc::new(Grid::new(2, 5, blocked));
//! let (starts, goals) = (vec![Pos::new(0, 0), Pos::new(0, 4)], vec![Pos::new(0, 4), Pos::new(0, 0)]);
//! let fields = GoalFields::new(grid.clone(), &goals);
//! let plan = lacam(&grid, &fields, &starts, &goals, &Limits::default()).expect("solvable");
//! assert_eq!(plan.last().unwrap(), &goals);
//! ```

use std::collections::{HashMap, VecDeque};
use std::time::Instant;

use crate::grid::{Grid, Pos};
use crate::instance::generate::Rng;
use crate::observe::GoalFields;

const NONE: u32 = u32::MAX;

/// When to give up.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Maximum number of high-level nodes (distinct configurations) kept.
    pub max_nodes: usize,
    /// Wall-clock deadline.
    pub deadline: Option<Instant>,
    /// Seed of the tie-breaking and constraint-order randomness (results are deterministic for a
    /// given seed).
    pub seed: u64,
    /// Draw PIBT's tie-breaker afresh for every candidate of every call (as Okumura's LaCAM
    /// does), instead of one fixed random value per cell for the whole search. With fixed
    /// values an agent pushed off its goal at a pocket's entrance picks the same neighbour on
    /// every revisit, often the pocket itself (a swap PIBT cannot undo), and only a constraint
    /// on that low-priority agent, deep in the constraint tree, would change it: on generated
    /// pocket teams most searches then fail even at 200,000 nodes (`make_pockets`). Off by
    /// default because the shipped model's labels were made with fixed values.
    pub fresh_ties: bool,
    /// PIBT's swap operation (Okumura, LaCAM*, IJCAI 2023): where two agents must pass each
    /// other through a corridor, the one in front retreats and pulls the other after it until
    /// they reach a junction where they can pass. Without it the constraint tree must find the
    /// retreat agent by agent, and from a state where an agent parked inside a dead-end
    /// corridor must back out for another, most searches fail even at 20,000 nodes (see
    /// `imitation::pockets`). Off by default: the shipped model's labels were made without it.
    pub swap: bool,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_nodes: 200_000,
            deadline: None,
            seed: 0,
            fresh_ties: false,
            swap: false,
        }
    }
}

struct HighNode {
    config: Vec<u32>,
    parent: Option<usize>,
    priority: Vec<f64>,
    order: Vec<usize>,
    /// Low-level constraint nodes still to try (indices into `LowNodes`), breadth first.
    tree: VecDeque<usize>,
}

/// Constraint chains: each node adds "agent `who` moves to `cell`" to its parent's chain.
#[derive(Default)]
struct LowNodes {
    parent: Vec<u32>,
    who: Vec<u32>,
    cell: Vec<u32>,
    depth: Vec<u32>,
}

impl LowNodes {
    fn push(&mut self, parent: Option<usize>, who: usize, cell: u32) -> usize {
        let depth = parent.map_or(0, |p| self.depth[p] + 1);
        self.parent.push(parent.map_or(NONE, |p| p as u32));
        self.who.push(who as u32);
        self.cell.push(cell);
        self.depth.push(depth);
        self.who.len() - 1
    }
}

/// Searches for a plan from `starts` to `goals`; returns the configurations at t = 0..=T.
/// `None` when the limits are hit first.
pub fn lacam(
    grid: &Grid,
    fields: &GoalFields,
    starts: &[Pos],
    goals: &[Pos],
    limits: &Limits,
) -> Option<Vec<Vec<Pos>>> {
    let n = starts.len();
    let goal_cfg: Vec<u32> = goals.iter().map(|&g| grid.index(g) as u32).collect();
    let mut rng = Rng::new(limits.seed);
    let swap_goals = limits.swap.then(|| goal_cfg.clone());
    let mut gen = Generator::new(grid, n, &mut rng, limits.fresh_ties, swap_goals);
    let dist = |i: usize, c: u32| fields.distance(i, grid.pos(c as usize));

    let mut nodes: Vec<HighNode> = Vec::new();
    let mut low = LowNodes::default();
    let mut explored: HashMap<Vec<u32>, usize> = HashMap::new();
    let start_cfg: Vec<u32> = starts.iter().map(|&s| grid.index(s) as u32).collect();
    let priority: Vec<f64> = (0..n)
        .map(|i| dist(i, start_cfg[i]) as f64 / n.max(1) as f64)
        .collect();
    let root = new_node(start_cfg, None, priority, &mut low);
    explored.insert(root.config.clone(), 0);
    nodes.push(root);
    let mut open: Vec<usize> = vec![0];
    let mut next_cfg = vec![0u32; n];
    let mut steps = 0usize;
    while let Some(&top) = open.last() {
        steps += 1;
        if steps.is_multiple_of(256) && limits.deadline.is_some_and(|d| Instant::now() >= d) {
            return None;
        }
        if nodes[top].config == goal_cfg {
            return Some(backtrack(grid, &nodes, top));
        }
        let Some(c) = nodes[top].tree.pop_front() else {
            open.pop();
            continue;
        };
        let depth = low.depth[c] as usize;
        if depth < n {
            let i = nodes[top].order[depth];
            let here = nodes[top].config[i] as usize;
            let mut cells: Vec<u32> = vec![here as u32];
            grid.for_each_neighbour(here, |v| {
                if !grid.is_blocked_at(v) {
                    cells.push(v as u32);
                }
            });
            let len = cells.len();
            gen.rng.partial_shuffle(&mut cells, len);
            for v in cells {
                let child = low.push(Some(c), i, v);
                nodes[top].tree.push_back(child);
            }
        }
        if !gen.generate(grid, fields, &nodes[top], &low, c, &mut next_cfg) {
            continue;
        }
        if let Some(&seen) = explored.get(&next_cfg) {
            open.push(seen);
            continue;
        }
        if nodes.len() >= limits.max_nodes {
            return None;
        }
        let parent = &nodes[top];
        let priority: Vec<f64> = (0..n)
            .map(|i| {
                if dist(i, next_cfg[i]) != 0 {
                    parent.priority[i] + 1.0
                } else {
                    parent.priority[i] - parent.priority[i].floor()
                }
            })
            .collect();
        let node = new_node(next_cfg.clone(), Some(top), priority, &mut low);
        explored.insert(node.config.clone(), nodes.len());
        open.push(nodes.len());
        nodes.push(node);
    }
    None
}

fn new_node(
    config: Vec<u32>,
    parent: Option<usize>,
    priority: Vec<f64>,
    low: &mut LowNodes,
) -> HighNode {
    let mut order: Vec<usize> = (0..config.len()).collect();
    order.sort_by(|&a, &b| priority[b].total_cmp(&priority[a]).then(a.cmp(&b)));
    // The root of every constraint tree is the empty chain (who/cell unused at depth 0).
    let root = low.push(None, 0, NONE);
    HighNode {
        config,
        parent,
        priority,
        order,
        tree: VecDeque::from([root]),
    }
}

fn backtrack(grid: &Grid, nodes: &[HighNode], mut k: usize) -> Vec<Vec<Pos>> {
    let mut out = Vec::new();
    loop {
        out.push(
            nodes[k]
                .config
                .iter()
                .map(|&c| grid.pos(c as usize))
                .collect(),
        );
        match nodes[k].parent {
            Some(p) => k = p,
            None => break,
        }
    }
    out.reverse();
    out
}

/// PIBT under constraints: the configuration generator of LaCAM.
struct Generator<'r> {
    rng: &'r mut Rng,
    /// Random per-cell tie-breakers in [0, 1) for the candidate order.
    tie: Vec<f64>,
    /// Draw a tie-breaker per candidate instead ([`Limits::fresh_ties`]).
    fresh: bool,
    occupied_now: Vec<u32>,
    occupied_next: Vec<u32>,
    next: Vec<u32>,
    touched: Vec<usize>,
    /// With the swap operation ([`Limits::swap`]): each agent's goal cell; `None` without it.
    swap: Option<Vec<u32>>,
}

impl<'r> Generator<'r> {
    fn new(
        grid: &Grid,
        n: usize,
        rng: &'r mut Rng,
        fresh: bool,
        swap_goals: Option<Vec<u32>>,
    ) -> Generator<'r> {
        let tie = (0..grid.len()).map(|_| rng.unit_f64()).collect();
        Generator {
            rng,
            tie,
            fresh,
            occupied_now: vec![NONE; grid.len()],
            occupied_next: vec![NONE; grid.len()],
            next: vec![NONE; n],
            touched: Vec::new(),
            swap: swap_goals,
        }
    }

    /// Writes a successor of `node.config` that satisfies the constraint chain ending at `c`;
    /// false if the constraints collide or an agent cannot be placed.
    fn generate(
        &mut self,
        grid: &Grid,
        fields: &GoalFields,
        node: &HighNode,
        low: &LowNodes,
        c: usize,
        out: &mut [u32],
    ) -> bool {
        let cfg = &node.config;
        for (i, &v) in cfg.iter().enumerate() {
            self.occupied_now[v as usize] = i as u32;
            self.next[i] = NONE;
        }
        let ok = self.place(grid, fields, node, low, c);
        if ok {
            out.copy_from_slice(&self.next);
        }
        for &v in cfg {
            self.occupied_now[v as usize] = NONE;
        }
        for &v in &self.touched {
            self.occupied_next[v] = NONE;
        }
        self.touched.clear();
        ok
    }

    fn place(
        &mut self,
        grid: &Grid,
        fields: &GoalFields,
        node: &HighNode,
        low: &LowNodes,
        c: usize,
    ) -> bool {
        let cfg = &node.config;
        let mut k = c;
        while low.depth[k] > 0 {
            let (i, v) = (low.who[k] as usize, low.cell[k]);
            if self.occupied_next[v as usize] != NONE {
                return false;
            }
            // A constrained agent must not swap with another constrained agent.
            let j = self.occupied_now[v as usize];
            if j != NONE && self.next[j as usize] == cfg[i] {
                return false;
            }
            self.reserve(i, v);
            k = low.parent[k] as usize;
        }
        for &i in &node.order {
            if self.next[i] == NONE && !self.pibt(grid, fields, cfg, i) {
                return false;
            }
        }
        true
    }

    fn reserve(&mut self, i: usize, v: u32) {
        self.occupied_next[v as usize] = i as u32;
        self.touched.push(v as usize);
        self.next[i] = v;
    }

    fn pibt(&mut self, grid: &Grid, fields: &GoalFields, cfg: &[u32], i: usize) -> bool {
        let here = cfg[i];
        let mut cand = [(0f64, 0u32); 5];
        let mut len = 0;
        let fresh = self.fresh;
        let (tie, rng) = (&self.tie, &mut *self.rng);
        let mut push = |v: u32| {
            let t = if fresh {
                rng.unit_f64()
            } else {
                tie[v as usize]
            };
            cand[len] = (fields.distance(i, grid.pos(v as usize)) as f64 + t, v);
            len += 1;
        };
        push(here);
        grid.for_each_neighbour(here as usize, |v| {
            if !grid.is_blocked_at(v) {
                push(v as u32);
            }
        });
        let cand = &mut cand[..len];
        cand.sort_by(|a, b| a.0.total_cmp(&b.0));
        // The swap operation: retreat (candidates worst first) and pull the partner along.
        let partner = self.swap_partner(grid, fields, cfg, i, cand[0].1);
        if partner.is_some() {
            cand.reverse();
        }
        for (k, &(_, v)) in cand.iter().enumerate() {
            if self.occupied_next[v as usize] != NONE {
                continue;
            }
            let j = self.occupied_now[v as usize];
            if j != NONE && self.next[j as usize] == here {
                continue; // swap
            }
            self.reserve(i, v);
            if j != NONE
                && v != here
                && self.next[j as usize] == NONE
                && !self.pibt(grid, fields, cfg, j as usize)
            {
                continue;
            }
            // Only the retreat itself (the first candidate) pulls the partner into `here`.
            if let Some(p) = partner.filter(|_| k == 0) {
                if self.next[p] == NONE && self.occupied_next[here as usize] == NONE {
                    self.reserve(p, here);
                }
            }
            return true;
        }
        self.reserve(i, here);
        false
    }

    /// The agent that agent `i` (best candidate `best`) should swap with, if any: the agent on
    /// `best` when the two must pass each other and a junction ahead lets them; or, when `i`
    /// moves on, a neighbour that must pass `i` and can behind it (push and swap's clearing).
    fn swap_partner(
        &self,
        grid: &Grid,
        fields: &GoalFields,
        cfg: &[u32],
        i: usize,
        best: u32,
    ) -> Option<usize> {
        self.swap.as_ref()?;
        let here = cfg[i];
        let j = self.occupied_now[best as usize];
        if j != NONE
            && j as usize != i
            && self.next[j as usize] == NONE
            && self.swap_required(grid, fields, i, j as usize, here, best)
            && self.swap_possible(grid, best, here)
        {
            return Some(j as usize);
        }
        if best == here {
            return None;
        }
        let mut found = None;
        grid.for_each_neighbour(here as usize, |u| {
            let k = self.occupied_now[u];
            if found.is_none()
                && k != NONE
                && best != cfg[k as usize]
                && self.swap_required(grid, fields, k as usize, i, here, best)
                && self.swap_possible(grid, best, here)
            {
                found = Some(k as usize);
            }
        });
        found
    }

    /// The ways on from `v` other than back to `from`: cells not blocked, not `from`, and not a
    /// dead end held by an agent on its goal (it need not move). Their count, and the last one.
    fn ways_on(&self, grid: &Grid, v: u32, from: u32) -> (usize, u32) {
        let goals = self.swap.as_ref().expect("swap operation on");
        let (mut n, mut last) = (0, NONE);
        grid.for_each_neighbour(v as usize, |u| {
            let a = self.occupied_now[u];
            let settled = a != NONE && goals[a as usize] == u as u32 && grid.free_degree(u) == 1;
            if !grid.is_blocked_at(u) && u as u32 != from && !settled {
                n += 1;
                last = u as u32;
            }
        });
        (n, last)
    }

    /// Whether `pusher` (at `v_pusher`) and `puller` (at `v_puller`, the cell the pusher wants)
    /// must pass each other: follow the corridor the pusher is heading down while it brings the
    /// pusher nearer its goal; where it opens up (two ways on) they can pass without a swap.
    fn swap_required(
        &self,
        grid: &Grid,
        fields: &GoalFields,
        pusher: usize,
        puller: usize,
        mut v_pusher: u32,
        mut v_puller: u32,
    ) -> bool {
        let d = |a: usize, v: u32| fields.distance(a, grid.pos(v as usize));
        while d(pusher, v_puller) < d(pusher, v_pusher) {
            let (n, on) = self.ways_on(grid, v_puller, v_pusher);
            if n >= 2 {
                return false;
            }
            if n == 0 {
                break;
            }
            (v_pusher, v_puller) = (v_puller, on);
        }
        d(puller, v_pusher) < d(puller, v_puller)
            && (d(pusher, v_pusher) == 0 || d(pusher, v_puller) < d(pusher, v_pusher))
    }

    /// Whether retreating from `v_pusher` through `v_puller` reaches a cell with two ways on
    /// (where the pair can pass) before running into a dead end or back to the start.
    fn swap_possible(&self, grid: &Grid, v_pusher: u32, v_puller: u32) -> bool {
        let (origin, mut back, mut ahead) = (v_pusher, v_pusher, v_puller);
        // A corridor walk visits each cell once; the bound only guards against a cycle.
        for _ in 0..grid.len() {
            if ahead == origin {
                return false;
            }
            let (n, on) = self.ways_on(grid, ahead, back);
            if n >= 2 {
                return true;
            }
            if n == 0 {
                return false;
            }
            (back, ahead) = (ahead, on);
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::solution::{agent_paths, validate::validate};

    fn solve(grid: Grid, starts: Vec<Pos>, goals: Vec<Pos>) -> Vec<Vec<Pos>> {
        let grid = Arc::new(grid);
        let fields = GoalFields::new(grid.clone(), &goals);
        let plan = lacam(&grid, &fields, &starts, &goals, &Limits::default()).expect("solved");
        validate(&grid, &starts, &goals, &agent_paths(&plan), true).expect("valid plan");
        plan
    }

    #[test]
    fn solves_the_pocket_swap_that_pibt_cannot() {
        let mut blocked = vec![false; 10];
        for c in [5, 6, 8, 9] {
            blocked[c] = true;
        }
        solve(
            Grid::new(2, 5, blocked),
            vec![Pos::new(0, 0), Pos::new(0, 4)],
            vec![Pos::new(0, 4), Pos::new(0, 0)],
        );
    }

    #[test]
    fn solves_a_dense_rotation() {
        // Eight agents on a 3×3 ring around an obstacle, each going two cells clockwise.
        let mut blocked = vec![false; 9];
        blocked[4] = true;
        let ring = [
            (0, 0),
            (0, 1),
            (0, 2),
            (1, 2),
            (2, 2),
            (2, 1),
            (2, 0),
            (1, 0),
        ];
        let p = |k: usize| Pos::new(ring[k % 8].0, ring[k % 8].1);
        let starts: Vec<Pos> = (0..7).map(p).collect();
        let goals: Vec<Pos> = (0..7).map(|k| p(k + 2)).collect();
        solve(Grid::new(3, 3, blocked), starts, goals);
    }

    /// A T-shaped corridor: agent 0 parked at the dead end's mouth must back out past the
    /// junction so agent 1 can reach the dead end behind it. With the swap operation the
    /// search needs a handful of nodes; both plans are valid.
    #[test]
    fn the_swap_operation_backs_a_parked_agent_out() {
        // Row 0: dead end (0,0), corridor (0,1)..(0,3), junction (0,4) with a side cell (0,5)
        // and a column down from it.
        let (h, w) = (5, 6);
        let mut blocked = vec![true; h * w];
        for cell in blocked.iter_mut().take(w) {
            *cell = false; // row 0
        }
        for r in 0..5 {
            blocked[r * w + 4] = false; // column 4
        }
        let grid = Arc::new(Grid::new(h, w, blocked));
        let goals = vec![Pos::new(0, 2), Pos::new(0, 0)];
        let starts = vec![Pos::new(0, 2), Pos::new(4, 4)];
        let fields = GoalFields::new(grid.clone(), &goals);
        let mut nodes = [0usize; 2];
        for swap in [false, true] {
            // The smallest node budget that solves it.
            let solved_at = (1..=4000usize).find(|&max_nodes| {
                let limits = Limits {
                    max_nodes,
                    swap,
                    ..Limits::default()
                };
                let Some(plan) = lacam(&grid, &fields, &starts, &goals, &limits) else {
                    return false;
                };
                validate(&grid, &starts, &goals, &agent_paths(&plan), true).expect("valid plan");
                true
            });
            nodes[usize::from(swap)] = solved_at.expect("solved within 4000 nodes");
        }
        eprintln!("nodes needed without / with swap: {nodes:?}");
        assert!(nodes[1] <= 20, "with swap: {} nodes", nodes[1]);
        assert!(nodes[1] < nodes[0], "nodes without / with swap: {nodes:?}");
    }

    #[test]
    fn reports_unsolvable_within_limits() {
        // Two agents that must swap in a dead-end corridor: impossible.
        let grid = Arc::new(Grid::open(1, 3));
        let starts = vec![Pos::new(0, 0), Pos::new(0, 1)];
        let goals = vec![Pos::new(0, 1), Pos::new(0, 0)];
        let fields = GoalFields::new(grid.clone(), &goals);
        assert!(lacam(&grid, &fields, &starts, &goals, &Limits::default()).is_none());
    }
}
