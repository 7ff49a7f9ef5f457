//! Seeded instance generators writing MovingAI `.map` + `.scen` pairs.
//!
//! - [`random_instance`]: square random maps as the EPH paper draws them (side `L`, obstacle
//!   density given or drawn from triangular(0, 0.33, 0.5)), reduced to one 4-connected region.
//! - [`warehouse_instance`]: a warehouse of our own parametrisation: a grid of rectangular shelf
//!   blocks separated by aisles, inside a free docking border.
//!
//! In both, every start and goal is a distinct free cell (the `2N` cells are pairwise distinct, so
//! no agent starts on its goal) and every goal is reachable from its start (all free cells form a
//! single 4-connected region).
//!
//! **Reproducibility.** All randomness comes from [`Rng`] (xoshiro256** seeded by SplitMix64,
//! implemented here, not borrowed from a crate whose value stability could change between
//! versions) with our own integer sampling. Only integer arithmetic and IEEE-754 operations that
//! are exactly rounded (`+ × ÷ sqrt`) are used, so a seed gives the same bytes on every machine.

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::path::{Path, PathBuf};

use super::movingai::{map_text, MAX_MAP_CELLS};
use super::Instance;
use crate::error::{Error, Result};
use crate::grid::{Grid, Pos, NO_REGION};

/// Small, fast, portable PRNG: xoshiro256** (Blackman & Vigna) with its state filled by
/// SplitMix64 from a 64-bit seed.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    pub fn new(seed: u64) -> Rng {
        let mut x = seed;
        let mut splitmix = || {
            x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        };
        Rng {
            s: [splitmix(), splitmix(), splitmix(), splitmix()],
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in `0..n` (`n ≥ 1`), without modulo bias (rejection).
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below(0)");
        let zone = u64::MAX - (u64::MAX - n + 1) % n; // largest multiple of n, minus 1
        loop {
            let v = self.next_u64();
            if v <= zone {
                return v % n;
            }
        }
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Shuffles the first `k` places of `v` with a uniformly random selection (partial
    /// Fisher–Yates): afterwards `v[..k]` is a uniform random `k`-sample in random order.
    pub fn partial_shuffle<T>(&mut self, v: &mut [T], k: usize) {
        let n = v.len();
        for i in 0..k.min(n) {
            let j = i + self.below((n - i) as u64) as usize;
            v.swap(i, j);
        }
    }
}

/// Triangular(0, 0.33, 0.5) by inverse CDF: the EPH paper's obstacle-density distribution.
pub fn triangular_density(rng: &mut Rng) -> f64 {
    let (a, c, b) = (0.0f64, 0.33f64, 0.5f64);
    let u = rng.unit_f64();
    let fc = (c - a) / (b - a);
    if u < fc {
        a + (u * (b - a) * (c - a)).sqrt()
    } else {
        b - ((1.0 - u) * (b - a) * (b - c)).sqrt()
    }
}

/// A generated instance before it is written out.
#[derive(Clone, Debug)]
pub struct Generated {
    pub grid: Grid,
    pub starts: Vec<Pos>,
    pub goals: Vec<Pos>,
}

impl Generated {
    /// Obstacle fraction of the final grid.
    pub fn density(&self) -> f64 {
        1.0 - self.grid.free_cells() as f64 / self.grid.len() as f64
    }

    pub fn instance(&self, name: impl Into<String>) -> Result<Instance> {
        Instance::new(
            name,
            std::sync::Arc::new(self.grid.clone()),
            self.starts.clone(),
            self.goals.clone(),
        )
    }

    /// The `.scen` text for this instance naming `map_file` (see [`scen_text`]).
    pub fn scen_text(&self, map_file: &str) -> String {
        scen_text(map_file, &self.grid, &self.starts, &self.goals)
    }

    /// Writes `DIR/NAME.map` and `DIR/NAME.scen` (creating `DIR`), returning both paths.
    pub fn write(&self, dir: &Path, name: &str) -> Result<(PathBuf, PathBuf)> {
        std::fs::create_dir_all(dir).map_err(|e| Error::write(dir, e))?;
        let map_path = dir.join(format!("{name}.map"));
        let scen_path = dir.join(format!("{name}.scen"));
        std::fs::write(&map_path, map_text(&self.grid)).map_err(|e| Error::write(&map_path, e))?;
        let scen = self.scen_text(&format!("{name}.map"));
        std::fs::write(&scen_path, scen).map_err(|e| Error::write(&scen_path, e))?;
        Ok((map_path, scen_path))
    }
}

/// Parameters of [`random_instance`].
#[derive(Clone, Debug, PartialEq)]
pub struct RandomParams {
    /// Side `L` of the square map.
    pub size: usize,
    /// Target obstacle density in `[0, 1)`; `None` draws it from triangular(0, 0.33, 0.5).
    pub density: Option<f64>,
    pub agents: usize,
    pub seed: u64,
}

/// A random `L × L` map with one 4-connected free region, and `agents` start/goal pairs.
///
/// Method: draw the density `d` (if not given), shuffle all cells into a random order, and make
/// the first `k` cells obstacles; then turn every free cell outside the largest 4-connected free
/// region (ties: the region found first in row-major order) into an obstacle. `k` is the largest
/// prefix (found by bisection) for which the final obstacle count stays at most `round(d·L²)`;
/// then the following cells of the order are added one by one where the count stays within that
/// target. So the final density is at most `d`, and in practice equal to it or a few cells short.
/// Returns the target density used with the instance.
pub fn random_instance(p: &RandomParams) -> Result<(Generated, f64)> {
    let l = p.size;
    if l == 0 || l.checked_mul(l).is_none_or(|c| c > MAX_MAP_CELLS) {
        return Err(Error::usage(
            format!("--size {l} is not a valid map side"),
            format!(
                "pass --size between 1 and {}",
                (MAX_MAP_CELLS as f64).sqrt() as usize
            ),
        ));
    }
    if let Some(d) = p.density {
        if !(d.is_finite() && (0.0..1.0).contains(&d)) {
            return Err(Error::usage(
                format!("--density {d} is not in [0, 1)"),
                "pass an obstacle fraction such as 0.3, or leave it out to draw one",
            ));
        }
    }
    check_agents(p.agents)?;
    let mut rng = Rng::new(p.seed);
    let density = p.density.unwrap_or_else(|| triangular_density(&mut rng));
    let cells = l * l;
    let mut order: Vec<usize> = (0..cells).collect();
    rng.partial_shuffle(&mut order, cells);
    let target = (density * cells as f64).round() as usize;
    let build = |k: usize| {
        let mut blocked = vec![false; cells];
        for &c in &order[..k] {
            blocked[c] = true;
        }
        keep_largest_region(l, l, &mut blocked);
        blocked
    };
    let obstacles = |b: &[bool]| b.iter().filter(|&&x| x).count();
    let (mut lo, mut hi) = (0usize, target);
    while lo < hi {
        let mid = lo + (hi - lo).div_ceil(2);
        if obstacles(&build(mid)) <= target {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    // Top up: the final count can jump past the target when one more obstacle seals a pocket,
    // so keep walking the order and add each next cell whose region fill stays within the target.
    // Work is capped at about 2^26 cell visits (so huge maps stop early; they overshoot little).
    let mut blocked = build(lo);
    let mut count = obstacles(&blocked);
    let max_tries = ((1usize << 26) / cells).max(16);
    for &c in order[lo..].iter().take(max_tries) {
        if count == target {
            break;
        }
        if blocked[c] {
            continue;
        }
        let mut trial = blocked.clone();
        trial[c] = true;
        keep_largest_region(l, l, &mut trial);
        let n = obstacles(&trial);
        if n <= target {
            blocked = trial;
            count = n;
        }
    }
    let grid = Grid::new(l, l, blocked);
    let (starts, goals) = place_agents(&grid, p.agents, &mut rng)?;
    Ok((
        Generated {
            grid,
            starts,
            goals,
        },
        density,
    ))
}

/// Parameters of [`warehouse_instance`]. The map is
/// `height = 2·border + shelf_rows·shelf_height + (shelf_rows−1)·aisle` by
/// `width = 2·border + shelf_cols·shelf_width + (shelf_cols−1)·aisle`; shelves are blocked,
/// aisles and the border are free.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WarehouseParams {
    /// Number of shelf blocks from top to bottom.
    pub shelf_rows: usize,
    /// Number of shelf blocks from left to right.
    pub shelf_cols: usize,
    /// Size of one shelf block in cells.
    pub shelf_height: usize,
    pub shelf_width: usize,
    /// Free cells between neighbouring shelf blocks (both directions).
    pub aisle: usize,
    /// Free docking border around the shelf area, in cells (≥ 1).
    pub border: usize,
    pub agents: usize,
    pub seed: u64,
}

impl Default for WarehouseParams {
    /// 6 × 7 shelves of 2 × 6 cells, aisles 2, border 4: a 30 × 62 map with 1356 free cells.
    fn default() -> Self {
        WarehouseParams {
            shelf_rows: 6,
            shelf_cols: 7,
            shelf_height: 2,
            shelf_width: 6,
            aisle: 2,
            border: 4,
            agents: 32,
            seed: 0,
        }
    }
}

/// A warehouse map (see [`WarehouseParams`]) with `agents` start/goal pairs drawn uniformly from
/// all free cells (border and aisles).
pub fn warehouse_instance(p: &WarehouseParams) -> Result<Generated> {
    let usage = |what: &str| {
        Error::usage(
            format!("warehouse layout: {what}"),
            "choose shelf counts and sizes ≥ 1, --border ≥ 1, and a map of at most 16M cells",
        )
    };
    if p.shelf_rows == 0 || p.shelf_cols == 0 || p.shelf_height == 0 || p.shelf_width == 0 {
        return Err(usage("shelf counts and sizes must be at least 1"));
    }
    if p.border == 0 {
        return Err(usage("--border must be at least 1 (the docking border)"));
    }
    let side = |n: usize, s: usize| -> Option<usize> {
        n.checked_mul(s)?
            .checked_add((n - 1).checked_mul(p.aisle)?)?
            .checked_add(p.border.checked_mul(2)?)
    };
    let (h, w) = match (
        side(p.shelf_rows, p.shelf_height),
        side(p.shelf_cols, p.shelf_width),
    ) {
        (Some(h), Some(w)) if h.checked_mul(w).is_some_and(|c| c <= MAX_MAP_CELLS) => (h, w),
        _ => return Err(usage("the map would be too large")),
    };
    check_agents(p.agents)?;
    let mut blocked = vec![false; h * w];
    for br in 0..p.shelf_rows {
        let r0 = p.border + br * (p.shelf_height + p.aisle);
        for bc in 0..p.shelf_cols {
            let c0 = p.border + bc * (p.shelf_width + p.aisle);
            for r in r0..r0 + p.shelf_height {
                blocked[r * w + c0..r * w + c0 + p.shelf_width].fill(true);
            }
        }
    }
    // The border ring connects every aisle, so this is a no-op; kept as a guarantee.
    keep_largest_region(h, w, &mut blocked);
    let grid = Grid::new(h, w, blocked);
    let mut rng = Rng::new(p.seed);
    let (starts, goals) = place_agents(&grid, p.agents, &mut rng)?;
    Ok(Generated {
        grid,
        starts,
        goals,
    })
}

fn check_agents(n: usize) -> Result<()> {
    if n == 0 {
        return Err(Error::usage(
            "--agents 0: an instance needs at least one agent",
            "pass --agents N with N >= 1",
        ));
    }
    Ok(())
}

/// `2N` distinct free cells in random order: starts are the first `N`, goals the next `N`.
fn place_agents(grid: &Grid, n: usize, rng: &mut Rng) -> Result<(Vec<Pos>, Vec<Pos>)> {
    let mut free: Vec<usize> = (0..grid.len())
        .filter(|&i| !grid.is_blocked_at(i))
        .collect();
    if n.checked_mul(2).is_none_or(|m| m > free.len()) {
        return Err(Error::usage(
            format!(
                "{n} agents need {} distinct free cells for their starts and goals, but the map has {}",
                n.saturating_mul(2),
                free.len()
            ),
            "use fewer agents, a larger map or a lower density",
        ));
    }
    rng.partial_shuffle(&mut free, 2 * n);
    let starts = free[..n].iter().map(|&i| grid.pos(i)).collect();
    let goals = free[n..2 * n].iter().map(|&i| grid.pos(i)).collect();
    Ok((starts, goals))
}

/// Blocks every free cell outside the largest 4-connected free region (ties: first found in
/// row-major order). Returns that region's size.
fn keep_largest_region(h: usize, w: usize, blocked: &mut [bool]) -> usize {
    let label = Grid::new(h, w, blocked.to_vec()).regions();
    let mut size = Vec::new();
    for &l in label.iter().filter(|&&l| l != NO_REGION) {
        if l as usize >= size.len() {
            size.resize(l as usize + 1, 0usize);
        }
        size[l as usize] += 1;
    }
    // The first region of the largest size (strictly larger replaces it).
    let (mut best, mut best_size) = (NO_REGION, 0);
    for (l, &n) in size.iter().enumerate() {
        if n > best_size {
            (best, best_size) = (l as u32, n);
        }
    }
    for (b, &l) in blocked.iter_mut().zip(&label) {
        if l != best {
            *b = true;
        }
    }
    best_size
}

/// Octile shortest-path length from `from` to `to` (the `.scen` "optimal length"): 8-connected
/// moves, orthogonal cost 1, diagonal cost √2, a diagonal allowed only when both orthogonal
/// neighbours it passes are free (no corner cutting; the MovingAI rule). `None` if unreachable.
/// The length is `s + d·√2` for the optimal path's counts of straight (`s`) and diagonal (`d`)
/// moves, evaluated once at the end, so it is exact to the last bit of that formula.
pub fn octile_distance(grid: &Grid, from: Pos, to: Pos) -> Option<f64> {
    #[derive(PartialEq)]
    struct Node {
        cost: f64,
        straight: u32,
        diag: u32,
        at: usize,
    }
    impl Eq for Node {}
    impl Ord for Node {
        fn cmp(&self, o: &Self) -> Ordering {
            o.cost.total_cmp(&self.cost).then(o.at.cmp(&self.at))
        }
    }
    impl PartialOrd for Node {
        fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
            Some(self.cmp(o))
        }
    }
    let key = |s: u32, d: u32| s as f64 + d as f64 * std::f64::consts::SQRT_2;
    if !grid.is_free(from) || !grid.is_free(to) {
        return None;
    }
    let mut best = vec![f64::INFINITY; grid.len()];
    let mut heap = BinaryHeap::new();
    let start = grid.index(from);
    best[start] = 0.0;
    heap.push(Node {
        cost: 0.0,
        straight: 0,
        diag: 0,
        at: start,
    });
    let goal = grid.index(to);
    while let Some(Node {
        cost,
        straight,
        diag,
        at,
    }) = heap.pop()
    {
        if at == goal {
            return Some(cost);
        }
        if cost > best[at] {
            continue;
        }
        let p = grid.pos(at);
        for (dr, dc) in [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (-1, 1),
            (1, -1),
            (1, 1),
        ] {
            let q = Pos::new(p.row + dr, p.col + dc);
            if !grid.is_free(q) {
                continue;
            }
            let diagonal = dr != 0 && dc != 0;
            if diagonal
                && !(grid.is_free(Pos::new(p.row + dr, p.col))
                    && grid.is_free(Pos::new(p.row, p.col + dc)))
            {
                continue;
            }
            let (s, d) = if diagonal {
                (straight, diag + 1)
            } else {
                (straight + 1, diag)
            };
            let c = key(s, d);
            let qi = grid.index(q);
            if c < best[qi] {
                best[qi] = c;
                heap.push(Node {
                    cost: c,
                    straight: s,
                    diag: d,
                    at: qi,
                });
            }
        }
    }
    None
}

/// `.scen` text (`version 1` + one line per agent): bucket = ⌊length / 4⌋, the map file name,
/// width, height, start x (column), start y (row), goal x, goal y, and the octile optimal length
/// ([`octile_distance`]) with 8 decimals, as MovingAI writes it. Unreachable pairs (which the
/// generators never produce) get length 0.
pub fn scen_text(map_file: &str, grid: &Grid, starts: &[Pos], goals: &[Pos]) -> String {
    let mut s = String::from("version 1\n");
    for (&a, &b) in starts.iter().zip(goals) {
        let len = octile_distance(grid, a, b).unwrap_or(0.0);
        let bucket = (len / 4.0).floor() as u64;
        s.push_str(&format!(
            "{bucket}\t{map_file}\t{}\t{}\t{}\t{}\t{}\t{}\t{len:.8}\n",
            grid.width(),
            grid.height(),
            a.col,
            a.row,
            b.col,
            b.row
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_and_xoshiro_are_the_published_algorithms() {
        // SplitMix64 reference outputs for seed 1234567 (Vigna's splitmix64.c) are the state.
        let r = Rng::new(1234567);
        assert_eq!(
            r.s,
            [
                6457827717110365317,
                3203168211198807973,
                9817491932198370423,
                4593380528125082431
            ]
        );
        // xoshiro256** from state {1, 2, 3, 4}: first output rotl(2·5, 7)·9 = 11520; the next
        // two as the reference C code (xoshiro256starstar.c) gives them.
        let mut r = Rng { s: [1, 2, 3, 4] };
        assert_eq!(r.next_u64(), 11520);
        assert_eq!(r.next_u64(), 0);
        assert_eq!(r.next_u64(), 1509978240);
    }

    #[test]
    fn below_is_in_range_and_unit_in_0_1() {
        let mut r = Rng::new(7);
        for n in [1u64, 2, 3, 10, 1 << 40, u64::MAX] {
            for _ in 0..100 {
                assert!(r.below(n) < n);
            }
        }
        for _ in 0..1000 {
            let u = r.unit_f64();
            assert!((0.0..1.0).contains(&u));
            let d = triangular_density(&mut r);
            assert!((0.0..=0.5).contains(&d));
        }
    }

    #[test]
    fn random_map_is_connected_near_target_and_seeded() {
        let p = RandomParams {
            size: 40,
            density: Some(0.3),
            agents: 64,
            seed: 5,
        };
        let (g, d) = random_instance(&p).unwrap();
        assert_eq!(d, 0.3);
        assert_eq!(
            g.grid.free_cells(),
            1120,
            "exactly round(0.3 * 1600) obstacles"
        );
        let mut blocked = g.grid.cells().to_vec();
        let region = keep_largest_region(40, 40, &mut blocked);
        assert_eq!(region, g.grid.free_cells(), "one region");
        let inst = g.instance("r").unwrap();
        assert_eq!(inst.check_reachable().unwrap().len(), 64);
        let (g2, _) = random_instance(&p).unwrap();
        assert_eq!(g.grid, g2.grid);
        assert_eq!(g.starts, g2.starts);
        let (g3, _) = random_instance(&RandomParams {
            seed: 6,
            ..p.clone()
        })
        .unwrap();
        assert_ne!(g.grid, g3.grid);
        for seed in 0..20 {
            let (g, drawn) = random_instance(&RandomParams {
                density: None,
                seed,
                ..p.clone()
            })
            .unwrap();
            assert!((0.0..=0.5).contains(&drawn));
            let target = (drawn * 1600.0).round() as usize;
            let obstacles = 1600 - g.grid.free_cells();
            assert!(
                obstacles <= target && obstacles + 2 >= target,
                "{obstacles} vs {target}"
            );
        }
    }

    #[test]
    fn random_map_errors() {
        let p = RandomParams {
            size: 4,
            density: Some(0.0),
            agents: 9,
            seed: 1,
        };
        let e = random_instance(&p).unwrap_err().to_string();
        assert!(e.contains("9 agents need 18 distinct free cells"), "{e}");
        for d in [1.0, -0.1, f64::NAN] {
            let e = random_instance(&RandomParams {
                density: Some(d),
                ..p.clone()
            })
            .unwrap_err();
            assert!(e.to_string().contains("is not in [0, 1)"), "{e}");
        }
        let e = random_instance(&RandomParams {
            size: 0,
            ..p.clone()
        })
        .unwrap_err();
        assert!(e.to_string().contains("--size 0"), "{e}");
        let e = random_instance(&RandomParams {
            size: 5000,
            ..p.clone()
        })
        .unwrap_err();
        assert!(e.to_string().contains("--size 5000"), "{e}");
        let e = random_instance(&RandomParams { agents: 0, ..p }).unwrap_err();
        assert!(e.to_string().contains("--agents 0"), "{e}");
    }

    #[test]
    fn warehouse_layout() {
        let g = warehouse_instance(&WarehouseParams::default()).unwrap();
        assert_eq!((g.grid.height(), g.grid.width()), (30, 62));
        assert_eq!(g.grid.free_cells(), 30 * 62 - 6 * 7 * 2 * 6);
        let rows = g.grid.to_rows();
        assert_eq!(rows[0], ".".repeat(62));
        assert_eq!(&rows[4][..14], "....@@@@@@..@@");
        assert_eq!(rows[6], ".".repeat(62));
        g.instance("w").unwrap().check_reachable().unwrap();
        let bad = WarehouseParams {
            border: 0,
            ..WarehouseParams::default()
        };
        assert!(warehouse_instance(&bad)
            .unwrap_err()
            .to_string()
            .contains("--border"));
    }

    #[test]
    fn octile_lengths() {
        // . . .
        // . @ .
        // . . .
        let mut b = vec![false; 9];
        b[4] = true;
        let g = Grid::new(3, 3, b);
        let d = |a, b| octile_distance(&g, a, b).unwrap();
        assert_eq!(d(Pos::new(0, 0), Pos::new(0, 2)), 2.0);
        // No corner cutting: (0,1)→(1,2) would pass the blocked (1,1), so the path is
        // (0,0)→(0,1)→(0,2)→(1,2).
        assert_eq!(d(Pos::new(0, 0), Pos::new(1, 2)), 3.0);
        assert_eq!(d(Pos::new(0, 0), Pos::new(0, 0)), 0.0);
        let open = Grid::open(5, 5);
        let e = octile_distance(&open, Pos::new(0, 0), Pos::new(4, 2)).unwrap();
        assert_eq!(e, 2.0 + 2.0 * std::f64::consts::SQRT_2);
        assert_eq!(octile_distance(&g, Pos::new(0, 0), Pos::new(1, 1)), None);
    }

    #[test]
    fn scen_text_format() {
        let g = Grid::open(2, 9);
        let t = scen_text("x.map", &g, &[Pos::new(0, 0)], &[Pos::new(1, 8)]);
        assert_eq!(t, "version 1\n2\tx.map\t9\t2\t0\t0\t8\t1\t8.41421356\n");
    }
}

/// Parameters of [`rooms_instance`].
#[derive(Clone, Debug, PartialEq)]
pub struct RoomsParams {
    pub height: usize,
    pub width: usize,
    /// Side of one room including its wall, in cells (≥ 3).
    pub room: usize,
    /// Fraction of the remaining free cells turned into scattered obstacles, in `[0, 0.5)`.
    pub clutter: f64,
    pub agents: usize,
    pub seed: u64,
}

/// Rooms and doors (a game-map-like layout of our own): walls every `room` cells in both
/// directions, one or two doors (1–2 cells wide) in each wall segment between neighbouring rooms,
/// scattered clutter, then reduced to the largest 4-connected region. Starts and goals as in
/// [`random_instance`].
pub fn rooms_instance(p: &RoomsParams) -> Result<Generated> {
    let (h, w) = (p.height, p.width);
    if p.room < 3 || h < p.room || w < p.room || h.saturating_mul(w) > MAX_MAP_CELLS {
        return Err(Error::usage(
            format!("rooms layout {h}x{w} with rooms of {}", p.room),
            "choose a room side of at least 3 and a map at least one room large",
        ));
    }
    if !(p.clutter.is_finite() && (0.0..0.5).contains(&p.clutter)) {
        return Err(Error::usage(
            format!("clutter {} is not in [0, 0.5)", p.clutter),
            "pass a fraction such as 0.1",
        ));
    }
    check_agents(p.agents)?;
    let mut rng = Rng::new(p.seed);
    let mut blocked = vec![false; h * w];
    let r = p.room;
    for row in 0..h {
        for col in 0..w {
            if (row % r == r - 1 && row + 1 < h) || (col % r == r - 1 && col + 1 < w) {
                blocked[row * w + col] = true;
            }
        }
    }
    // Doors: each wall segment between two rooms gets 1-2 openings of width 1-2.
    let open_door = |blocked: &mut [bool], cells: &[usize], rng: &mut Rng| {
        let len = cells.len();
        if len == 0 {
            return;
        }
        for _ in 0..1 + rng.below(2) {
            let width = (1 + rng.below(2) as usize).min(len);
            let at = rng.below((len - width + 1) as u64) as usize;
            for &c in &cells[at..at + width] {
                blocked[c] = false;
            }
        }
    };
    for wall_row in (r - 1..h - 1).step_by(r) {
        for c0 in (0..w).step_by(r) {
            let cells: Vec<usize> = (c0..(c0 + r - 1).min(w))
                .map(|c| wall_row * w + c)
                .collect();
            open_door(&mut blocked, &cells, &mut rng);
        }
    }
    for wall_col in (r - 1..w - 1).step_by(r) {
        for r0 in (0..h).step_by(r) {
            let cells: Vec<usize> = (r0..(r0 + r - 1).min(h))
                .map(|row| row * w + wall_col)
                .collect();
            open_door(&mut blocked, &cells, &mut rng);
        }
    }
    let threshold = (p.clutter * (1u64 << 32) as f64) as u64;
    for b in blocked.iter_mut() {
        if !*b && (rng.next_u64() >> 32) < threshold {
            *b = true;
        }
    }
    keep_largest_region(h, w, &mut blocked);
    let grid = Grid::new(h, w, blocked);
    let (starts, goals) = place_agents(&grid, p.agents, &mut rng)?;
    Ok(Generated {
        grid,
        starts,
        goals,
    })
}
