//! The world: a 4-connected grid of free and blocked cells, positions and the five actions.
//!
//! Positions are `(row, col)` with row 0 at the top, exactly as the reference stores them; the
//! MovingAI `x`/`y` convention is converted at the file boundary and nowhere else.

use std::fmt;

/// A cell as `(row, col)`. Signed so that `pos + action` can leave the grid and be rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct Pos {
    pub row: i32,
    pub col: i32,
}

impl Pos {
    pub const fn new(row: i32, col: i32) -> Self {
        Pos { row, col }
    }

    /// The cell reached by `action`; may be off the grid.
    #[inline]
    pub fn step(self, action: Action) -> Pos {
        let (dr, dc) = action.delta();
        Pos::new(self.row + dr, self.col + dc)
    }

    /// 4-connected (Manhattan) distance.
    #[inline]
    pub fn manhattan(self, other: Pos) -> u32 {
        self.row.abs_diff(other.row) + self.col.abs_diff(other.col)
    }
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "(row {}, col {})", self.row, self.col)
    }
}

/// The five actions, numbered as the reference's `ACTION_LIST` (and the network's outputs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Action {
    Up = 0,
    Down = 1,
    Left = 2,
    Right = 3,
    Stay = 4,
}

impl Action {
    /// All actions in network order.
    pub const ALL: [Action; 5] = [
        Action::Up,
        Action::Down,
        Action::Left,
        Action::Right,
        Action::Stay,
    ];

    /// `(Δrow, Δcol)`.
    #[inline]
    pub const fn delta(self) -> (i32, i32) {
        match self {
            Action::Up => (-1, 0),
            Action::Down => (1, 0),
            Action::Left => (0, -1),
            Action::Right => (0, 1),
            Action::Stay => (0, 0),
        }
    }

    #[inline]
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The action with network index `i` (0..5).
    #[inline]
    pub fn from_index(i: usize) -> Action {
        Action::ALL[i]
    }

    /// The action that moves `from` to the 4-neighbour (or same cell) `to`.
    pub fn between(from: Pos, to: Pos) -> Option<Action> {
        match (to.row - from.row, to.col - from.col) {
            (-1, 0) => Some(Action::Up),
            (1, 0) => Some(Action::Down),
            (0, -1) => Some(Action::Left),
            (0, 1) => Some(Action::Right),
            (0, 0) => Some(Action::Stay),
            _ => None,
        }
    }
}

/// The [`Grid::regions`] label of a blocked cell.
pub const NO_REGION: u32 = u32::MAX;

/// A rectangular 4-connected grid. Cells are stored row-major; `true` = blocked.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grid {
    height: usize,
    width: usize,
    blocked: Vec<bool>,
}

impl Grid {
    /// Builds a grid from row-major `blocked` flags, or says why it cannot (size mismatch, an
    /// empty or overflowing size). The checked form for callers that build grids from data.
    pub fn try_new(height: usize, width: usize, blocked: Vec<bool>) -> crate::error::Result<Grid> {
        match height.checked_mul(width) {
            Some(n) if n == blocked.len() && n > 0 => Ok(Grid::new(height, width, blocked)),
            _ => Err(crate::error::Error::usage(
                format!(
                    "a {height} x {width} grid needs {} cells, but {} were given",
                    height.saturating_mul(width),
                    blocked.len()
                ),
                "give exactly height * width (> 0) blocked flags, row-major",
            )),
        }
    }

    /// Builds a grid from row-major `blocked` flags. Panics if the length is not `height * width`
    /// (a programming error; readers check sizes first, and [`Grid::try_new`] reports it instead).
    pub fn new(height: usize, width: usize, blocked: Vec<bool>) -> Grid {
        assert_eq!(blocked.len(), height * width, "grid size mismatch");
        Grid {
            height,
            width,
            blocked,
        }
    }

    /// A grid with no obstacles.
    pub fn open(height: usize, width: usize) -> Grid {
        Grid::new(height, width, vec![false; height * width])
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of cells, `height * width`.
    pub fn len(&self) -> usize {
        self.blocked.len()
    }

    pub fn is_empty(&self) -> bool {
        self.blocked.is_empty()
    }

    /// Row-major blocked flags.
    pub fn cells(&self) -> &[bool] {
        &self.blocked
    }

    #[inline]
    pub fn in_bounds(&self, p: Pos) -> bool {
        p.row >= 0 && p.col >= 0 && (p.row as usize) < self.height && (p.col as usize) < self.width
    }

    /// Flat index of an in-bounds cell.
    #[inline]
    pub fn index(&self, p: Pos) -> usize {
        debug_assert!(self.in_bounds(p));
        p.row as usize * self.width + p.col as usize
    }

    #[inline]
    pub fn pos(&self, index: usize) -> Pos {
        Pos::new((index / self.width) as i32, (index % self.width) as i32)
    }

    /// In bounds and not an obstacle.
    #[inline]
    pub fn is_free(&self, p: Pos) -> bool {
        self.in_bounds(p) && !self.blocked[self.index(p)]
    }

    /// Blocked flag of an in-bounds cell.
    #[inline]
    pub fn is_blocked_at(&self, index: usize) -> bool {
        self.blocked[index]
    }

    /// Calls `f` with the flat index of each in-bounds 4-neighbour of cell `index`, in the order
    /// up, down, left, right.
    #[inline]
    pub fn for_each_neighbour(&self, index: usize, mut f: impl FnMut(usize)) {
        let (w, r, c) = (self.width, index / self.width, index % self.width);
        if r > 0 {
            f(index - w);
        }
        if r + 1 < self.height {
            f(index + w);
        }
        if c > 0 {
            f(index - 1);
        }
        if c + 1 < w {
            f(index + 1);
        }
    }

    /// How many of cell `index`'s 4-neighbours are free (1: a dead end).
    pub fn free_degree(&self, index: usize) -> usize {
        let mut k = 0;
        self.for_each_neighbour(index, |v| k += usize::from(!self.blocked[v]));
        k
    }

    pub fn free_cells(&self) -> usize {
        self.blocked.iter().filter(|b| !**b).count()
    }

    /// The 4-connected region of every cell: free cells get 0, 1, ... in the row-major order of
    /// each region's first cell, blocked cells [`NO_REGION`]. Two free cells are connected exactly
    /// when their labels are equal, so one pass answers every start–goal reachability question.
    pub fn regions(&self) -> Vec<u32> {
        let mut label = vec![NO_REGION; self.len()];
        let mut stack = Vec::new();
        let mut next = 0u32;
        for seed in 0..self.len() {
            if self.blocked[seed] || label[seed] != NO_REGION {
                continue;
            }
            label[seed] = next;
            stack.push(seed);
            while let Some(i) = stack.pop() {
                self.for_each_neighbour(i, |j| {
                    if !self.blocked[j] && label[j] == NO_REGION {
                        label[j] = next;
                        stack.push(j);
                    }
                });
            }
            next += 1;
        }
        label
    }

    /// Rows as strings of `.` (free) and `@` (blocked), the test-set JSON convention.
    pub fn to_rows(&self) -> Vec<String> {
        self.blocked
            .chunks(self.width.max(1))
            .map(|r| r.iter().map(|&b| if b { '@' } else { '.' }).collect())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_label_connected_free_cells_alike() {
        // .@.
        // .@.
        // ...   one region: the bottom row joins the two columns.
        let g = Grid::new(3, 3, [0, 1, 0, 0, 1, 0, 0, 0, 0].map(|b| b == 1).to_vec());
        let r = g.regions();
        assert_eq!(r[1], NO_REGION);
        assert!(r.iter().filter(|&&l| l != NO_REGION).all(|&l| l == 0));
        // Without the bottom row the blocked column splits them: labels in row-major order.
        let split = Grid::new(2, 3, [0, 1, 0, 0, 1, 0].map(|b| b == 1).to_vec());
        assert_eq!(split.regions(), vec![0, NO_REGION, 1, 0, NO_REGION, 1]);
    }

    #[test]
    fn actions_round_trip() {
        let p = Pos::new(3, 3);
        for a in Action::ALL {
            assert_eq!(Action::between(p, p.step(a)), Some(a));
            assert_eq!(Action::from_index(a.index()), a);
        }
        assert_eq!(Action::between(p, Pos::new(5, 3)), None);
    }

    #[test]
    fn try_new_reports_size_mismatch() {
        assert!(Grid::try_new(2, 3, vec![false; 6]).is_ok());
        assert!(Grid::try_new(2, 3, vec![false; 5]).is_err());
        assert!(Grid::try_new(0, 3, vec![]).is_err());
        assert!(Grid::try_new(usize::MAX, 3, vec![]).is_err());
    }

    #[test]
    fn bounds_and_obstacles() {
        let g = Grid::new(2, 3, vec![false, true, false, false, false, false]);
        assert!(g.is_free(Pos::new(0, 0)));
        assert!(!g.is_free(Pos::new(0, 1)));
        assert!(!g.is_free(Pos::new(-1, 0)));
        assert!(!g.is_free(Pos::new(0, 3)));
        assert!(!g.is_free(Pos::new(2, 0)));
        assert_eq!(g.free_cells(), 5);
        assert_eq!(g.pos(g.index(Pos::new(1, 2))), Pos::new(1, 2));
        assert_eq!(g.to_rows(), vec![".@.", "..."]);
    }
}
