//! MovingAI benchmark files: `.map` grids and `.scen` scenario lists (our own strict reader).
//!
//! # `.map`
//!
//! ```text
//! type octile
//! height H        (height and width may come in either order)
//! width W
//! map
//! <exactly H rows of exactly W characters>
//! ```
//!
//! Lines may end in LF or CRLF; empty lines after the last row are ignored. Sizes must be whole
//! numbers ≥ 1 with `H × W ≤` [`MAX_MAP_CELLS`], checked before anything is allocated.
//!
//! **Cell letters** ([`cell_blocked`]): `.` (ground), `G` (ground) and `S` (swamp) are passable;
//! `@` and `O` (out of bounds), `T` (tree) and `W` (water) are blocked. Any other character
//! (space, tab, digit, ...) is an error naming its line and column. This is the MovingAI "strict"
//! reading with `S` passable; on the shared benchmark maps (only `.`, `@`, `T`) it gives the same
//! grid as the EPH reference's loader (`@`/`T` blocked, `.` free).
//!
//! # `.scen`
//!
//! `version 1` (or `version 1.0`), then one line per agent with 9 TAB-separated fields: bucket,
//! map file, map width, map height, start x, start y, goal x, goal y, optimal length. `x` is the
//! column and `y` the row (cell `(x, y)` is `grid[y][x]`); this is the only place that converts.
//! Blank lines are skipped.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{column_of, decode_utf8, lines, read_input, tokens, Instance};
use crate::error::{Error, Location, Result};
use crate::grid::{Grid, Pos};

/// Largest map accepted, in cells (16 Mi cells; e.g. 4096 × 4096). Larger headers are rejected
/// before any allocation.
pub const MAX_MAP_CELLS: usize = 16 * 1024 * 1024;

/// The letter rule: `Some(true)` = blocked (`@ O T W`), `Some(false)` = passable (`. G S`),
/// `None` = not a map letter.
pub fn cell_blocked(c: char) -> Option<bool> {
    match c {
        '.' | 'G' | 'S' => Some(false),
        '@' | 'O' | 'T' | 'W' => Some(true),
        _ => None,
    }
}

const MAP_FIX_HEADER: &str =
    "a MovingAI map starts with the four lines 'type octile', 'height H', 'width W', 'map'";

/// Reads a `.map` file.
pub fn read_map(path: &Path) -> Result<Grid> {
    let bytes = read_input(path, "MovingAI map")?;
    parse_map(path, &bytes)
}

/// Parses `.map` content; `path` is used only in error messages.
pub fn parse_map(path: &Path, bytes: &[u8]) -> Result<Grid> {
    if bytes.is_empty() {
        return Err(Error::parse(
            Location::new(path, 1, 1),
            "file is empty; expected a MovingAI map",
            MAP_FIX_HEADER,
        ));
    }
    let text = decode_utf8(path, bytes)?;
    let at = |line: usize, col: usize| Location::new(path, line, col);
    let mut it = lines(text);
    let mut last_line = 0;
    let mut next = |what: &str| -> Result<(usize, &str)> {
        match it.next() {
            Some(l) => {
                last_line = l.0;
                Ok(l)
            }
            None => Err(Error::parse(
                at(last_line + 1, 1),
                format!("file ends here; expected {what}"),
                MAP_FIX_HEADER,
            )),
        }
    };

    // Line 1: type octile.
    let (n, line) = next("the header line 'type octile'")?;
    match tokens(line).as_slice() {
        [(_, "type"), (c, t)] => {
            if *t != "octile" {
                return Err(Error::parse(
                    at(n, *c),
                    format!("map type '{t}' is not supported; only 'octile' grids are"),
                    "use a MovingAI octile map ('type octile')",
                ));
            }
        }
        _ => {
            return Err(Error::parse(
                at(n, 1),
                format!(
                    "expected the header line 'type octile', found '{}'",
                    clip(line)
                ),
                MAP_FIX_HEADER,
            ))
        }
    }

    // Lines 2 and 3: height and width, either order.
    let mut height: Option<(usize, usize)> = None; // (value, line)
    let mut width: Option<(usize, usize)> = None;
    for _ in 0..2 {
        let (n, line) = next("the header lines 'height H' and 'width W'")?;
        let toks = tokens(line);
        let (key, value_col, value) = match toks.as_slice() {
            [(_, k), (c, v)] if *k == "height" || *k == "width" => (*k, *c, *v),
            [(_, k), (_, v), (c3, _), ..] if *k == "height" || *k == "width" => {
                return Err(Error::parse(
                    at(n, *c3),
                    format!("unexpected text after '{k} {}'", clip(v)),
                    format!("write the size line as '{k} N'"),
                ));
            }
            _ => {
                return Err(Error::parse(
                    at(n, 1),
                    format!(
                        "expected a size line 'height H' or 'width W', found '{}'",
                        clip(line)
                    ),
                    MAP_FIX_HEADER,
                ))
            }
        };
        let slot = if key == "height" {
            &mut height
        } else {
            &mut width
        };
        if let Some((_, prev)) = slot {
            return Err(Error::parse(
                at(n, 1),
                format!("'{key}' given twice (first on line {prev})"),
                MAP_FIX_HEADER,
            ));
        }
        let v = parse_size(value).map_err(|m| {
            Error::parse(
                at(n, value_col),
                format!("{key} '{}' {m}", clip(value)),
                format!("give the {key} as a whole number of cells, at least 1"),
            )
        })?;
        *slot = Some((v, n));
    }
    let (h, hl) = height.expect("two size lines, no duplicates");
    let (w, wl) = width.expect("two size lines, no duplicates");
    let cells = h.checked_mul(w).filter(|&c| c <= MAX_MAP_CELLS);
    if cells.is_none() {
        return Err(Error::parse(
            at(hl.max(wl), 1),
            format!("map size {h} x {w} is larger than the limit of {MAX_MAP_CELLS} cells"),
            "use a smaller map (or check the height and width lines for typos)",
        ));
    }

    // Line 4: map.
    let (n, line) = next("the header line 'map'")?;
    if line.trim() != "map" {
        return Err(Error::parse(
            at(n, 1),
            format!("expected the header line 'map', found '{}'", clip(line)),
            MAP_FIX_HEADER,
        ));
    }

    let mut blocked = Vec::with_capacity(h * w);
    for r in 0..h {
        let (n, line) = match it.next() {
            Some(l) => l,
            None => {
                return Err(Error::parse(
                    at(n + r + 1, 1),
                    format!("file ends after {r} of {h} map rows"),
                    format!("give exactly {h} rows (the 'height' line), or fix the height"),
                ))
            }
        };
        let mut count = 0;
        for (i, c) in line.char_indices() {
            if count == w {
                return Err(Error::parse(
                    at(n, count + 1),
                    format!(
                        "map row {r} is longer than the width {w} ({} characters)",
                        line.chars().count()
                    ),
                    format!("make every row exactly {w} characters (the 'width' line)"),
                ));
            }
            match cell_blocked(c) {
                Some(b) => blocked.push(b),
                None => {
                    return Err(Error::parse(
                        at(n, column_of(line, i)),
                        format!("{c:?} is not a map cell letter"),
                        "use '.', 'G' or 'S' for passable cells and '@', 'O', 'T' or 'W' for blocked ones",
                    ))
                }
            }
            count += 1;
        }
        if count < w {
            return Err(Error::parse(
                at(n, count + 1),
                format!("map row {r} has {count} characters, expected the width {w}"),
                format!("make every row exactly {w} characters (the 'width' line)"),
            ));
        }
    }
    for (n, line) in it {
        if !line.trim().is_empty() {
            return Err(Error::parse(
                at(n, 1),
                format!("extra line after the {h} map rows: '{}'", clip(line)),
                format!("remove it, or fix the 'height' line if the map has more than {h} rows"),
            ));
        }
    }
    Ok(Grid::new(h, w, blocked))
}

fn parse_size(s: &str) -> std::result::Result<usize, &'static str> {
    if !s.bytes().all(|b| b.is_ascii_digit()) {
        return Err("is not a whole number");
    }
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1"),
        Ok(v) => Ok(v),
        Err(_) => Err("is far too large"),
    }
}

/// At most 40 characters of `s`, for messages.
fn clip(s: &str) -> String {
    let mut out: String = s.chars().take(40).collect();
    if s.chars().count() > 40 {
        out.push_str("...");
    }
    out.escape_debug().to_string()
}

/// Writes a grid as `.map` text: `type octile`, `height`, `width`, `map`, rows of `.` (free) and
/// `@` (blocked), LF line ends.
pub fn map_text(grid: &Grid) -> String {
    let mut s = format!(
        "type octile\nheight {}\nwidth {}\nmap\n",
        grid.height(),
        grid.width()
    );
    s.reserve(grid.len() + grid.height());
    for row in grid.to_rows() {
        s.push_str(&row);
        s.push('\n');
    }
    s
}

/// One data line of a `.scen` file, coordinates already converted to `(row, col)`.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenEntry {
    /// 1-based line number in the file.
    pub line: usize,
    pub bucket: u32,
    pub map_file: String,
    pub map_width: usize,
    pub map_height: usize,
    pub start: Pos,
    pub goal: Pos,
    /// The octile (8-connected, diagonal √2) optimal length as written; not a MAPF distance.
    pub optimal_length: f64,
    /// 1-based character column where each of the 9 fields starts (for messages).
    pub columns: [usize; 9],
}

const SCEN_FIELDS: [&str; 9] = [
    "bucket",
    "map file",
    "map width",
    "map height",
    "start x",
    "start y",
    "goal x",
    "goal y",
    "optimal length",
];
const SCEN_FIX_LINE: &str = "a scen line is 9 TAB-separated fields: bucket, map file, map width, \
    map height, start x (column), start y (row), goal x, goal y, optimal length";

/// Reads a `.scen` file (syntax only; see [`load_scen_instance`] for the checks against a map).
pub fn read_scen(path: &Path) -> Result<Vec<ScenEntry>> {
    let bytes = read_input(path, "MovingAI scenario")?;
    parse_scen(path, &bytes)
}

/// Parses `.scen` content; `path` is used only in error messages.
pub fn parse_scen(path: &Path, bytes: &[u8]) -> Result<Vec<ScenEntry>> {
    if bytes.is_empty() {
        return Err(Error::parse(
            Location::new(path, 1, 1),
            "file is empty; expected a MovingAI scenario",
            "a scen file starts with the line 'version 1'",
        ));
    }
    let text = decode_utf8(path, bytes)?;
    let at = |line: usize, col: usize| Location::new(path, line, col);
    let mut it = lines(text);
    let (n, first) = it.next().unwrap_or((1, ""));
    match tokens(first).as_slice() {
        [(_, "version"), (_, "1" | "1.0")] => {}
        [(_, "version"), (c, v)] => {
            return Err(Error::parse(
                at(n, *c),
                format!("scenario version '{}' is not supported", clip(v)),
                "only 'version 1' scen files are supported",
            ))
        }
        _ => {
            return Err(Error::parse(
                at(n, 1),
                format!(
                    "expected the first line 'version 1', found '{}'",
                    clip(first)
                ),
                "a scen file starts with the line 'version 1'",
            ))
        }
    }
    let mut out = Vec::new();
    for (n, line) in it {
        if line.trim().is_empty() {
            continue;
        }
        let mut fields: Vec<(usize, &str)> = Vec::with_capacity(9);
        let mut off = 0;
        for f in line.split('\t') {
            fields.push((column_of(line, off), f));
            off += f.len() + 1;
        }
        if fields.len() != 9 {
            let (col, detail) = if fields.len() < 9 {
                (line.chars().count() + 1, "too few")
            } else {
                (fields[9].0, "too many")
            };
            let hint = if fields.len() == 1 && line.contains(' ') {
                " (the fields seem to be separated by spaces; the format needs TABs)"
            } else {
                ""
            };
            return Err(Error::parse(
                at(n, col),
                format!("{detail} fields: found {}, expected 9{hint}", fields.len()),
                SCEN_FIX_LINE,
            ));
        }
        let field_err = |k: usize, why: &str| {
            Error::parse(
                at(n, fields[k].0),
                format!(
                    "field {} ({}) '{}' {why}",
                    k + 1,
                    SCEN_FIELDS[k],
                    clip(fields[k].1)
                ),
                SCEN_FIX_LINE,
            )
        };
        let uint = |k: usize| -> Result<u32> {
            let s = fields[k].1;
            if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
                return Err(field_err(k, "is not a whole number ≥ 0"));
            }
            s.parse::<u32>()
                .map_err(|_| field_err(k, "is far too large"))
        };
        let bucket = uint(0)?;
        let map_file = fields[1].1.trim();
        if map_file.is_empty() {
            return Err(field_err(1, "is empty"));
        }
        let map_width = uint(2)? as usize;
        let map_height = uint(3)? as usize;
        let sx = uint(4)?;
        let sy = uint(5)?;
        let gx = uint(6)?;
        let gy = uint(7)?;
        let optimal_length = match fields[8].1.trim().parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => v,
            _ => return Err(field_err(8, "is not a number ≥ 0")),
        };
        let columns = std::array::from_fn(|k| fields[k].0);
        out.push(ScenEntry {
            line: n,
            bucket,
            map_file: map_file.to_string(),
            map_width,
            map_height,
            start: to_pos(sx, sy),
            goal: to_pos(gx, gy),
            optimal_length,
            columns,
        });
    }
    Ok(out)
}

/// `(x, y)` → `(row, col)`. Coordinates above `i32::MAX` become `i32::MAX` (out of any grid).
fn to_pos(x: u32, y: u32) -> Pos {
    let c = |v: u32| i32::try_from(v).unwrap_or(i32::MAX);
    Pos::new(c(y), c(x))
}

/// Loads an instance from a `.scen` file: its first `agents` lines (default: all), on the map the
/// scen names (looked up in the scen file's folder; if that path does not exist, the bare file
/// name in that folder) or on `map` when given. Checks, each reported at its scen line and field:
/// the scen's width/height match the map, all lines name the same map (unless `map` is given),
/// starts and goals are in bounds and free, starts pairwise distinct, goals pairwise distinct.
/// The instance is named `<scen stem>_<N>agents`; `max_steps` is `None`.
pub fn load_scen_instance(
    scen: &Path,
    agents: Option<usize>,
    map: Option<&Path>,
) -> Result<Instance> {
    if agents == Some(0) {
        return Err(Error::usage(
            "--agents 0: an instance needs at least one agent",
            "pass --agents N with N >= 1, or leave it out to take every scen line",
        ));
    }
    let entries = read_scen(scen)?;
    if entries.is_empty() {
        return Err(Error::parse(
            Location::new(scen, 2, 1),
            "the scenario has no agent lines",
            SCEN_FIX_LINE,
        ));
    }
    let n = agents.unwrap_or(entries.len());
    if n > entries.len() {
        return Err(Error::Instance {
            at: Some(Location::file(scen)),
            message: format!(
                "asked for {n} agents but the scenario has only {} lines",
                entries.len()
            ),
            fix: format!("pass --agents {} or fewer", entries.len()),
        });
    }
    let entries = &entries[..n];
    let at = |e: &ScenEntry, k: usize| Location::new(scen, e.line, e.columns[k]);

    let map_path: PathBuf = match map {
        Some(m) => m.to_path_buf(),
        None => {
            let first = &entries[0];
            if let Some(e) = entries.iter().find(|e| e.map_file != first.map_file) {
                return Err(Error::parse(
                    at(e, 1),
                    format!(
                        "this line names map '{}' but line {} names '{}'",
                        e.map_file, first.line, first.map_file
                    ),
                    "use one map per scen file, or pass --map FILE to choose it",
                ));
            }
            let dir = scen.parent().unwrap_or(Path::new(""));
            let direct = dir.join(&first.map_file);
            let bare = Path::new(&first.map_file).file_name().map(|f| dir.join(f));
            match bare {
                Some(b) if !direct.exists() && b.exists() => b,
                _ if direct.exists() => direct,
                _ => {
                    return Err(Error::parse(
                        at(first, 1),
                        format!(
                            "map '{}' named here was not found (looked for {})",
                            first.map_file,
                            direct.display()
                        ),
                        "put the map file next to the scen file, or pass --map FILE",
                    ))
                }
            }
        }
    };
    let grid = read_map(&map_path)?;
    let (h, w) = (grid.height(), grid.width());
    let mut starts_seen: HashMap<Pos, usize> = HashMap::with_capacity(n);
    let mut goals_seen: HashMap<Pos, usize> = HashMap::with_capacity(n);
    for (agent, e) in entries.iter().enumerate() {
        if e.map_width != w || e.map_height != h {
            let k = if e.map_width != w { 2 } else { 3 };
            return Err(Error::parse(
                at(e, k),
                format!(
                    "the scen says the map is {} wide and {} high, but {} is {w} wide and {h} high",
                    e.map_width,
                    e.map_height,
                    map_path.display()
                ),
                "use the map this scenario was made for (--map FILE)",
            ));
        }
        for (what, p, k, seen) in [
            ("start", e.start, 4, &mut starts_seen),
            ("goal", e.goal, 6, &mut goals_seen),
        ] {
            let (x, y) = (p.col, p.row);
            if !grid.in_bounds(p) {
                let k = if p.col < 0 || p.col as usize >= w {
                    k
                } else {
                    k + 1
                };
                return Err(Error::parse(
                    at(e, k),
                    format!(
                        "agent {agent}'s {what} (x {x}, y {y}) is outside the {w} x {h} map (x < {w}, y < {h})"
                    ),
                    "x is the column and y the row, both 0-based",
                ));
            }
            if !grid.is_free(p) {
                return Err(Error::parse(
                    at(e, k),
                    format!("agent {agent}'s {what} (x {x}, y {y}) is on a blocked cell"),
                    format!("move the {what} to a free cell (x is the column, y the row)"),
                ));
            }
            if let Some(prev) = seen.insert(p, e.line) {
                return Err(Error::parse(
                    at(e, k),
                    format!(
                        "agent {agent}'s {what} (x {x}, y {y}) is also the {what} on line {prev}"
                    ),
                    format!("give every agent its own {what} cell"),
                ));
            }
        }
    }
    let stem = scen
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scen".into());
    let inst = Instance::new(
        format!("{stem}_{n}agents"),
        Arc::new(grid),
        entries.iter().map(|e| e.start).collect(),
        entries.iter().map(|e| e.goal).collect(),
    )?;
    // Before any per-goal search, and named at the agent's line and goal field.
    if let Some(agent) = inst.unreachable_agent() {
        let e = &entries[agent];
        let xy = |p: Pos| format!("(x {}, y {})", p.col, p.row);
        return Err(Error::Instance {
            at: Some(at(e, 6)),
            message: format!(
                "agent {agent}'s goal {} cannot be reached from its start {} by 4-connected moves",
                xy(e.goal),
                xy(e.start)
            ),
            fix: "put the start and goal in the same connected region of free cells (x is the \
                  column, y the row)"
                .into(),
        });
    }
    Ok(inst)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map_err(text: &str) -> String {
        parse_map(Path::new("m.map"), text.as_bytes())
            .expect_err("should fail")
            .to_string()
    }

    fn scen_err(text: &str) -> String {
        parse_scen(Path::new("s.scen"), text.as_bytes())
            .expect_err("should fail")
            .to_string()
    }

    #[test]
    fn map_reads_letters_either_order_and_crlf() {
        let g = parse_map(
            Path::new("m.map"),
            b"type octile\r\nwidth 4\r\nheight 2\r\nmap\r\n.GS@\r\nOTW.\r\n\r\n",
        )
        .unwrap();
        assert_eq!((g.height(), g.width()), (2, 4));
        assert_eq!(g.to_rows(), vec!["...@", "@@@."]);
        let g = parse_map(
            Path::new("m.map"),
            b"type octile\nheight 1\nwidth 1\nmap\n.",
        )
        .unwrap();
        assert_eq!(g.free_cells(), 1);
    }

    #[test]
    fn map_round_trips_through_text() {
        let g = Grid::new(2, 3, vec![false, true, false, true, false, false]);
        assert_eq!(
            parse_map(Path::new("x"), map_text(&g).as_bytes()).unwrap(),
            g
        );
    }

    #[test]
    fn map_errors_name_line_and_column() {
        let h = "type octile\nheight 2\nwidth 3\nmap\n";
        let cases: &[(String, &str)] = &[
            (String::new(), "m.map:1:1: file is empty"),
            (
                "height 2\nwidth 3\nmap\n...\n...\n".into(),
                "m.map:1:1: expected the header line 'type octile'",
            ),
            (
                "type hex\nheight 2\nwidth 3\nmap\n".into(),
                "m.map:1:6: map type 'hex' is not supported",
            ),
            (
                "type octile\n".into(),
                "m.map:2:1: file ends here; expected the header lines",
            ),
            (
                "type octile\nheight 2\nheight 3\nmap\n".into(),
                "m.map:3:1: 'height' given twice",
            ),
            (
                "type octile\nheight x2\nwidth 3\nmap\n".into(),
                "m.map:2:8: height 'x2' is not a whole number",
            ),
            (
                "type octile\nheight -2\nwidth 3\nmap\n".into(),
                "m.map:2:8: height '-2' is not a whole number",
            ),
            (
                "type octile\nheight 2\nwidth 0\nmap\n".into(),
                "m.map:3:7: width '0' must be at least 1",
            ),
            (
                "type octile\nheight 2\nwidth 99999999999999999999999\nmap\n".into(),
                "m.map:3:7: width '99999999999999999999999' is far too large",
            ),
            (
                "type octile\nheight 100000\nwidth 100000\nmap\n".into(),
                "m.map:3:1: map size 100000 x 100000 is larger than the limit",
            ),
            (
                "type octile\nheight 2\nwidth 3 4\nmap\n".into(),
                "m.map:3:9: unexpected text after 'width 3'",
            ),
            (
                "type octile\nsize 2\nwidth 3\nmap\n".into(),
                "m.map:2:1: expected a size line",
            ),
            (
                "type octile\nheight 2\nwidth 3\nmaps\n".into(),
                "m.map:4:1: expected the header line 'map'",
            ),
            (
                "type octile\nheight 2\nwidth 3\n".into(),
                "m.map:4:1: file ends here; expected the header line 'map'",
            ),
            (
                format!("{h}...\n"),
                "m.map:6:1: file ends after 1 of 2 map rows",
            ),
            (
                format!("{h}...\n.."),
                "m.map:6:3: map row 1 has 2 characters, expected the width 3",
            ),
            (
                format!("{h}...\n....\n"),
                "m.map:6:4: map row 1 is longer than the width 3",
            ),
            (
                format!("{h}...\n.x.\n"),
                "m.map:6:2: 'x' is not a map cell letter",
            ),
            (
                format!("{h}...\n. .\n"),
                "m.map:6:2: ' ' is not a map cell letter",
            ),
            (
                format!("{h}...\n.\t.\n"),
                "m.map:6:2: '\\t' is not a map cell letter",
            ),
            (
                format!("{h}...\n..é\n"),
                "m.map:6:3: 'é' is not a map cell letter",
            ),
            (
                format!("{h}...\n...\n...\n"),
                "m.map:7:1: extra line after the 2 map rows",
            ),
        ];
        for (text, want) in cases {
            let got = map_err(text);
            assert!(
                got.starts_with(want),
                "input {text:?}\n got: {got}\nwant: {want}"
            );
            assert!(got.contains("fix: "), "{got}");
        }
        let got = parse_map(
            Path::new("m.map"),
            b"type octile\nheight 2\nwidth 3\nmap\n..\xff\n",
        )
        .unwrap_err()
        .to_string();
        assert!(got.starts_with("m.map:5:3: file is not UTF-8"), "{got}");
    }

    #[test]
    fn scen_reads_lines() {
        let s =
            "version 1.0\n3\tm.map\t4\t2\t1\t0\t3\t1\t12.5\r\n\n0\tm.map\t4\t2\t0\t1\t0\t0\t1\n";
        let e = parse_scen(Path::new("s.scen"), s.as_bytes()).unwrap();
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].start, Pos::new(0, 1));
        assert_eq!(e[0].goal, Pos::new(1, 3));
        assert_eq!(e[0].optimal_length, 12.5);
        assert_eq!(e[0].line, 2);
        assert_eq!(e[1].line, 4);
        assert_eq!(e[1].columns, [1, 3, 9, 11, 13, 15, 17, 19, 21]);
    }

    #[test]
    fn scen_errors_name_line_and_column() {
        let v = "version 1\n";
        let cases: &[(String, &str)] = &[
            (String::new(), "s.scen:1:1: file is empty"),
            ("0\tm.map\t4\t2\t1\t0\t3\t1\t1\n".into(), "s.scen:1:1: expected the first line 'version 1'"),
            ("version 2\n".into(), "s.scen:1:9: scenario version '2' is not supported"),
            (format!("{v}0\tm.map\t4\t2\t1\t0\t3\t1\n"), "s.scen:2:20: too few fields: found 8, expected 9"),
            (format!("{v}0\tm.map\t4\t2\t1\t0\t3\t1\t1\t7\n"), "s.scen:2:23: too many fields: found 10"),
            (format!("{v}0 m.map 4 2 1 0 3 1 1\n"), "s.scen:2:22: too few fields: found 1, expected 9 (the fields seem to be separated by spaces"),
            (format!("{v}x\tm.map\t4\t2\t1\t0\t3\t1\t1\n"), "s.scen:2:1: field 1 (bucket) 'x' is not a whole number"),
            (format!("{v}0\t\t4\t2\t1\t0\t3\t1\t1\n"), "s.scen:2:3: field 2 (map file) '' is empty"),
            (format!("{v}0\tm.map\tfour\t2\t1\t0\t3\t1\t1\n"), "s.scen:2:9: field 3 (map width) 'four' is not a whole number"),
            (format!("{v}0\tm.map\t4\t2\t-1\t0\t3\t1\t1\n"), "s.scen:2:13: field 5 (start x) '-1' is not a whole number"),
            (format!("{v}0\tm.map\t4\t2\t1\t0.5\t3\t1\t1\n"), "s.scen:2:15: field 6 (start y) '0.5' is not a whole number"),
            (format!("{v}0\tm.map\t4\t2\t1\t0\t3\t1\tinf\n"), "s.scen:2:21: field 9 (optimal length) 'inf' is not a number"),
            (format!("{v}0\tm.map\t4\t2\t1\t0\t3\t1\tabc\n"), "s.scen:2:21: field 9 (optimal length) 'abc' is not a number"),
        ];
        for (text, want) in cases {
            let got = scen_err(text);
            assert!(
                got.starts_with(want),
                "input {text:?}\n got: {got}\nwant: {want}"
            );
        }
    }

    /// Every truncation and many one-byte corruptions of valid files give `Ok` or `Err`, never a
    /// panic, and every error names a line.
    #[test]
    fn no_panics_on_mangled_input() {
        let map = b"type octile\r\nheight 3\nwidth 4\nmap\n.@..\nTTW.\n....\n".to_vec();
        let scen =
            b"version 1\n1\tm.map\t4\t3\t0\t0\t3\t2\t5.0\n0\tm.map\t4\t3\t1\t0\t3\t0\t2\n".to_vec();
        let subs = [
            b'\n', b'\r', b'\t', b' ', b'0', b'9', b'-', b'.', b'@', b'x', 0xff, 0xc3,
        ];
        for (text, is_map) in [(map, true), (scen, false)] {
            let mut inputs: Vec<Vec<u8>> = (0..=text.len()).map(|n| text[..n].to_vec()).collect();
            for i in 0..text.len() {
                for &b in &subs {
                    let mut t = text.clone();
                    t[i] = b;
                    inputs.push(t);
                }
                let mut t = text.clone();
                t.remove(i);
                inputs.push(t);
            }
            for t in inputs {
                let path = Path::new("f");
                let r = if is_map {
                    parse_map(path, &t).map(|_| ())
                } else {
                    parse_scen(path, &t).map(|_| ())
                };
                if let Err(e) = r {
                    let m = e.to_string();
                    assert!(m.starts_with("f:"), "{m}");
                }
            }
        }
    }

    #[test]
    fn scen_with_no_lines_parses_empty() {
        assert!(parse_scen(Path::new("s"), b"version 1\n")
            .unwrap()
            .is_empty());
    }
}
