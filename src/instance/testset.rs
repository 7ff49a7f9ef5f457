//! EPH test-set JSON files (converted from the reference's `test_set/*.pth`; schema in
//! `shared/benchmarks/eph-testsets/README.md`):
//!
//! ```text
//! { "name": "den312d_16agents", "map_height": 81, "map_width": 65, "max_steps": 256,
//!   "grid": ["@@.", ...],                       // shared grid, or per instance:
//!   "instances": [ { "grid": [...], "starts": [[row, col], ...], "goals": [[row, col], ...] } ] }
//! ```
//!
//! Exactly one of the top-level `grid` and the per-instance `grid` must be present for each
//! instance. Grid rows use the `.map` letters ([`super::movingai::cell_blocked`]; the files use
//! `.` and `@`). Instance `k` is named `<name>#<k>` and carries the file's `max_steps`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;

use super::movingai::{cell_blocked, MAX_MAP_CELLS};
use super::{read_input, Instance};
use crate::error::{Error, Location, Result};
use crate::grid::{Grid, Pos};

#[derive(Deserialize)]
struct RawTestSet {
    name: String,
    map_height: usize,
    map_width: usize,
    max_steps: usize,
    #[serde(default)]
    grid: Option<Vec<String>>,
    instances: Vec<RawInstance>,
}

#[derive(Deserialize)]
struct RawInstance {
    #[serde(default)]
    grid: Option<Vec<String>>,
    starts: Vec<[i64; 2]>,
    goals: Vec<[i64; 2]>,
}

/// One instance's `starts` and `goals` as stored (`[row, col]`).
type Pairs = (Vec<[i64; 2]>, Vec<[i64; 2]>);

/// A whole test-set file, checked at load (sizes, grids); agents are checked per instance by
/// [`TestSet::instance`].
#[derive(Clone, Debug)]
pub struct TestSet {
    pub path: PathBuf,
    /// The file's `name` field, e.g. `den312d_16agents`.
    pub name: String,
    pub max_steps: usize,
    grids: Vec<Arc<Grid>>,
    agents: Vec<Pairs>,
}

const FIX_JSON: &str =
    "the file must follow the test-set schema in shared/benchmarks/eph-testsets/README.md";

impl TestSet {
    pub fn load(path: &Path) -> Result<TestSet> {
        let bytes = read_input(path, "EPH test-set JSON file")?;
        Self::parse(path, &bytes)
    }

    /// Parses test-set JSON; `path` is used for messages.
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<TestSet> {
        let raw: RawTestSet = serde_json::from_slice(bytes).map_err(|e| {
            let full = e.to_string();
            let suffix = format!(" at line {} column {}", e.line(), e.column());
            let msg = full.strip_suffix(&suffix).unwrap_or(&full);
            Error::parse(
                Location::new(path, e.line(), e.column().max(1)),
                format!("invalid test-set JSON: {msg}"),
                FIX_JSON,
            )
        })?;
        let file = || Location::file(path);
        let bad = |message: String| Error::parse(file(), message, FIX_JSON);
        let (h, w) = (raw.map_height, raw.map_width);
        if h == 0 || w == 0 || h.checked_mul(w).is_none_or(|c| c > MAX_MAP_CELLS) {
            return Err(bad(format!(
                "map_height {h} x map_width {w} is not a valid map size (each ≥ 1, at most {MAX_MAP_CELLS} cells)"
            )));
        }
        if raw.max_steps == 0 {
            return Err(bad("max_steps is 0; it must be at least 1".into()));
        }
        if raw.instances.is_empty() {
            return Err(bad("\"instances\" is empty".into()));
        }
        let shared = match &raw.grid {
            Some(rows) => Some(Arc::new(parse_grid(rows, h, w, "grid").map_err(bad)?)),
            None => None,
        };
        let mut grids = Vec::with_capacity(raw.instances.len());
        let mut agents = Vec::with_capacity(raw.instances.len());
        for (k, inst) in raw.instances.into_iter().enumerate() {
            let grid = match (&shared, &inst.grid) {
                (Some(g), None) => g.clone(),
                (None, Some(rows)) => {
                    let what = format!("instances[{k}].grid");
                    Arc::new(parse_grid(rows, h, w, &what).map_err(bad)?)
                }
                (Some(_), Some(_)) => {
                    return Err(bad(format!(
                        "instances[{k}] has its own \"grid\" but the file also has a top-level \"grid\""
                    )))
                }
                (None, None) => {
                    return Err(bad(format!(
                        "instances[{k}] has no \"grid\" and the file has no top-level \"grid\""
                    )))
                }
            };
            grids.push(grid);
            agents.push((inst.starts, inst.goals));
        }
        Ok(TestSet {
            path: path.to_path_buf(),
            name: raw.name,
            max_steps: raw.max_steps,
            grids,
            agents,
        })
    }

    /// Number of instances.
    pub fn len(&self) -> usize {
        self.grids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.grids.is_empty()
    }

    /// Instance `k` (0-based), checked by [`Instance::new`], named `<name>#<k>`, with the file's
    /// `max_steps`. An index past the end is an [`Error::Usage`] naming the count.
    pub fn instance(&self, k: usize) -> Result<Instance> {
        if k >= self.len() {
            return Err(Error::usage(
                format!(
                    "--index {k} is out of range: {} has {} instances",
                    self.path.display(),
                    self.len()
                ),
                format!("pass --index between 0 and {}", self.len() - 1),
            ));
        }
        let (starts, goals) = &self.agents[k];
        let conv = |v: &[[i64; 2]]| -> Vec<Pos> {
            // Out-of-range coordinates become i32::MIN, which Instance::new reports as out of bounds.
            let c = |x: i64| i32::try_from(x).unwrap_or(i32::MIN);
            v.iter().map(|&[r, col]| Pos::new(c(r), c(col))).collect()
        };
        let mut inst = Instance::new(
            format!("{}#{k}", self.name),
            self.grids[k].clone(),
            conv(starts),
            conv(goals),
        )
        .and_then(|inst| match inst.unreachable_agent() {
            Some(a) => Err(super::unreachable(a, inst.starts[a], inst.goals[a])),
            None => Ok(inst),
        })
        .map_err(|e| match e {
            Error::Instance { message, fix, .. } => Error::Instance {
                at: Some(Location::file(&self.path)),
                message: format!("instances[{k}]: {message}"),
                fix,
            },
            other => other,
        })?;
        inst.max_steps = Some(self.max_steps);
        Ok(inst)
    }
}

fn parse_grid(
    rows: &[String],
    h: usize,
    w: usize,
    what: &str,
) -> std::result::Result<Grid, String> {
    if rows.len() != h {
        return Err(format!(
            "{what} has {} rows, expected map_height {h}",
            rows.len()
        ));
    }
    let mut blocked = Vec::with_capacity(h * w);
    for (r, row) in rows.iter().enumerate() {
        let n = row.chars().count();
        if n != w {
            return Err(format!(
                "{what}[{r}] has {n} characters, expected map_width {w}"
            ));
        }
        for (c, ch) in row.chars().enumerate() {
            match cell_blocked(ch) {
                Some(b) => blocked.push(b),
                None => {
                    return Err(format!(
                    "{what}[{r}] character {} is {ch:?}, not a map letter ('.' free, '@' obstacle)",
                    c + 1
                ))
                }
            }
        }
    }
    Ok(Grid::new(h, w, blocked))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<TestSet> {
        TestSet::parse(Path::new("t.json"), s.as_bytes())
    }

    const OK: &str = r#"{"name":"tiny","map_height":2,"map_width":3,"max_steps":9,
        "grid":["..@","..."],
        "instances":[{"starts":[[0,0],[1,2]],"goals":[[1,0],[0,1]]},{"starts":[[0,1]],"goals":[[0,1]]}]}"#;

    #[test]
    fn loads_shared_grid_instances() {
        let t = parse(OK).unwrap();
        assert_eq!(t.len(), 2);
        let i = t.instance(1).unwrap();
        assert_eq!(i.name, "tiny#1");
        assert_eq!(i.max_steps, Some(9));
        assert_eq!(i.step_cap(), Some(9));
        let i = t.instance(0).unwrap();
        assert_eq!(i.starts, vec![Pos::new(0, 0), Pos::new(1, 2)]);
        assert_eq!(i.grid.to_rows(), vec!["..@", "..."]);
        let e = t.instance(2).unwrap_err().to_string();
        assert!(
            e.contains("--index 2 is out of range: t.json has 2 instances"),
            "{e}"
        );
        assert!(e.contains("between 0 and 1"), "{e}");
    }

    #[test]
    fn errors() {
        let cases: &[(&str, &str)] = &[
            (
                "",
                "t.json:1:1: invalid test-set JSON: EOF while parsing a value",
            ),
            (
                "{\"name\": 3}",
                "t.json:1:10: invalid test-set JSON: invalid type: integer `3`, expected a string",
            ),
            (
                "{\"name\":\"x\"}",
                "t.json:1:12: invalid test-set JSON: missing field `map_height`",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":1,"max_steps":1,"instances":[{"starts":[[0,0,1]],"goals":[]}]}"#,
                "t.json:1:",
            ),
            (
                r#"{"name":"x","map_height":0,"map_width":1,"max_steps":1,"instances":[]}"#,
                "t.json: map_height 0 x map_width 1 is not a valid map size",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":1,"max_steps":0,"instances":[]}"#,
                "t.json: max_steps is 0",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":1,"max_steps":1,"instances":[]}"#,
                "t.json: \"instances\" is empty",
            ),
            (
                r#"{"name":"x","map_height":2,"map_width":2,"max_steps":1,"grid":[".."],"instances":[{"starts":[],"goals":[]}]}"#,
                "t.json: grid has 1 rows, expected map_height 2",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":2,"max_steps":1,"grid":["..."],"instances":[{"starts":[],"goals":[]}]}"#,
                "t.json: grid[0] has 3 characters, expected map_width 2",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":2,"max_steps":1,"instances":[{"grid":[".x"],"starts":[],"goals":[]}]}"#,
                "t.json: instances[0].grid[0] character 2 is 'x'",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":2,"max_steps":1,"instances":[{"starts":[],"goals":[]}]}"#,
                "t.json: instances[0] has no \"grid\"",
            ),
            (
                r#"{"name":"x","map_height":1,"map_width":2,"max_steps":1,"grid":[".."],"instances":[{"grid":[".."],"starts":[],"goals":[]}]}"#,
                "t.json: instances[0] has its own \"grid\"",
            ),
        ];
        for (text, want) in cases {
            let got = parse(text).expect_err(text).to_string();
            assert!(
                got.starts_with(want),
                "input {text}\n got: {got}\nwant: {want}"
            );
        }
    }

    #[test]
    fn truncations_are_errors_not_panics() {
        for n in 0..OK.len() {
            let e = parse(&OK[..n]).map(|_| ()).expect_err(&OK[..n]);
            assert!(e.to_string().starts_with("t.json"), "{e}");
        }
    }

    #[test]
    fn bad_agents_name_instance_and_agent() {
        let t = parse(
            r#"{"name":"x","map_height":1,"map_width":3,"max_steps":1,"grid":["..@"],
            "instances":[{"starts":[[0,0]],"goals":[[0,2]]},{"starts":[[0,0]],"goals":[[0,-1]]}]}"#,
        )
        .unwrap();
        let e = t.instance(0).unwrap_err().to_string();
        assert!(e.starts_with("invalid instance (t.json): instances[0]: agent 0's goal (row 0, col 2) is on an obstacle"), "{e}");
        let e = t.instance(1).unwrap_err().to_string();
        assert!(
            e.contains("instances[1]: agent 0's goal (row 0, col -1) is outside"),
            "{e}"
        );
    }
}
