//! Inputs: MovingAI maps and scenarios, EPH test sets, generated instances.
//!
//! Every reader turns a file into an [`Instance`]: a grid, one start and one goal per agent (agent
//! order is the file's order and is significant everywhere), and an optional step cap. Readers
//! report malformed input as [`Error::Parse`] with file, line and column; an input that parses but
//! does not describe a valid problem is an [`Error::Instance`]. No reader panics on bad input.
//!
//! - [`movingai`]: `.map` and `.scen` files (the MovingAI benchmark formats).
//! - [`testset`]: the EPH test-set JSON files (`--instances FILE --index K`).
//! - [`generate`]: seeded random and warehouse instance generators writing `.map` + `.scen`.

pub mod generate;
pub mod movingai;
pub mod testset;

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::error::{Error, Location, Result};
use crate::grid::{Grid, Pos};
use crate::observe::distance::{bfs_distances, UNREACHABLE};

pub use testset::TestSet;

/// A MAPF problem: a grid, and for each agent `i` a start `starts[i]` and a goal `goals[i]`.
#[derive(Clone, Debug)]
pub struct Instance {
    /// A short label for reports, e.g. `den312d_4agents#7` or `den312d-random-1_32agents`.
    pub name: String,
    pub grid: Arc<Grid>,
    pub starts: Vec<Pos>,
    pub goals: Vec<Pos>,
    /// The step cap stored with the instance (EPH test sets carry one). When `None`, use
    /// [`reference_step_cap`] or ask the user; see [`Instance::step_cap`].
    pub max_steps: Option<usize>,
}

impl Instance {
    /// Builds an instance after checking it: at least one agent, as many goals as starts, every
    /// start and goal in bounds and on a free cell, starts pairwise distinct and goals pairwise
    /// distinct. An agent may start on its own goal. Errors are [`Error::Instance`] naming the
    /// agent (0-based index) and the cell. `max_steps` is `None`.
    pub fn new(
        name: impl Into<String>,
        grid: Arc<Grid>,
        starts: Vec<Pos>,
        goals: Vec<Pos>,
    ) -> Result<Instance> {
        if starts.is_empty() {
            return Err(Error::instance(
                "the instance has no agents",
                "give at least one start/goal pair",
            ));
        }
        if starts.len() != goals.len() {
            return Err(Error::instance(
                format!(
                    "{} starts but {} goals; every agent needs exactly one of each",
                    starts.len(),
                    goals.len()
                ),
                "list one goal for every start, in the same agent order",
            ));
        }
        let (h, w) = (grid.height(), grid.width());
        for (what, cells) in [("start", &starts), ("goal", &goals)] {
            let mut seen: HashMap<Pos, usize> = HashMap::with_capacity(cells.len());
            for (agent, &p) in cells.iter().enumerate() {
                if !grid.in_bounds(p) {
                    return Err(Error::instance(
                        format!("agent {agent}'s {what} {p} is outside the {h}x{w} grid (rows 0..{h}, cols 0..{w})"),
                        format!("move agent {agent}'s {what} inside the grid"),
                    ));
                }
                if !grid.is_free(p) {
                    return Err(Error::instance(
                        format!("agent {agent}'s {what} {p} is on an obstacle"),
                        format!("move agent {agent}'s {what} to a free cell"),
                    ));
                }
                if let Some(other) = seen.insert(p, agent) {
                    return Err(Error::instance(
                        format!("agents {other} and {agent} have the same {what} {p}"),
                        format!("give every agent its own {what} cell"),
                    ));
                }
            }
        }
        Ok(Instance {
            name: name.into(),
            grid,
            starts,
            goals,
            max_steps: None,
        })
    }

    pub fn num_agents(&self) -> usize {
        self.starts.len()
    }

    /// The step cap to use: the instance's own `max_steps` if it has one, else the reference's
    /// cap for this map kind ([`reference_step_cap`]); `None` means the caller must choose one.
    pub fn step_cap(&self) -> Option<usize> {
        self.max_steps.or_else(|| reference_step_cap(&self.grid))
    }

    /// Per-agent 4-connected shortest start–goal distance (in agent order). A goal that cannot be
    /// reached from its start is an [`Error::Instance`] naming the first such agent.
    pub fn check_reachable(&self) -> Result<Vec<u32>> {
        let mut out = Vec::with_capacity(self.num_agents());
        for (agent, (&s, &g)) in self.starts.iter().zip(&self.goals).enumerate() {
            let d = if s == g {
                0
            } else {
                bfs_distances(&self.grid, g)[self.grid.index(s)]
            };
            if d == UNREACHABLE {
                return Err(unreachable(agent, s, g));
            }
            out.push(d);
        }
        Ok(out)
    }

    /// The first agent whose goal lies in another 4-connected region than its start, if any:
    /// one labelling pass over the map, so readers can check it before any per-goal search.
    pub fn unreachable_agent(&self) -> Option<usize> {
        let region = self.grid.regions();
        let at = |p: Pos| region[self.grid.index(p)];
        (0..self.num_agents()).find(|&a| at(self.starts[a]) != at(self.goals[a]))
    }
}

/// The error for agent `agent`, whose goal `goal` cannot be reached from `start`.
pub(crate) fn unreachable(agent: usize, start: Pos, goal: Pos) -> Error {
    Error::instance(
        format!("agent {agent}'s goal {goal} cannot be reached from its start {start} by 4-connected moves"),
        format!("put agent {agent}'s start and goal in the same connected region of free cells"),
    )
}

/// The reference's episode step cap by map kind (reference-semantics §5): 40 rows → 256,
/// 80 rows → 386, the warehouse map (63×161) → 512, den312d (81×65) → 256. `None` for any other
/// map: the caller then has to ask for a cap (`--max-steps`). An instance's own
/// [`Instance::max_steps`] (from test-set JSON) takes precedence over this.
pub fn reference_step_cap(grid: &Grid) -> Option<usize> {
    match (grid.height(), grid.width()) {
        (40, _) => Some(256),
        (80, _) => Some(386),
        (63, 161) => Some(512),
        (81, 65) => Some(256),
        _ => None,
    }
}

/// Where an instance comes from (the CLI's `--scen ...` or `--instances ... --index K`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// A MovingAI `.scen` file. `agents: Some(n)` takes its first `n` lines (default: all). The
    /// map is the file named in the scen, looked up in the scen's folder, unless `map` is given.
    Scen {
        path: PathBuf,
        agents: Option<usize>,
        map: Option<PathBuf>,
    },
    /// Instance `index` (0-based) of an EPH test-set JSON file.
    TestSet { path: PathBuf, index: usize },
}

impl Source {
    pub fn load(&self) -> Result<Instance> {
        match self {
            Source::Scen { path, agents, map } => {
                movingai::load_scen_instance(path, *agents, map.as_deref())
            }
            Source::TestSet { path, index } => TestSet::load(path)?.instance(*index),
        }
    }
}

/// Largest input file any reader accepts (a 16M-cell map is about 16 MiB; test sets are < 1 MiB).
pub const MAX_INPUT_BYTES: u64 = 256 * 1024 * 1024;

/// Reads a whole input file, refusing empty files and files over [`MAX_INPUT_BYTES`].
/// `what` names the expected content for the messages ("MovingAI map", ...).
pub(crate) fn read_input(path: &Path, what: &str) -> Result<Vec<u8>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    file.take(MAX_INPUT_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > MAX_INPUT_BYTES {
        return Err(Error::parse(
            Location::file(path),
            format!("file is larger than {MAX_INPUT_BYTES} bytes; this is not a {what}"),
            "check the path",
        ));
    }
    if bytes.is_empty() {
        return Err(Error::parse(
            Location::new(path, 1, 1),
            format!("file is empty; expected a {what}"),
            "check the path, or regenerate the file",
        ));
    }
    Ok(bytes)
}

/// Decodes UTF-8 text, reporting the line and column of the first invalid byte.
pub(crate) fn decode_utf8<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a str> {
    std::str::from_utf8(bytes).map_err(|e| {
        let good = &bytes[..e.valid_up_to()];
        // `good` is valid UTF-8 by construction.
        let good = std::str::from_utf8(good).unwrap_or_default();
        let line = good.matches('\n').count() + 1;
        let column = good.rsplit('\n').next().unwrap_or("").chars().count() + 1;
        Error::parse(
            Location::new(path, line, column),
            format!(
                "file is not UTF-8 text (byte 0x{:02x})",
                bytes[e.valid_up_to()]
            ),
            "save the file as plain ASCII text",
        )
    })
}

/// Splits text into lines on `\n`, dropping one trailing `\r` per line (CRLF files). Yields
/// `(1-based line number, line)`. A final newline does not produce an extra line.
pub(crate) fn lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let body = text.strip_suffix('\n').unwrap_or(text);
    body.split('\n')
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .enumerate()
        .map(|(i, l)| (i + 1, l))
}

/// 1-based character column of byte offset `offset` within `line`.
pub(crate) fn column_of(line: &str, offset: usize) -> usize {
    line[..offset].chars().count() + 1
}

/// Whitespace-separated tokens of a line with their 1-based character columns.
pub(crate) fn tokens(line: &str) -> Vec<(usize, &str)> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, c) in line.char_indices() {
        match (c.is_whitespace(), start) {
            (false, None) => start = Some(i),
            (true, Some(s)) => {
                out.push((column_of(line, s), &line[s..i]));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((column_of(line, s), &line[s..]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid3() -> Arc<Grid> {
        // . . .
        // . @ .
        // . @ .
        Arc::new(Grid::new(
            3,
            3,
            vec![false, false, false, false, true, false, false, true, false],
        ))
    }

    fn msg(r: Result<Instance>) -> String {
        r.expect_err("should fail").to_string()
    }

    #[test]
    fn new_accepts_valid_and_keeps_order() {
        let i = Instance::new(
            "t",
            grid3(),
            vec![Pos::new(2, 0), Pos::new(0, 0)],
            vec![Pos::new(2, 2), Pos::new(2, 0)],
        )
        .unwrap();
        assert_eq!(i.num_agents(), 2);
        assert_eq!(i.starts[0], Pos::new(2, 0));
        assert_eq!(i.check_reachable().unwrap(), vec![6, 2]);
        assert_eq!(i.max_steps, None);
        assert_eq!(i.step_cap(), None);
    }

    #[test]
    fn new_rejects_bad_agents() {
        let g = grid3();
        let p = Pos::new;
        assert!(msg(Instance::new("t", g.clone(), vec![], vec![])).contains("no agents"));
        assert!(msg(Instance::new("t", g.clone(), vec![p(0, 0)], vec![]))
            .contains("1 starts but 0 goals"));
        let m = msg(Instance::new(
            "t",
            g.clone(),
            vec![p(0, 0), p(3, 0)],
            vec![p(0, 1), p(0, 2)],
        ));
        assert!(
            m.contains("agent 1's start (row 3, col 0) is outside the 3x3 grid"),
            "{m}"
        );
        let m = msg(Instance::new("t", g.clone(), vec![p(0, 0)], vec![p(1, 1)]));
        assert!(
            m.contains("agent 0's goal (row 1, col 1) is on an obstacle"),
            "{m}"
        );
        let m = msg(Instance::new(
            "t",
            g.clone(),
            vec![p(0, 0), p(0, 0)],
            vec![p(0, 1), p(0, 2)],
        ));
        assert!(
            m.contains("agents 0 and 1 have the same start (row 0, col 0)"),
            "{m}"
        );
        let m = msg(Instance::new(
            "t",
            g,
            vec![p(0, 0), p(0, 1)],
            vec![p(0, 2), p(0, 2)],
        ));
        assert!(m.contains("agents 0 and 1 have the same goal"), "{m}");
        assert!(m.contains("fix:"), "{m}");
    }

    #[test]
    fn unreachable_goal_names_agent() {
        // . @ .
        let g = Arc::new(Grid::new(1, 3, vec![false, true, false]));
        let i = Instance::new("t", g, vec![Pos::new(0, 0)], vec![Pos::new(0, 2)]).unwrap();
        let m = i.check_reachable().unwrap_err().to_string();
        assert!(
            m.contains("agent 0's goal (row 0, col 2) cannot be reached"),
            "{m}"
        );
    }

    #[test]
    fn step_caps() {
        let cap = |h, w| reference_step_cap(&Grid::open(h, w));
        assert_eq!(cap(40, 40), Some(256));
        assert_eq!(cap(80, 80), Some(386));
        assert_eq!(cap(63, 161), Some(512));
        assert_eq!(cap(81, 65), Some(256));
        assert_eq!(cap(30, 62), None);
        assert_eq!(cap(63, 60), None);
    }

    #[test]
    fn line_and_token_helpers() {
        let v: Vec<_> = lines("a\r\nb\n\nc\n").collect();
        assert_eq!(v, vec![(1, "a"), (2, "b"), (3, ""), (4, "c")]);
        assert_eq!(tokens("  height \t 81 "), vec![(3, "height"), (12, "81")]);
        let e = decode_utf8(Path::new("f"), b"ab\ncd\xffe")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f:2:3: file is not UTF-8"), "{e}");
    }
}
