//! Inference strategies: the rules that turn Q-values into collision-free moves, bit-exact with
//! the reference (`src/environment.py` of ai4co/eph-mapf; behaviour in
//! `shared/docs/reference-semantics.md` §4).
//!
//! - [`astar`]: the reference's single-agent A\* (backward search, LIFO ties) for guidance and AEP.
//! - [`resolve`]: Q-priority conflict resolution (`conflict_checker`, phases A–G).
//! - [`history`]: the 4-step position history that AEP's oscillation test reads.
//! - [`aep`]: the advanced escape policy, including its swapped loop variables.
//! - [`guidance`]: hybrid expert guidance (A\* for agents with no live agent nearby).

pub mod aep;
pub mod astar;
pub mod guidance;
pub mod history;
pub mod resolve;

use crate::grid::{Grid, Pos};

/// The reference's `torch.argmax` over one row: the first index holding the maximum.
///
/// A NaN counts as larger than everything (the first NaN wins), as in PyTorch's CPU kernel; a row
/// of only `-inf` gives 0. Network outputs are never NaN, so this only matters for robustness.
#[inline]
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate().skip(1) {
        let b = values[best];
        if b.is_nan() {
            break;
        }
        if v > b || v.is_nan() {
            best = i;
        }
    }
    best
}

/// Who stands where: a cell → agent index over the grid padded by one ring, so that the
/// off-grid cells a re-chosen move can aim at (one step outside the map) have an index too.
///
/// Entries are valid only for the current generation, so refilling costs O(N), not O(cells).
#[derive(Clone, Debug)]
pub(crate) struct Occupancy {
    height: usize,
    width: usize,
    stamp: Vec<u32>,
    agent: Vec<u32>,
    generation: u32,
}

/// Agents whose next cell is one given cell, in ascending index order. At most five agents can
/// share a next cell: the one standing on it and its four neighbours.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Group {
    ids: [u32; 5],
    len: usize,
}

impl Group {
    #[inline]
    pub(crate) fn as_slice(&self) -> &[u32] {
        &self.ids[..self.len]
    }

    #[inline]
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    fn insert_sorted(&mut self, id: u32) {
        // Bound: `i` starts at `len` ≤ 4 and only falls.
        let mut i = self.len;
        while i > 0 && self.ids[i - 1] > id {
            self.ids[i] = self.ids[i - 1];
            i -= 1;
        }
        self.ids[i] = id;
        self.len += 1;
    }
}

impl Occupancy {
    pub(crate) fn new(grid: &Grid) -> Occupancy {
        let cells = (grid.height() + 2) * (grid.width() + 2);
        Occupancy {
            height: grid.height(),
            width: grid.width(),
            stamp: vec![0; cells],
            agent: vec![0; cells],
            generation: 0,
        }
    }

    /// Index in the padded grid, or `None` more than one cell outside the map.
    #[inline]
    fn padded(&self, p: Pos) -> Option<usize> {
        let (r, c) = (p.row + 1, p.col + 1);
        if r < 0 || c < 0 || r as usize >= self.height + 2 || c as usize >= self.width + 2 {
            return None;
        }
        Some(r as usize * (self.width + 2) + c as usize)
    }

    /// Records `pos` (distinct cells, all on the map) as the current occupants.
    pub(crate) fn fill(&mut self, grid: &Grid, pos: &[Pos]) {
        if self.height != grid.height() || self.width != grid.width() {
            *self = Occupancy::new(grid);
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.fill(0);
            self.generation = 1;
        }
        for (a, &p) in pos.iter().enumerate() {
            let i = self.padded(p).expect("agent position off the map");
            self.stamp[i] = self.generation;
            self.agent[i] = a as u32;
        }
    }

    /// The agent standing on `p` (current positions), if any.
    #[inline]
    pub(crate) fn at(&self, p: Pos) -> Option<usize> {
        let i = self.padded(p)?;
        (self.stamp[i] == self.generation).then_some(self.agent[i] as usize)
    }

    /// All agents `b` with `next[b] == cell`, ascending. Relies on every `next[b]` being `pos[b]`
    /// or one of its four neighbours, so the candidates are the occupants of `cell` and its
    /// neighbours: O(1) instead of a scan over all agents.
    pub(crate) fn group_with_next(&self, cell: Pos, next: &[Pos]) -> Group {
        let mut g = Group::default();
        for (dr, dc) in [(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)] {
            if let Some(b) = self.at(Pos::new(cell.row + dr, cell.col + dc)) {
                if next[b] == cell {
                    g.insert_sorted(b as u32);
                }
            }
        }
        g
    }
}

/// Whether any two entries of `next` share a cell. O(N) with a caller-owned stamp buffer over
/// the padded grid (same layout as [`Occupancy`]).
pub(crate) fn has_shared_cell(
    occ: &Occupancy,
    next: &[Pos],
    seen: &mut Vec<u32>,
    gen: &mut u32,
) -> bool {
    if seen.len() != occ.stamp.len() {
        seen.clear();
        seen.resize(occ.stamp.len(), 0);
        *gen = 0;
    }
    *gen = gen.wrapping_add(1);
    if *gen == 0 {
        seen.fill(0);
        *gen = 1;
    }
    for &p in next {
        let i = occ
            .padded(p)
            .expect("next cell more than one step off the map");
        if seen[i] == *gen {
            return true;
        }
        seen[i] = *gen;
    }
    false
}

/// The reference's `checking_list`: the agents still "moving", in index order, plus a membership
/// flag for O(1) `in` tests. Removal keeps the order.
#[derive(Clone, Debug, Default)]
pub(crate) struct Movers {
    pub(crate) list: Vec<u32>,
    pub(crate) flag: Vec<bool>,
}

impl Movers {
    /// Starts with every agent whose `moving(a)` holds.
    pub(crate) fn reset(&mut self, n: usize, moving: impl Fn(usize) -> bool) {
        self.list.clear();
        self.flag.clear();
        self.flag.resize(n, false);
        for a in 0..n {
            if moving(a) {
                self.list.push(a as u32);
                self.flag[a] = true;
            }
        }
    }

    #[inline]
    pub(crate) fn contains(&self, a: usize) -> bool {
        self.flag[a]
    }

    /// Drops the agents whose flag was cleared.
    pub(crate) fn compact(&mut self) {
        let flag = &self.flag;
        self.list.retain(|&a| flag[a as usize]);
    }
}

/// "Swaps → both stay" (`Environment.step`'s swap round, `conflict_checker`'s phase F): scan the
/// movers in order; a mover `a` whose target is the current cell of `t` while `t` targets `a`'s
/// cell sends both back; restart after every fix. `forced[b]` is set for those sent back.
pub(crate) fn swaps_stay(
    occ: &Occupancy,
    pos: &[Pos],
    next: &mut [Pos],
    movers: &mut Movers,
    forced: &mut [bool],
) {
    // Bound: every restart first removes mover `a` (and its partner) from `movers`, so there are
    // at most N restarts of an O(N) scan.
    'scan: loop {
        for i in 0..movers.list.len() {
            let a = movers.list[i] as usize;
            let Some(t) = occ.at(next[a]) else {
                continue;
            };
            if next[t] != pos[a] {
                continue;
            }
            // The reference asserts this; it follows from next[b] == pos[b] for every non-mover.
            debug_assert!(movers.contains(t) && t != a);
            for b in [a, t] {
                next[b] = pos[b];
                movers.flag[b] = false;
                forced[b] = true;
            }
            movers.compact();
            continue 'scan;
        }
        return;
    }
}

/// "Shared cell → lowest index moves" (`Environment.step`'s collision round, `conflict_checker`'s
/// phase G): scan the movers in order; if others share `next[a]`, then, when all sharers are
/// movers, all but the lowest index go back, otherwise every mover among them goes back (the
/// reference's sort key is equal for all sharers, so its stable sort keeps index order); restart
/// after every fix. Going back can create new shared cells, which later passes catch.
pub(crate) fn shared_cells_stay(
    occ: &Occupancy,
    pos: &[Pos],
    next: &mut [Pos],
    movers: &mut Movers,
    forced: &mut [bool],
) {
    // Bound: `a` itself is in the group (it stands on or next to `next[a]`), so every restart
    // removes at least one mover (`a`, or a mover among `ids[1..]` when all sharers move): at
    // most N restarts of an O(N) scan.
    'scan: loop {
        for i in 0..movers.list.len() {
            let a = movers.list[i] as usize;
            let group = occ.group_with_next(next[a], next);
            if group.len() < 2 {
                continue;
            }
            let ids = group.as_slice();
            let all_moving = ids.iter().all(|&b| movers.contains(b as usize));
            let back = if all_moving { &ids[1..] } else { ids };
            for &b in back {
                let b = b as usize;
                if movers.contains(b) {
                    next[b] = pos[b];
                    movers.flag[b] = false;
                    forced[b] = true;
                }
            }
            movers.compact();
            continue 'scan;
        }
        return;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_first_max_and_all_neg_inf() {
        assert_eq!(argmax(&[0.1, 0.5, 0.5, 0.2, 0.0]), 1);
        assert_eq!(argmax(&[f32::NEG_INFINITY; 5]), 0);
        let mut q = [f32::NEG_INFINITY; 5];
        q[3] = -1e30;
        assert_eq!(argmax(&q), 3);
        assert_eq!(argmax(&[0.1, f32::NAN, 9.0, f32::NAN, 0.0]), 1);
    }

    #[test]
    fn occupancy_groups_include_off_grid_cells() {
        let g = Grid::open(2, 2);
        let pos = [Pos::new(0, 0), Pos::new(0, 1), Pos::new(1, 1)];
        let mut occ = Occupancy::new(&g);
        occ.fill(&g, &pos);
        assert_eq!(occ.at(Pos::new(0, 1)), Some(1));
        assert_eq!(occ.at(Pos::new(1, 0)), None);
        assert_eq!(occ.at(Pos::new(-1, 0)), None);
        assert_eq!(occ.at(Pos::new(-5, 0)), None);
        // agents 0 and 1 both aim at the off-grid cell above them? only 0 can reach (-1, 0)
        let next = [Pos::new(-1, 0), Pos::new(0, 0), Pos::new(0, 1)];
        assert_eq!(occ.group_with_next(Pos::new(-1, 0), &next).as_slice(), &[0]);
        assert_eq!(occ.group_with_next(Pos::new(0, 0), &next).as_slice(), &[1]);
        let next = [Pos::new(1, 0), Pos::new(0, 1), Pos::new(1, 0)];
        assert_eq!(
            occ.group_with_next(Pos::new(1, 0), &next).as_slice(),
            &[0, 2]
        );
        let (mut seen, mut gen) = (Vec::new(), 0);
        assert!(has_shared_cell(&occ, &next, &mut seen, &mut gen));
        assert!(!has_shared_cell(&occ, &pos, &mut seen, &mut gen));
    }
}
