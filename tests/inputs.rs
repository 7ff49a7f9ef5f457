//! Instance input end to end: the shared benchmark files, malformed inputs through the binary,
//! generator reproducibility and the committed demo maps.
//!
//! Shared data is read from `$EPH_SHARED`, else `<repo>/../shared`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use eph::instance::generate::octile_distance;
use eph::instance::movingai::{read_map, read_scen};
use eph::instance::{reference_step_cap, Source, TestSet};

fn shared() -> PathBuf {
    let env = std::env::var_os("EPH_SHARED").map(PathBuf::from);
    let sibling = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    for dir in env.iter().chain(std::iter::once(&sibling)) {
        if dir.join("maps").is_dir() {
            return dir.clone();
        }
    }
    panic!(
        "shared data not found: set EPH_SHARED to the shared folder (now {:?}) or put it at {} \
         (it must contain maps/ and benchmarks/eph-testsets/)",
        std::env::var_os("EPH_SHARED"),
        sibling.display()
    );
}

fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .collect();
    v.sort();
    v
}

fn scens() -> Vec<PathBuf> {
    let v = files(&shared().join("maps"), "scen");
    assert_eq!(
        v.len(),
        50,
        "expected the 50 MovingAI scen files in shared/maps"
    );
    v
}

fn testsets() -> Vec<PathBuf> {
    let v = files(&shared().join("benchmarks/eph-testsets"), "json");
    assert_eq!(v.len(), 15, "expected 15 EPH test-set files");
    v
}

fn bin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_eph-solve"))
        .args(args)
        .output()
        .expect("run eph-solve")
}

fn ok_json(args: &[&str]) -> serde_json::Value {
    let out = bin(args);
    assert!(
        out.status.success(),
        "eph-solve {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// Runs the binary expecting exit code 2; returns stderr.
fn fails(args: &[&str]) -> String {
    let out = bin(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "eph-solve {args:?}: {err}");
    assert!(out.stdout.is_empty());
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn tmp(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("inputs")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn all_shared_scens_load_1000_agents() {
    for scen in scens() {
        let inst = Source::Scen {
            path: scen.clone(),
            agents: Some(1000),
            map: None,
        }
        .load()
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(inst.num_agents(), 1000);
        let d = inst.check_reachable().unwrap_or_else(|e| panic!("{e}"));
        assert!(
            d.iter().all(|&x| x > 0),
            "{}: some agent starts on its goal",
            scen.display()
        );
        let stem = scen.file_stem().unwrap().to_str().unwrap();
        assert_eq!(inst.name, format!("{stem}_1000agents"));
        // More agents than lines is an error naming the count.
        let e = Source::Scen {
            path: scen,
            agents: Some(1001),
            map: None,
        }
        .load()
        .unwrap_err()
        .to_string();
        assert!(e.contains("only 1000 lines"), "{e}");
    }
}

#[test]
fn shared_scen_lengths_are_octile_and_buckets_match() {
    for scen in scens() {
        let entries = read_scen(&scen).unwrap();
        let grid = read_map(&scen.with_file_name(&entries[0].map_file)).unwrap();
        let n = if scen.ends_with("den312d-random-1.scen") {
            1000
        } else {
            40
        };
        for e in &entries[..n] {
            assert_eq!(e.bucket, (e.optimal_length / 4.0).floor() as u32);
            let ours = octile_distance(&grid, e.start, e.goal).unwrap();
            assert!(
                (ours - e.optimal_length).abs() < 1e-6,
                "{}:{}: file says {}, octile gives {ours}",
                scen.display(),
                e.line,
                e.optimal_length
            );
        }
    }
}

#[test]
fn inspect_every_shared_scen() {
    for scen in scens() {
        let v = ok_json(&["inspect", "--scen", s(&scen)]);
        assert_eq!(v["agents"], 1000);
        let den = scen
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("den312d");
        let (h, w, free) = if den { (81, 65, 2445) } else { (63, 161, 5699) };
        assert_eq!(
            (v["height"].as_u64(), v["width"].as_u64()),
            (Some(h), Some(w))
        );
        assert_eq!(v["free_cells"], free);
        let mk = v["makespan_lower_bound"].as_u64().unwrap();
        let soc = v["soc_lower_bound"].as_u64().unwrap();
        assert!(mk > 0 && soc >= mk && soc <= 1000 * mk);
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        assert_eq!(keys.len(), 6);
    }
    let v = ok_json(&[
        "inspect",
        "--scen",
        s(&scens()[0]),
        "--agents",
        "1",
        "--map",
        s(&shared().join("maps/den312d.map")),
    ]);
    assert_eq!(v["agents"], 1);
    assert_eq!(v["makespan_lower_bound"], v["soc_lower_bound"]);
}

#[test]
fn inspect_each_testset_first_and_last() {
    for path in testsets() {
        let set = TestSet::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(set.len(), 100);
        let agents: u64 = set
            .name
            .split('_')
            .nth(1)
            .unwrap()
            .trim_end_matches("agents")
            .parse()
            .unwrap();
        for k in [0, set.len() - 1] {
            let v = ok_json(&[
                "inspect",
                "--instances",
                s(&path),
                "--index",
                &k.to_string(),
            ]);
            assert_eq!(v["agents"], agents, "{}", path.display());
            let inst = set.instance(k).unwrap();
            assert_eq!(v["height"], inst.grid.height());
            assert_eq!(v["free_cells"], inst.grid.free_cells());
            assert_eq!(inst.name, format!("{}#{k}", set.name));
        }
        let err = fails(&["inspect", "--instances", s(&path), "--index", "100"]);
        assert!(err.contains("has 100 instances"), "{err}");
    }
}

#[test]
fn testset_instances_valid_and_caps_match_reference() {
    for path in testsets() {
        let set = TestSet::load(&path).unwrap();
        for k in 0..set.len() {
            let inst = set.instance(k).unwrap_or_else(|e| panic!("{e}"));
            inst.check_reachable()
                .unwrap_or_else(|e| panic!("{}: {e}", inst.name));
            assert_eq!(inst.max_steps, Some(set.max_steps));
            assert_eq!(
                reference_step_cap(&inst.grid),
                Some(set.max_steps),
                "{}",
                inst.name
            );
        }
    }
}

#[test]
fn testset_grids_equal_movingai_maps() {
    let maps = shared().join("maps");
    let den = read_map(&maps.join("den312d.map")).unwrap();
    let wh = read_map(&maps.join("warehouse-10-20-10-2-1.map")).unwrap();
    let mut checked = 0;
    for path in testsets() {
        let set = TestSet::load(&path).unwrap();
        let want = if set.name.starts_with("den312d") {
            &den
        } else if set.name.starts_with("warehouse") {
            &wh
        } else {
            continue;
        };
        for k in [0, 57, 99] {
            assert_eq!(&*set.instance(k).unwrap().grid, want, "{} #{k}", set.name);
        }
        checked += 1;
    }
    assert_eq!(checked, 10);
}

const MAP: &str = "type octile\nheight 3\nwidth 4\nmap\n....\n.@@.\n....\n";

/// Writes `files` into a fresh folder and runs `inspect --scen <first>`; expects exit 2.
fn scen_case(case: &str, files: &[(&str, &[u8])], extra: &[&str]) -> String {
    let dir = tmp(case);
    for (name, body) in files {
        std::fs::write(dir.join(name), body).unwrap();
    }
    let scen = dir.join(files[0].0);
    let mut args = vec!["inspect", "--scen", s(&scen)];
    args.extend_from_slice(extra);
    let err = fails(&args);
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains("fix: "), "{err}");
    err
}

/// (folder, scen text, map bytes, extra arguments, expected message part).
type Case<'a> = (&'a str, String, &'a [u8], &'a [&'a str], &'a str);

#[test]
fn malformed_scen_and_map_files_exit_2_with_locations() {
    let line = |x: &str| format!("version 1\n{x}\n");
    let good = "0\tm.map\t4\t3\t0\t0\t3\t2\t5";
    let cases: Vec<Case> = vec![
        (
            "cols",
            line("0\tm.map\t4\t3\t0\t0\t3\t2"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:20: too few fields",
        ),
        (
            "num",
            line("0\tm.map\t4\t3\tx\t0\t3\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:13: field 5 (start x) 'x'",
        ),
        (
            "oob",
            line("0\tm.map\t4\t3\t0\t3\t3\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:15: agent 0's start (x 0, y 3) is outside the 4 x 3 map",
        ),
        (
            "blocked",
            line("0\tm.map\t4\t3\t0\t0\t1\t1\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:17: agent 0's goal (x 1, y 1) is on a blocked cell",
        ),
        (
            "dup",
            format!("version 1\n{good}\n0\tm.map\t4\t3\t0\t0\t0\t2\t5\n"),
            MAP.as_bytes(),
            &[],
            "s.scen:3:13: agent 1's start (x 0, y 0) is also the start on line 2",
        ),
        (
            "size",
            line("0\tm.map\t5\t3\t0\t0\t3\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:9: the scen says the map is 5 wide and 3 high",
        ),
        (
            "toomany",
            line(good),
            MAP.as_bytes(),
            &["--agents", "2"],
            "asked for 2 agents but the scenario has only 1 lines",
        ),
        (
            "zero",
            line(good),
            MAP.as_bytes(),
            &["--agents", "0"],
            "--agents 0",
        ),
        (
            "version",
            "version 3\n".into(),
            MAP.as_bytes(),
            &[],
            "s.scen:1:9: scenario version '3'",
        ),
        (
            "empty",
            String::new(),
            MAP.as_bytes(),
            &[],
            "s.scen:1:1: file is empty",
        ),
        (
            "nolines",
            "version 1\n".into(),
            MAP.as_bytes(),
            &[],
            "s.scen:2:1: the scenario has no agent lines",
        ),
        (
            "mapchar",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n....\n.@x.\n....\n",
            &[],
            "m.map:6:3: 'x' is not a map cell letter",
        ),
        (
            "maprow",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n....\n.@.\n....\n",
            &[],
            "m.map:6:4: map row 1 has 3 characters",
        ),
        (
            "maprows",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n....\n....\n",
            &[],
            "m.map:7:1: file ends after 2 of 3 map rows",
        ),
        (
            "mapextra",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n....\n....\n....\n....\n",
            &[],
            "m.map:8:1: extra line",
        ),
        (
            "mapheader",
            line(good),
            b"type octile\nheight 3\nmap\n",
            &[],
            "m.map:3:1: expected a size line",
        ),
        (
            "mapsize",
            line(good),
            b"type octile\nheight 100000\nwidth 100000\nmap\n",
            &[],
            "m.map:3:1: map size 100000 x 100000 is larger than the limit of 16777216 cells",
        ),
        (
            "mapzero",
            line(good),
            b"type octile\nheight 0\nwidth 4\nmap\n",
            &[],
            "m.map:2:8: height '0' must be at least 1",
        ),
        (
            "mapnum",
            line(good),
            b"type octile\nheight three\nwidth 4\nmap\n",
            &[],
            "m.map:2:8: height 'three' is not a whole number",
        ),
        (
            "maputf8",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n..\xfe.\n",
            &[],
            "m.map:5:3: file is not UTF-8",
        ),
        ("mapempty", line(good), b"", &[], "m.map:1:1: file is empty"),
    ];
    for (case, scen, map, extra, want) in cases {
        let err = scen_case(case, &[("s.scen", scen.as_bytes()), ("m.map", map)], extra);
        assert!(
            err.contains(want),
            "case {case}:\n got: {err}\nwant: {want}"
        );
    }
    // The map the scen names is missing.
    let err = scen_case("nomap", &[("s.scen", line(good).as_bytes())], &[]);
    assert!(
        err.contains("s.scen:2:3: map 'm.map' named here was not found"),
        "{err}"
    );
    // A scen file that does not exist is an I/O error, also exit 2.
    let err = fails(&["inspect", "--scen", "/nonexistent/x.scen"]);
    assert!(
        err.starts_with("error: /nonexistent/x.scen: cannot read file"),
        "{err}"
    );
    // Unreachable goal: named agent, exit 2.
    let err = scen_case(
        "unreach",
        &[
            ("s.scen", line("0\tm.map\t3\t1\t0\t0\t2\t0\t2").as_bytes()),
            ("m.map", b"type octile\nheight 1\nwidth 3\nmap\n.@.\n"),
        ],
        &[],
    );
    // Named at the agent's line and its goal field, in the file's own x/y terms.
    assert!(
        err.contains(
            "s.scen:2:17): agent 0's goal (x 2, y 0) cannot be reached from its start (x 0, y 0)"
        ),
        "{err}"
    );
}

#[test]
fn crlf_scen_and_explicit_map() {
    let dir = tmp("crlf");
    std::fs::write(dir.join("grid.map"), MAP.replace('\n', "\r\n")).unwrap();
    std::fs::write(
        dir.join("s.scen"),
        "version 1.0\r\n0\tother.map\t4\t3\t0\t0\t3\t2\t5\r\n1\tother.map\t4\t3\t3\t0\t0\t2\t5\r\n",
    )
    .unwrap();
    let v = ok_json(&[
        "inspect",
        "--scen",
        s(&dir.join("s.scen")),
        "--map",
        s(&dir.join("grid.map")),
    ]);
    assert_eq!(v["agents"], 2);
    assert_eq!(v["free_cells"], 10);
    assert_eq!(v["makespan_lower_bound"], 5);
    assert_eq!(v["soc_lower_bound"], 10);
}

#[test]
fn malformed_testset_json_exit_2() {
    let dir = tmp("json");
    let bad = dir.join("bad.json");
    std::fs::write(&bad, "{\"name\": \"x\",\n \"map_height\": [1]}").unwrap();
    let err = fails(&["inspect", "--instances", s(&bad), "--index", "0"]);
    assert!(
        err.contains("bad.json:2:15: invalid test-set JSON: invalid type: sequence"),
        "{err}"
    );
    std::fs::write(&bad, b"\xff\xfe").unwrap();
    let err = fails(&["inspect", "--instances", s(&bad), "--index", "0"]);
    assert!(err.contains("bad.json:1:1: invalid test-set JSON"), "{err}");
    std::fs::write(
        &bad,
        r#"{"name":"x","map_height":1,"map_width":2,"max_steps":5,"grid":[".."],"instances":[{"starts":[[0,0],[0,0]],"goals":[[0,1],[0,0]]}]}"#,
    )
    .unwrap();
    let err = fails(&["inspect", "--instances", s(&bad), "--index", "0"]);
    assert!(
        err.contains("instances[0]: agents 0 and 1 have the same start (row 0, col 0)"),
        "{err}"
    );
}

fn read_all(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn generators_are_reproducible_and_reachable() {
    let runs = [
        vec![
            "gen", "random", "--size", "24", "--agents", "20", "--seed", "9",
        ],
        vec![
            "gen",
            "random",
            "--size",
            "30",
            "--density",
            "0.45",
            "--agents",
            "8",
            "--seed",
            "2",
        ],
        vec![
            "gen",
            "warehouse",
            "--shelf-rows",
            "3",
            "--shelf-cols",
            "4",
            "--aisle",
            "1",
            "--border",
            "1",
            "--agents",
            "30",
            "--seed",
            "4",
        ],
        vec![
            "gen",
            "rooms",
            "--height",
            "30",
            "--width",
            "41",
            "--room",
            "7",
            "--clutter",
            "0.1",
            "--agents",
            "25",
            "--seed",
            "5",
        ],
    ];
    for args in &runs {
        let (a, b) = (tmp("gen-a"), tmp("gen-b"));
        for d in [&a, &b] {
            let mut full = args.clone();
            full.extend(["--out", s(d), "--name", "x"]);
            let v = ok_json(&full);
            assert_eq!(v["agents"].as_u64(), args[args.len() - 3].parse().ok());
        }
        let (fa, fb) = (read_all(&a), read_all(&b));
        assert_eq!(fa.len(), 2);
        assert_eq!(fa, fb, "same seed, same bytes: {args:?}");
        let inst = Source::Scen {
            path: a.join("x.scen"),
            agents: None,
            map: None,
        }
        .load()
        .unwrap();
        inst.check_reachable().unwrap();
        // A different seed gives different files.
        let c = tmp("gen-c");
        let mut other = args.clone();
        let last = other.len() - 1;
        other[last] = "12345";
        other.extend(["--out", s(&c), "--name", "x"]);
        ok_json(&other);
        assert_ne!(read_all(&c), fa, "{args:?}");
    }
    let d = tmp("gen-bad");
    let gen_fails = |args: &str| {
        let mut v: Vec<&str> = args.split_whitespace().collect();
        v.extend(["--out", s(&d)]);
        fails(&v)
    };
    let cases = [
        (
            "gen random --size 3 --agents 5 --seed 1",
            "5 agents need 10 distinct free cells",
        ),
        (
            "gen random --size 8 --density 1.5 --agents 1 --seed 1",
            "--density 1.5 is not in [0, 1)",
        ),
        (
            "gen warehouse --border 0 --agents 1 --seed 1",
            "--border must be at least 1",
        ),
        (
            "gen warehouse --agents 1 --seed 1 --name a/b",
            "is not a plain file stem",
        ),
    ];
    for (args, want) in cases {
        let err = gen_fails(args);
        assert!(err.contains(want), "{args}: {err}");
    }
}

/// The demo maps in maps/ are exactly what the commands in maps/README.md produce.
#[test]
fn demo_maps_match_their_readme_commands() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("maps/README.md")).unwrap();
    let commands: Vec<&str> = readme
        .lines()
        .filter_map(|l| l.trim().strip_prefix("eph-solve gen "))
        .collect();
    assert_eq!(
        commands.len(),
        2,
        "maps/README.md lists one command per demo pair"
    );
    for cmd in commands {
        let out = tmp("demo");
        let mut args: Vec<&str> = vec!["gen"];
        let mut words = cmd.split_whitespace().peekable();
        let mut name = None;
        while let Some(w) = words.next() {
            match w {
                "--out" => {
                    words.next();
                    args.extend(["--out", s(&out)]);
                }
                "--name" => {
                    name = words.next();
                    args.extend(["--name", name.unwrap()]);
                }
                _ => args.push(w),
            }
        }
        let name = name.expect("demo commands give --name");
        ok_json(&args);
        for ext in ["map", "scen"] {
            let file = format!("{name}.{ext}");
            assert_eq!(
                std::fs::read(out.join(&file)).unwrap(),
                std::fs::read(root.join("maps").join(&file)).unwrap(),
                "maps/{file} differs from what `eph-solve gen {cmd}` writes"
            );
        }
        let v = ok_json(&[
            "inspect",
            "--scen",
            s(&root.join("maps").join(format!("{name}.scen"))),
        ]);
        assert!(v["agents"].as_u64().unwrap() >= 32);
    }
}

// ---------------------------------------------------------------------------------------------
// Issue 8: bad input everywhere (solve, library, model, ONNX Runtime, flags), determinism.
// ---------------------------------------------------------------------------------------------

use eph::error::Error;
use eph::planner::{Planner, Problem, SolveOptions, MAX_MEMORY_BYTES};
use eph::{Grid, Pos};

fn bin_env(args: &[&str], env: &[(&str, &Path)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_eph-solve"));
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run eph-solve")
}

/// Runs a solve with `--out`, `--trace` and `--plan` into `dir` appended; expects exit `code`, a
/// one-line `error: ...` on stderr (with a `fix:` line unless it is clap's), nothing on stdout
/// and none of the three files written. Returns stderr.
fn solve_fails_env(dir: &Path, args: &[&str], env: &[(&str, &Path)], code: i32) -> String {
    let (out, trace, plan) = (
        dir.join("out.json"),
        dir.join("trace.json"),
        dir.join("plan.txt"),
    );
    let mut full: Vec<&str> = args.to_vec();
    full.extend(["--out", s(&out), "--trace", s(&trace), "--plan", s(&plan)]);
    let o = bin_env(&full, env);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "eph-solve {full:?}: {err}");
    assert!(o.stdout.is_empty(), "{full:?}: stdout not empty");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // clap's own messages (exit 2 too) end in a usage line or a --help hint instead.
    if !err.contains("Usage:") && !err.contains("try '--help'") {
        assert!(err.contains("\n  fix: "), "{full:?}: no fix line: {err}");
    }
    for p in [&out, &trace, &plan] {
        assert!(!p.exists(), "{full:?} wrote {}", p.display());
    }
    err
}

fn solve_fails(dir: &Path, args: &[&str], code: i32) -> String {
    solve_fails_env(dir, args, &[], code)
}

/// A folder holding the 3x4 map `m.map` and a two-agent scen `s.scen` on it (the reference has
/// no step cap for 3x4, so solves need --max-steps).
fn tiny(case: &str) -> (PathBuf, PathBuf) {
    let dir = tmp(case);
    std::fs::write(dir.join("m.map"), MAP).unwrap();
    let scen = dir.join("s.scen");
    std::fs::write(
        &scen,
        "version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t5\n0\tm.map\t4\t3\t3\t0\t0\t2\t5\n",
    )
    .unwrap();
    (dir, scen)
}

/// The files of the shipped default list, `models/eph.models`.
fn shipped_models() -> Vec<PathBuf> {
    eph::network::set::model_files(&[repo("models/eph.models")]).unwrap()
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Input files the solve command reads, each broken in one way: exit 2, file and line named,
/// nothing written.
#[test]
fn solve_rejects_bad_input_files_with_exit_2_and_writes_nothing() {
    let (dir, scen) = tiny("solve-files");
    let w = |name: &str, body: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, body).unwrap();
        p
    };
    let sc = s(&scen).to_string();
    let nonutf8 = w("u.scen", b"version 1\n0\tm.map\t4\t3\t0\t\xe90\t3\t2\t5\n");
    let empty_json = w("empty.json", b"");
    let trunc_json = w(
        "trunc.json",
        br#"{"name":"x","map_height":1,"map_width":2,"max_steps":5,"grid":[".."],"instances":[{"starts":[[0,0]"#,
    );
    let huge_json = w(
        "huge.json",
        br#"{"name":"x","map_height":100000,"map_width":100000,"max_steps":5,"grid":[],"instances":[{"starts":[],"goals":[]}]}"#,
    );
    let big_coord = w(
        "coord.json",
        br#"{"name":"x","map_height":1,"map_width":2,"max_steps":5,"grid":[".."],"instances":[{"starts":[[0,99999999999]],"goals":[[0,1]]}]}"#,
    );
    let no_agents = w(
        "none.json",
        br#"{"name":"x","map_height":1,"map_width":2,"max_steps":5,"grid":[".."],"instances":[{"starts":[],"goals":[]}]}"#,
    );
    let dup_goal = w(
        "dupgoal.json",
        br#"{"name":"x","map_height":1,"map_width":3,"max_steps":5,"grid":["..."],"instances":[{"starts":[[0,0],[0,1]],"goals":[[0,2],[0,2]]}]}"#,
    );
    let unreach = w(
        "unreach.json",
        br#"{"name":"x","map_height":1,"map_width":3,"max_steps":5,"grid":[".@."],"instances":[{"starts":[[0,0]],"goals":[[0,2]]}]}"#,
    );
    let letters = w(
        "letter.json",
        br#"{"name":"x","map_height":1,"map_width":3,"max_steps":5,"grid":[".#."],"instances":[{"starts":[[0,0]],"goals":[[0,2]]}]}"#,
    );
    let rows = w(
        "rows.json",
        br#"{"name":"x","map_height":2,"map_width":3,"max_steps":5,"grid":["..."],"instances":[{"starts":[[0,0]],"goals":[[0,2]]}]}"#,
    );
    let starts_type = w(
        "type.json",
        br#"{"name":"x","map_height":1,"map_width":3,"max_steps":5,"grid":["..."],"instances":[{"starts":"0,0","goals":[[0,2]]}]}"#,
    );
    let missing = dir.join("missing.scen");
    let a_dir = dir.join("a-folder.scen");
    std::fs::create_dir_all(&a_dir).unwrap();
    let m3 = ["--max-steps", "3"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--scen", s(&missing)], "missing.scen: cannot read file: No such file"),
        (vec!["--scen", s(&a_dir)], "a-folder.scen: cannot read file"),
        (vec!["--scen", &sc, "--map", "/nonexistent/m.map"], "/nonexistent/m.map: cannot read file"),
        (vec!["--instances", "/nonexistent/t.json", "--index", "0"], "/nonexistent/t.json: cannot read file"),
        (vec!["--scen", s(&nonutf8)], "u.scen:2:15: file is not UTF-8 text (byte 0xe9)"),
        (vec!["--instances", s(&empty_json), "--index", "0"], "empty.json:1:1: file is empty; expected a EPH test-set JSON file"),
        (vec!["--instances", s(&trunc_json), "--index", "0"], "trunc.json:1:98: invalid test-set JSON: EOF while parsing a list"),
        (vec!["--instances", s(&huge_json), "--index", "0"], "huge.json: map_height 100000 x map_width 100000 is not a valid map size"),
        (vec!["--instances", s(&big_coord), "--index", "0"], "instances[0]: agent 0's start (row 0, col -2147483648) is outside the 1x2 grid"),
        (vec!["--instances", s(&no_agents), "--index", "0"], "instances[0]: the instance has no agents"),
        (vec!["--instances", s(&dup_goal), "--index", "0"], "instances[0]: agents 0 and 1 have the same goal (row 0, col 2)"),
        (vec!["--instances", s(&unreach), "--index", "0"], "unreach.json): instances[0]: agent 0's goal (row 0, col 2) cannot be reached from its start (row 0, col 0)"),
        (vec!["--instances", s(&letters), "--index", "0"], "letter.json: grid[0] character 2 is '#', not a map letter"),
        (vec!["--instances", s(&rows), "--index", "0"], "rows.json: grid has 1 rows, expected map_height 2"),
        (vec!["--instances", s(&starts_type), "--index", "0"], "type.json:1:98: invalid test-set JSON: invalid type: string \"0,0\", expected a sequence"),
        (vec!["--instances", s(&unreach), "--index", "7"], "--index 7 is out of range: "),
    ];
    for (mut args, want) in cases {
        args.extend(m3);
        let err = solve_fails(&dir, &args, 2);
        assert!(err.contains(want), "{args:?}\n got: {err}\nwant: {want}");
    }
}

/// Scen and map defects not covered by `malformed_scen_and_map_files_exit_2_with_locations`.
#[test]
fn more_malformed_scen_and_map_files() {
    let line = |x: &str| format!("version 1\n{x}\n");
    let good = "0\tm.map\t4\t3\t0\t0\t3\t2\t5";
    let cases: Vec<Case> = vec![
        (
            "toomanycols",
            line("0\tm.map\t4\t3\t0\t0\t3\t2\t5\t9"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:23: too many fields: found 10, expected 9",
        ),
        (
            "spaces",
            line("0 m.map 4 3 0 0 3 2 5"),
            MAP.as_bytes(),
            &[],
            "separated by spaces; the format needs TABs",
        ),
        (
            "noversion",
            format!("{good}\n"),
            MAP.as_bytes(),
            &[],
            "s.scen:1:1: expected the first line 'version 1'",
        ),
        (
            "nonnum-opt",
            line("0\tm.map\t4\t3\t0\t0\t3\t2\tfive"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:21: field 9 (optimal length) 'five' is not a number ≥ 0",
        ),
        (
            "neg",
            line("0\tm.map\t4\t3\t0\t0\t-3\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:17: field 7 (goal x) '-3' is not a whole number ≥ 0",
        ),
        (
            "goal-oob-x",
            line("0\tm.map\t4\t3\t0\t0\t4\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:17: agent 0's goal (x 4, y 2) is outside the 4 x 3 map",
        ),
        (
            "huge-coord",
            line("0\tm.map\t4\t3\t0\t0\t99999999999\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:17: field 7 (goal x) '99999999999' is far too large",
        ),
        (
            "start-blocked",
            line("0\tm.map\t4\t3\t1\t1\t3\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:13: agent 0's start (x 1, y 1) is on a blocked cell",
        ),
        (
            "dupgoal",
            format!("version 1\n{good}\n0\tm.map\t4\t3\t1\t0\t3\t2\t5\n"),
            MAP.as_bytes(),
            &[],
            "s.scen:3:17: agent 1's goal (x 3, y 2) is also the goal on line 2",
        ),
        (
            "height",
            line("0\tm.map\t4\t9\t0\t0\t3\t2\t5"),
            MAP.as_bytes(),
            &[],
            "s.scen:2:11: the scen says the map is 4 wide and 9 high",
        ),
        (
            "twomaps",
            format!("version 1\n{good}\n0\tother.map\t4\t3\t1\t0\t3\t0\t5\n"),
            MAP.as_bytes(),
            &[],
            "s.scen:3:3: this line names map 'other.map' but line 2 names 'm.map'",
        ),
        (
            "maprowlong",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n....\n.@@..\n....\n",
            &[],
            "m.map:6:5: map row 1 is longer than the width 4 (5 characters)",
        ),
        (
            "maptype",
            line(good),
            b"type hex\nheight 3\nwidth 4\nmap\n....\n.@@.\n....\n",
            &[],
            "m.map:1:6: map type 'hex' is not supported",
        ),
        (
            "mapnomap",
            line(good),
            b"type octile\nheight 3\nwidth 4\n....\n.@@.\n....\n",
            &[],
            "m.map:4:1: expected the header line 'map', found '....'",
        ),
        (
            "maptwice",
            line(good),
            b"type octile\nheight 3\nheight 3\nmap\n",
            &[],
            "m.map:3:1: 'height' given twice (first on line 2)",
        ),
        (
            "mapspace",
            line(good),
            b"type octile\nheight 3\nwidth 4\nmap\n....\n. @.\n....\n",
            &[],
            "m.map:6:2: ' ' is not a map cell letter",
        ),
        (
            "maphuge",
            line(good),
            b"type octile\nheight 99999999999999999999999\nwidth 4\nmap\n",
            &[],
            "m.map:2:8: height '99999999999999999999999' is far too large",
        ),
        (
            "mapwide",
            line(good),
            b"type octile\nheight 1\nwidth 16777217\nmap\n",
            &[],
            "m.map:3:1: map size 1 x 16777217 is larger than the limit",
        ),
        (
            "agents-many",
            line(good),
            MAP.as_bytes(),
            &["--agents", "18446744073709551615"],
            "asked for 18446744073709551615 agents but the scenario has only 1 lines",
        ),
    ];
    for (case, scen, map, extra, want) in cases {
        let err = scen_case(case, &[("s.scen", scen.as_bytes()), ("m.map", map)], extra);
        assert!(
            err.contains(want),
            "case {case}:\n got: {err}\nwant: {want}"
        );
    }
}

/// An absurd map header is refused before anything is allocated, at once.
#[test]
fn absurd_sizes_fail_fast() {
    let dir = tmp("absurd");
    let map = dir.join("m.map");
    let scen = dir.join("s.scen");
    std::fs::write(
        &scen,
        "version 1\n0\tm.map\t100000\t100000\t0\t0\t3\t2\t5\n",
    )
    .unwrap();
    let mut body = b"type octile\nheight 100000\nwidth 100000\nmap\n".to_vec();
    body.extend(std::iter::repeat_n(b'.', 100_000));
    body.push(b'\n');
    std::fs::write(&map, body).unwrap();
    let started = std::time::Instant::now();
    let err = solve_fails(&dir, &["--scen", s(&scen), "--max-steps", "5"], 2);
    assert!(
        err.contains(
            "m.map:3:1: map size 100000 x 100000 is larger than the limit of 16777216 cells"
        ),
        "{err}"
    );
    assert!(
        started.elapsed().as_secs_f64() < 5.0,
        "took {:?}",
        started.elapsed()
    );
    // In memory: the per-goal fields of 4096 x 4096 cells x 200 agents (16 GB) are refused
    // before they are allocated.
    let starts: Vec<Pos> = (0..200).map(|i| Pos::new(0, i)).collect();
    let goals: Vec<Pos> = (0..200).map(|i| Pos::new(4095, i)).collect();
    let started = std::time::Instant::now();
    let e = Problem::from_grid("big", Grid::open(4096, 4096), starts, goals).unwrap_err();
    assert!(matches!(e, Error::Instance { .. }), "{e:?}");
    let m = e.to_string();
    assert!(
        m.contains("200 agents on a 4096x4096 map need 15.6 GiB of per-goal fields"),
        "{m}"
    );
    assert!(m.contains("the limit of 8.0 GiB"), "{m}");
    assert!(started.elapsed().as_secs_f64() < 5.0);
    assert_eq!(MAX_MEMORY_BYTES, 8 << 30);
    // A grid built in memory obeys the readers' size limit too.
    let e = Problem::from_grid(
        "wide",
        Grid::open(1, 16_777_217),
        vec![Pos::new(0, 0)],
        vec![Pos::new(0, 1)],
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains("the 1x16777217 map has more than the limit of 16777216 cells"),
        "{e}"
    );
}

/// Arguments that do not fit together, or do not fit the instance: exit 2, nothing written.
#[test]
fn invalid_flag_combinations_exit_2() {
    let (dir, scen) = tiny("flags");
    let sc = s(&scen).to_string();
    let ts = testsets()[0].clone();
    let ts = s(&ts).to_string();
    let here = dir.join("same.json");
    let nodir = "/nonexistent-dir/out.json".to_string();
    let model = s(&repo("models/eph.onnx")).to_string();
    let nested = dir.join("nested.models");
    std::fs::write(
        &nested,
        format!("{}\n", repo("models/eph.models").display()),
    )
    .unwrap();
    let nested = s(&nested).to_string();
    let nested_error = format!(
        "nested.models:1:1: `{}` is itself a model list",
        repo("models/eph.models").display()
    );
    let blank = dir.join("blank.models");
    std::fs::write(&blank, "# no models\n").unwrap();
    let blank = s(&blank).to_string();
    let gap = dir.join("gap.models");
    std::fs::write(&gap, format!("{model}\nnowhere.onnx\n")).unwrap();
    let gap = s(&gap).to_string();
    let gap_error = format!(
        "gap.models:2:1: `nowhere.onnx` is not a file (looked for {})",
        dir.join("nowhere.onnx").display()
    );
    // One past the default list's last member (eph-structured: 15 per model).
    let shipped = shipped_models().len();
    let members = 15 * shipped;
    let past = members.to_string();
    let past_error = format!(
        "--member {past} does not exist: eph-structured has 15 members on each of {shipped} models ({past} in all)"
    );
    // A trajectory holds 8 bytes per agent and step.
    let huge_error = format!(
        "2 agents and {past} member(s) needs up to {:.1} GiB of trajectories, more than the limit of 8.0 GiB",
        1e12 * 2.0 * 8.0 * members as f64 / (1u64 << 30) as f64
    );
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--scen", &sc],
            "the map is 3x4: the reference has no step cap for it",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "0"],
            "the step cap must be at least 1",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--threads", "0"],
            "the thread count must be at least 1",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--threads", "99999"],
            "--threads 99999 is more than the limit of 1024",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--member", &past],
            &past_error,
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--member",
                "15",
                "--model",
                &model,
            ],
            "--member 15 does not exist: eph-structured has 15 members\n",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--model", &nested],
            &nested_error,
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--model", &blank],
            "blank.models: the model list names no model",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--model", &gap],
            &gap_error,
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--tau",
                "0,1",
                "--rho",
                "3",
                "--member",
                "2",
                "--model",
                &model,
            ],
            "--member 2 does not exist: tau x rho grid has 2 members",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--agents", "0"],
            "--agents 0: an instance needs at least one agent",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--agents", "3"],
            "asked for 3 agents but the scenario has only 2 lines",
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--tau",
                "3",
                "--rho",
                "3",
            ],
            "--tau 3 is not an A* type",
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--tau",
                "1",
                "--rho",
                "0",
            ],
            "--rho 0 is out of range",
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--tau",
                "1",
                "--rho",
                "65",
            ],
            "--rho 65 is out of range",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "1000000000000"],
            &huge_error,
        ),
        // clap's own checks.
        (
            vec!["--scen", &sc, "--instances", &ts, "--index", "0"],
            "cannot be used with",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--tau", "0"],
            "--rho",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--rho", "3"],
            "--tau",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "5", "--aep", "off"],
            "--tau",
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--ensemble",
                "eph-random",
                "--tau",
                "1",
                "--rho",
                "3",
            ],
            "cannot be used with",
        ),
        (
            vec!["--instances", &ts, "--index", "0", "--agents", "3"],
            "cannot be used with",
        ),
        (vec!["--instances", &ts], "--index"),
        (vec!["--scen", &sc, "--index", "0"], "cannot be used with"),
        (vec!["--max-steps", "5"], "--scen"),
        (
            vec!["--scen", &sc, "--threads", "two"],
            "invalid value 'two' for '--threads <N>'",
        ),
        (
            vec!["--scen", &sc, "--max-steps", "many"],
            "invalid value 'many' for '--max-steps <T>'",
        ),
        (
            vec!["--scen", &sc, "--ensemble", "best"],
            "invalid value 'best' for '--ensemble",
        ),
        (
            vec!["--scen", &sc, "--frobnicate"],
            "unexpected argument '--frobnicate'",
        ),
        // A trace shows a member's own episode, not a finished plan (and solve_fails asks for one).
        (
            vec!["--scen", &sc, "--max-steps", "5", "--finish"],
            "the argument '--finish' cannot be used with '--trace <FILE.json>'",
        ),
        (
            vec![
                "--scen",
                &sc,
                "--max-steps",
                "5",
                "--finish",
                "--rerun-spawn",
            ],
            "the argument '--finish' cannot be used with",
        ),
    ];
    for (args, want) in cases {
        let err = solve_fails(&dir, &args, 2);
        assert!(err.contains(want), "{args:?}\n got: {err}\nwant: {want}");
    }
    // A negative number reaches the option's own parser or range check (main.rs,
    // negative_values), not clap's "unexpected argument '-5'"; in a subcommand too (inspect,
    // below).
    for (rest, want) in [
        ("--max-steps -5", "invalid value '-5' for '--max-steps <T>'"),
        ("--tau 1 --rho -1", "invalid value '-1' for '--rho <RHO>'"),
        (
            "--max-steps 5 --time-limit -1",
            "--time-limit -1 is not a positive number of seconds",
        ),
    ] {
        let mut args = vec!["--scen", sc.as_str()];
        args.extend(rest.split(' '));
        let err = solve_fails(&dir, &args, 2);
        assert!(err.contains(want), "{args:?}\n got: {err}\nwant: {want}");
    }
    // Output paths are checked before any work.
    let o = bin(&["--scen", &sc, "--max-steps", "5", "--out", &nodir]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--out /nonexistent-dir/out.json: the folder /nonexistent-dir does not exist"),
        "{err}"
    );
    let o = bin(&["--scen", &sc, "--max-steps", "5", "--out", s(&dir)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("is a folder"), "{err}");
    let o = bin(&[
        "--scen",
        &sc,
        "--max-steps",
        "5",
        "--out",
        s(&here),
        "--plan",
        s(&here),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--out and --plan both name"), "{err}");
    assert!(!here.exists());
    let err = fails(&["inspect", "--scen", &sc, "--agents", "-2"]);
    assert!(
        err.contains("invalid value '-2' for '--agents <N>'"),
        "{err}"
    );
    // gen cannot create its output folder where a file is.
    let err = fails(&[
        "gen", "random", "--size", "8", "--agents", "1", "--seed", "1", "--out", &sc,
    ]);
    assert!(
        err.contains("s.scen: cannot write file: File exists"),
        "{err}"
    );
    assert!(err.contains("fix: a file is in the way"), "{err}");
}

/// The library reports the same problems as typed errors, without a model.
#[test]
fn library_errors_are_typed() {
    let p = Pos::new;
    let g = || Grid::new(1, 3, vec![false, true, false]);
    let instance_err = |r: eph::Result<Problem>, want: &str| {
        let e = r.expect_err(want);
        assert!(matches!(e, Error::Instance { .. }), "{e:?}");
        assert!(e.to_string().contains(want), "{e}\nwant: {want}");
    };
    instance_err(Problem::from_grid("t", g(), vec![], vec![]), "no agents");
    instance_err(
        Problem::from_grid("t", g(), vec![p(0, 0)], vec![]),
        "1 starts but 0 goals",
    );
    instance_err(
        Problem::from_grid("t", g(), vec![p(0, 5)], vec![p(0, 0)]),
        "agent 0's start (row 0, col 5) is outside the 1x3 grid",
    );
    instance_err(
        Problem::from_grid("t", g(), vec![p(0, 0)], vec![p(0, 1)]),
        "agent 0's goal (row 0, col 1) is on an obstacle",
    );
    instance_err(
        Problem::from_grid("t", g(), vec![p(0, 0), p(0, 0)], vec![p(0, 0), p(0, 2)]),
        "agents 0 and 1 have the same start",
    );
    instance_err(
        Problem::from_grid("t", g(), vec![p(0, 0)], vec![p(0, 2)]),
        "cannot be reached",
    );
    let ok = Problem::from_grid("t", Grid::open(1, 3), vec![p(0, 0)], vec![p(0, 2)]).unwrap();
    instance_err(
        ok.with_starts(vec![p(0, 7)]),
        "agent 0's start (row 0, col 7) is outside",
    );
    instance_err(
        ok.with_starts(vec![p(0, 0), p(0, 1)]),
        "2 starts but 1 goals",
    );

    let usage = |o: SolveOptions, want: &str| {
        let e = Planner::check(&ok, &o).expect_err(want);
        assert!(matches!(e, Error::Usage { .. }), "{e:?}");
        assert!(e.to_string().contains(want), "{e}\nwant: {want}");
    };
    let base = || SolveOptions::for_problem(&ok);
    usage(base(), "the reference has no step cap for it");
    usage(base().max_steps(0), "at least 1");
    usage(base().max_steps(8).threads(0), "thread count");
    usage(
        base().max_steps(8).only_member(15),
        "member 15 does not exist: the ensemble has 15 members",
    );
    let mut none = base().max_steps(8);
    none.members.clear();
    usage(none, "no members");
    usage(base().max_steps(usize::MAX), "of trajectories");
    assert_eq!(
        Planner::check(&ok, &base().max_steps(8).threads(1000)).unwrap(),
        8
    );

    // Parse errors carry the location as data.
    let dir = tmp("lib-parse");
    std::fs::write(
        dir.join("m.map"),
        "type octile\nheight 1\nwidth 2\nmap\n.x\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("s.scen"),
        "version 1\n0\tm.map\t2\t1\t0\t0\t1\t0\t1\n",
    )
    .unwrap();
    let e = Problem::load(&Source::Scen {
        path: dir.join("s.scen"),
        agents: None,
        map: None,
    })
    .unwrap_err();
    match &e {
        Error::Parse { at, message, fix } => {
            assert_eq!(
                (at.path.as_path(), at.line, at.column),
                (dir.join("m.map").as_path(), 5, 2)
            );
            assert!(
                message.contains("'x' is not a map cell letter"),
                "{message}"
            );
            assert!(!fix.is_empty());
        }
        other => panic!("{other:?}"),
    }
    let e = Problem::load(&Source::TestSet {
        path: dir.join("none.json"),
        index: 0,
    })
    .unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e:?}");
    let e = Planner::load(dir.join("none.onnx")).unwrap_err();
    assert!(matches!(e, Error::Model { .. }), "{e:?}");
}

/// Tiny ONNX models written as protobuf bytes by hand (no Python, no fixtures): the contract's
/// interface wired with Identity/Less nodes, and variants that break it in one way each.
mod onnx {
    pub const FLOAT: i64 = 1;
    pub const INT64: i64 = 7;
    pub const BOOL: i64 = 9;
    pub const DOUBLE: i64 = 11;

    fn varint(out: &mut Vec<u8>, mut v: u64) {
        loop {
            let b = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(b);
                return;
            }
            out.push(b | 0x80);
        }
    }

    fn int(out: &mut Vec<u8>, field: u64, v: i64) {
        varint(out, field << 3);
        varint(out, v as u64);
    }

    fn bytes(out: &mut Vec<u8>, field: u64, b: &[u8]) {
        varint(out, (field << 3) | 2);
        varint(out, b.len() as u64);
        out.extend_from_slice(b);
    }

    /// A graph input or output: name, element type, dims ("N,6,9,9": numbers are fixed, names
    /// symbolic).
    #[derive(Clone)]
    pub struct Io(pub String, pub i64, pub String);

    pub struct Node {
        pub op: &'static str,
        pub inputs: Vec<String>,
        pub outputs: Vec<String>,
        /// Integer attributes, e.g. `("axis", 0)`.
        pub ints: Vec<(&'static str, i64)>,
    }

    pub struct Model {
        pub inputs: Vec<Io>,
        pub outputs: Vec<Io>,
        pub nodes: Vec<Node>,
        pub metadata: Vec<(String, String)>,
    }

    fn io(name: &str, ty: i64, dims: &str) -> Io {
        Io(name.into(), ty, dims.into())
    }

    pub fn node(op: &'static str, inputs: &[&str], output: &str) -> Node {
        Node {
            op,
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: vec![output.into()],
            ints: vec![],
        }
    }

    impl Model {
        /// Follows the contract (models/README.md) with hidden size 4: `q = last_act`,
        /// `hidden_out = hidden`, `comm = pass_agent < pass_agent` (all false).
        pub fn contract() -> Model {
            Model {
                inputs: vec![
                    io("obs", FLOAT, "N,6,9,9"),
                    io("last_act", FLOAT, "N,5"),
                    io("hidden", FLOAT, "N,4"),
                    io("pass_agent", INT64, "K"),
                    io("pass_other", INT64, "K"),
                    io("pass_cell", INT64, "K"),
                    io("self_pass", INT64, "N"),
                ],
                outputs: vec![
                    io("q", FLOAT, "N,5"),
                    io("hidden_out", FLOAT, "N,4"),
                    io("comm", BOOL, "K"),
                ],
                nodes: vec![
                    node("Identity", &["last_act"], "q"),
                    node("Identity", &["hidden"], "hidden_out"),
                    node("Less", &["pass_agent", "pass_agent"], "comm"),
                ],
                metadata: vec![],
            }
        }

        pub fn input(&mut self, name: &str) -> &mut Io {
            self.inputs.iter_mut().find(|i| i.0 == name).unwrap()
        }

        pub fn output(&mut self, name: &str) -> &mut Io {
            self.outputs.iter_mut().find(|i| i.0 == name).unwrap()
        }

        pub fn encode(&self) -> Vec<u8> {
            let value_info = |v: &Io| {
                let mut shape = Vec::new();
                for d in v.2.split(',') {
                    let mut dim = Vec::new();
                    match d.parse::<i64>() {
                        Ok(n) => int(&mut dim, 1, n),
                        Err(_) => bytes(&mut dim, 2, d.as_bytes()),
                    }
                    bytes(&mut shape, 1, &dim);
                }
                let mut tensor = Vec::new();
                int(&mut tensor, 1, v.1);
                bytes(&mut tensor, 2, &shape);
                let mut ty = Vec::new();
                bytes(&mut ty, 1, &tensor);
                let mut out = Vec::new();
                bytes(&mut out, 1, v.0.as_bytes());
                bytes(&mut out, 2, &ty);
                out
            };
            let mut graph = Vec::new();
            for (k, n) in self.nodes.iter().enumerate() {
                let mut nb = Vec::new();
                for i in &n.inputs {
                    bytes(&mut nb, 1, i.as_bytes());
                }
                for o in &n.outputs {
                    bytes(&mut nb, 2, o.as_bytes());
                }
                bytes(&mut nb, 3, format!("n{k}").as_bytes());
                bytes(&mut nb, 4, n.op.as_bytes());
                for (name, v) in &n.ints {
                    let mut at = Vec::new();
                    bytes(&mut at, 1, name.as_bytes());
                    int(&mut at, 3, *v);
                    int(&mut at, 20, 2); // AttributeType INT
                    bytes(&mut nb, 5, &at);
                }
                bytes(&mut graph, 1, &nb);
            }
            bytes(&mut graph, 2, b"contract-test");
            for i in &self.inputs {
                bytes(&mut graph, 11, &value_info(i));
            }
            for o in &self.outputs {
                bytes(&mut graph, 12, &value_info(o));
            }
            let mut model = Vec::new();
            int(&mut model, 1, 8); // ir_version
            bytes(&mut model, 2, b"eph tests/inputs.rs");
            bytes(&mut model, 7, &graph);
            let mut opset = Vec::new();
            bytes(&mut opset, 1, b"");
            int(&mut opset, 2, 18);
            bytes(&mut model, 8, &opset);
            for (k, v) in &self.metadata {
                let mut e = Vec::new();
                bytes(&mut e, 1, k.as_bytes());
                bytes(&mut e, 2, v.as_bytes());
                bytes(&mut model, 14, &e);
            }
            model
        }
    }
}

/// Models that are not ONNX, or break the contract in one way each: exit 3, the problem named,
/// nothing written. The contract-following hand-made model solves (positive control).
#[test]
fn bad_models_exit_3_and_a_minimal_contract_model_runs() {
    use onnx::{Model, BOOL, DOUBLE, INT64};
    let (dir, scen) = tiny("models");
    let sc = s(&scen).to_string();
    let write = |name: &str, body: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, body).unwrap();
        p
    };
    let good = write("good.onnx", &Model::contract().encode());
    let mut variants: Vec<(&str, Model, &str)> = Vec::new();
    let mut m = Model::contract();
    m.input("obs").0 = "observations".into();
    variants.push(("name", m, "does not follow the eph ONNX contract: missing input `obs`; unexpected input `observations`"));
    let mut m = Model::contract();
    m.input("obs").1 = DOUBLE;
    variants.push(("dtype", m, "input `obs` has element type"));
    let mut m = Model::contract();
    m.input("obs").2 = "N,6,9,8".into();
    variants.push(("shape", m, "input `obs` dimension 3 is 8, expected 9"));
    let mut m = Model::contract();
    m.input("self_pass").2 = "N,1".into();
    variants.push(("rank", m, "input `self_pass` has rank 2, expected 1"));
    let mut m = Model::contract();
    m.outputs.pop();
    m.nodes.pop();
    variants.push(("no-comm", m, "missing output `comm`"));
    let mut m = Model::contract();
    m.nodes[2] = onnx::node("Identity", &["pass_agent"], "comm");
    m.output("comm").1 = INT64;
    variants.push(("comm-type", m, "output `comm` has element type"));
    let mut m = Model::contract();
    m.input("hidden").2 = "N,H".into();
    m.output("hidden_out").2 = "N,H".into();
    variants.push(("hidden", m, "the hidden size is unknown"));
    let mut m = Model::contract();
    m.inputs.push(onnx::Io("extra".into(), BOOL, "N".into()));
    variants.push(("extra", m, "unexpected input `extra`"));

    let mut files: Vec<(PathBuf, &str)> = vec![
        (
            write("text.onnx", b"this is not a model\n"),
            "ONNX Runtime cannot load it: ",
        ),
        (
            write("empty.onnx", b""),
            "the file is empty, not an ONNX model",
        ),
        (
            write(
                "cut.onnx",
                &std::fs::read(repo("models/eph.onnx")).unwrap()[..4096],
            ),
            "ONNX Runtime cannot load it: ",
        ),
        (
            dir.join("missing.onnx"),
            "cannot read the file: No such file",
        ),
        (dir.clone(), "cannot read the file"),
    ];
    for (name, m, want) in &variants {
        files.push((write(&format!("{name}.onnx"), &m.encode()), want));
    }
    for (model, want) in &files {
        let err = solve_fails(
            &dir,
            &["--scen", &sc, "--max-steps", "4", "--model", s(model)],
            3,
        );
        assert!(
            err.starts_with(&format!("error: model {}: ", model.display())),
            "{err}"
        );
        assert!(
            err.contains(want),
            "{}\n got: {err}\nwant: {want}",
            model.display()
        );
        // The library reports the same as Error::Model.
        let e = Planner::load(model).unwrap_err();
        assert!(matches!(e, Error::Model { .. }), "{e:?}");
        assert!(e.to_string().contains(want), "{e}");
    }

    // Positive controls: the hand-made model follows the contract, with a fixed hidden size or
    // with `eph.hidden_size` metadata, and solves.
    let mut m = Model::contract();
    m.input("hidden").2 = "N,H".into();
    m.output("hidden_out").2 = "N,H".into();
    m.metadata.push(("eph.hidden_size".into(), "4".into()));
    let meta = write("meta.onnx", &m.encode());
    for model in [&good, &meta] {
        let planner = Planner::load(model).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(planner.model().hidden_size(), 4);
        let out = dir.join("good-out.json");
        let _ = std::fs::remove_file(&out);
        let o = bin(&[
            "--scen",
            &sc,
            "--max-steps",
            "8",
            "--model",
            s(model),
            "--out",
            s(&out),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(matches!(o.status.code(), Some(0 | 1)), "{err}");
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        assert_eq!(v["num_agents"], 2);
        assert_eq!(v["members"].as_array().unwrap().len(), 15);
    }
}

/// Builds a stand-in ONNX Runtime library with `rustc`: it exports `OrtGetApiBase` (reporting
/// `version`) when `version` is given, nothing useful otherwise.
fn fake_ort(dir: &Path, version: Option<&str>) -> PathBuf {
    let src = dir.join("fake_ort.rs");
    let body = match version {
        Some(v) => format!(
            r#"#[repr(C)]
pub struct OrtApiBase {{
    get_api: extern "C" fn(u32) -> *const u8,
    get_version_string: extern "C" fn() -> *const u8,
}}
extern "C" fn get_api(_version: u32) -> *const u8 {{ std::ptr::null() }}
extern "C" fn get_version_string() -> *const u8 {{ b"{v}\0".as_ptr() }}
static BASE: OrtApiBase = OrtApiBase {{ get_api, get_version_string }};
#[no_mangle]
pub extern "C" fn OrtGetApiBase() -> *const OrtApiBase {{ &BASE }}
"#
        ),
        None => "#[no_mangle]\npub extern \"C\" fn not_onnxruntime() -> u32 { 7 }\n".into(),
    };
    std::fs::write(&src, body).unwrap();
    let lib = dir.join(format!("libfake-ort-{}.so", version.unwrap_or("none")));
    let rustc = std::env::var_os("RUSTC").unwrap_or_else(|| "rustc".into());
    let o = Command::new(rustc)
        .args([
            "--edition",
            "2021",
            "--crate-type",
            "cdylib",
            "-C",
            "opt-level=0",
            "-o",
        ])
        .arg(&lib)
        .arg(&src)
        .output()
        .expect("run rustc");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    lib
}

/// A missing, broken or too old ONNX Runtime library: exit 3 with the library named, nothing
/// written. (ONNX Runtime is loaded once per process, so each case is its own subprocess.)
#[test]
fn bad_onnx_runtime_library_exits_3() {
    let (dir, scen) = tiny("ort");
    let sc = s(&scen).to_string();
    let text = dir.join("libonnxruntime.so");
    std::fs::write(&text, "not a library\n").unwrap();
    let named_old = dir.join("libonnxruntime.so.1.20.0");
    std::fs::write(&named_old, "not a library either\n").unwrap();
    let old = fake_ort(&dir, Some("1.20.0"));
    let other = fake_ort(&dir, None);
    let missing = dir.join("nowhere/libonnxruntime.so.1.31.1");
    let cases: Vec<(&Path, String)> = vec![
        (
            &missing,
            format!(
                "$ORT_DYLIB_PATH is {}, which is not a file",
                missing.display()
            ),
        ),
        (
            &dir,
            format!("$ORT_DYLIB_PATH is {}, which is not a file", dir.display()),
        ),
        (
            &text,
            format!("cannot load {}: failed to load from", text.display()),
        ),
        (
            &named_old,
            format!(
                "{} is ONNX Runtime 1.20.0, but eph needs 1.31 or newer",
                named_old.display()
            ),
        ),
        (
            &old,
            "expected version >= '1.31.x', but got '1.20.0'".into(),
        ),
        (&other, "does not export `OrtGetApiBase`".into()),
    ];
    for (lib, want) in &cases {
        let err = solve_fails_env(
            &dir,
            &["--scen", &sc, "--max-steps", "4"],
            &[("ORT_DYLIB_PATH", lib)],
            3,
        );
        assert!(err.starts_with("error: ONNX Runtime: "), "{err}");
        assert!(
            err.contains(want),
            "{}\n got: {err}\nwant: {want}",
            lib.display()
        );
        assert!(err.contains("fix: install it with"), "{err}");
    }
}

/// The same input gives byte-identical solution, trace and plan files for --threads 1, 2 and 4
/// and across repeated runs (members share nothing; ONNX Runtime runs one intra-op thread).
#[test]
fn solve_output_is_byte_identical_across_thread_counts_and_runs() {
    let scen = repo("maps/random-40-demo.scen");
    let shipped = shipped_models().len();
    let mut first: Option<Vec<Vec<u8>>> = None;
    for (run, threads) in ["1", "2", "4", "4", "1"].iter().enumerate() {
        let dir = tmp(&format!("determinism-{run}"));
        let files = [
            dir.join("out.json"),
            dir.join("trace.json"),
            dir.join("plan.txt"),
        ];
        let o = bin(&[
            "--scen",
            s(&scen),
            "--agents",
            "12",
            "--max-steps",
            "40",
            "--threads",
            threads,
            "--out",
            s(&files[0]),
            "--trace",
            s(&files[1]),
            "--plan",
            s(&files[2]),
        ]);
        assert!(
            matches!(o.status.code(), Some(0 | 1)),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let bytes: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).unwrap()).collect();
        match &first {
            None => {
                let v: serde_json::Value = serde_json::from_slice(&bytes[0]).unwrap();
                // eph-random on each model of the shipped list.
                assert_eq!(v["members"].as_array().unwrap().len(), shipped * 22);
                assert_eq!(v["models"].as_array().unwrap().len(), shipped);
                first = Some(bytes);
            }
            Some(want) => {
                for (k, (a, b)) in want.iter().zip(&bytes).enumerate() {
                    assert!(
                        a == b,
                        "run {run} (--threads {threads}): {} differs",
                        files[k].display()
                    );
                }
            }
        }
    }
    // The library, one planner reused (pooled sessions, per-goal fields shared by a re-plan),
    // gives the same bytes as the command line.
    let want = &first.unwrap()[0];
    // The CLI's default is the shipped model list.
    // (Relative, as the CLI finds it: cargo runs tests in the package root.)
    let models = eph::network::set::model_files(&[Path::new("models/eph.models")]).unwrap();
    assert!(
        models.len() > 1,
        "models/eph.models lists several priorities"
    );
    let planner = Planner::load_all(&models).unwrap();
    let problem = Problem::load(&Source::Scen {
        path: scen,
        agents: Some(12),
        map: None,
    })
    .unwrap();
    let moved = problem
        .with_starts(problem.instance().starts.clone())
        .unwrap();
    for (p, threads) in [(&problem, 3), (&moved, 1), (&problem, 2)] {
        let o = planner
            .solve(
                p,
                &SolveOptions::for_problem(p).max_steps(40).threads(threads),
            )
            .unwrap();
        let got = serde_json::to_string(&o.solution).unwrap();
        assert!(
            got.as_bytes() == &want[..],
            "library solve (threads {threads}) differs from the CLI's"
        );
    }
}

/// Writes `c.map` (width 5, the given rows) and `c.scen` into `dir`: agent 0 goes from (0, 0) to
/// (0, 4) and agent 1 starts on its goal (0, 2), in between. Returns the scen's path.
fn walled_in_case(dir: &Path, rows: &[&str]) -> PathBuf {
    let h = rows.len();
    let map = format!(
        "type octile\nheight {h}\nwidth 5\nmap\n{}\n",
        rows.join("\n")
    );
    std::fs::write(dir.join("c.map"), map).unwrap();
    let scen = dir.join("c.scen");
    let line =
        |sx: u32, gx: u32| format!("0\tc.map\t5\t{h}\t{sx}\t0\t{gx}\t0\t{}\n", gx.abs_diff(sx));
    std::fs::write(&scen, format!("version 1\n{}{}", line(0, 4), line(2, 2))).unwrap();
    scen
}

/// A failed solve says why: exit 1, and the closest member's agents off goal, each with its
/// distance and whether agents parked on their goals wall it in, in the JSON and on stderr. On a
/// 1×5 corridor agent 1 starts on its goal between agent 0 and agent 0's goal; the check is
/// recomputed here from the plan, whatever the model does in its one step.
#[test]
fn a_failed_solve_reports_the_agents_left_and_which_are_walled_in() {
    let dir = tmp("diagnosis");
    let scen = walled_in_case(&dir, &["....."]);
    let out = dir.join("out.json");
    let model = repo("models/eph.onnx");
    // One member, one step: the solve fails whatever the model does.
    let one_step = ["--model", s(&model), "--member", "1", "--max-steps", "1"];
    let o = bin(&[&["--scen", s(&scen)][..], &one_step, &["--out", s(&out)]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(v["success"], false);
    let d = &v["diagnosis"];
    assert_eq!(d["member"], 1);
    let end = |a: usize| {
        v["paths"][a].as_array().unwrap().last().unwrap()[1]
            .as_i64()
            .unwrap()
    };
    let (c0, c1) = (end(0), end(1));
    let left = d["left"].as_array().unwrap();
    assert_eq!(left.len(), 1 + usize::from(c1 != 2), "{d}");
    assert_eq!(left[0]["agent"], 0);
    assert_eq!(left[0]["distance"], 4 - c0);
    // Agent 1 on its goal (col 2) walls agent 0 in unless agent 0 is already past it.
    assert_eq!(left[0]["walled_in"], c1 == 2 && c0 < 2, "{d}");
    assert_eq!(d["arrived"], 2 - left.len());
    assert!(
        err.contains("diagnosis: closest member 1 (") && err.contains("agent 0 at row 0, col "),
        "{err}"
    );
    // The benchmark runner counts it: the same solve, so the same agents left.
    let bench = dir.join("bench.json");
    let window = ["bench", "--scen-glob", s(&scen), "--agents", "2"];
    let o = bin(&[&window[..], &one_step, &["--out", s(&bench)]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b: serde_json::Value = serde_json::from_slice(&std::fs::read(&bench).unwrap()).unwrap();
    let st = &b["settings"][0];
    let walled = left.iter().filter(|a| a["walled_in"] == true).count();
    assert_eq!(st["results"][0]["left"], left.len());
    assert_eq!(st["results"][0]["walled_in"], walled);
    assert_eq!(st["failures_walled_in"], usize::from(walled > 0));
}

/// `--finish`: where every member fails, LaCAM completes the plan from where they stalled. A 2×5
/// room whose one side cell lies under agent 1's goal, so agent 1, parked there, walls agent 0
/// in. Whether the member gets past it in 4 steps is up to the model; either way the solve with
/// `--finish` succeeds in the 4 steps of the lower bound, and it is "finished" exactly when the
/// member failed (LaCAM then plans all 4 steps: nothing better than the start state came after).
#[test]
fn finish_completes_the_plan_where_every_member_failed() {
    let dir = tmp("finish");
    let scen = walled_in_case(&dir, &[".....", "@@.@@"]);
    let model = repo("models/eph.onnx");
    let one = ["--model", s(&model), "--member", "0", "--max-steps", "4"];
    let json = |p: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
    };
    let plain = dir.join("plain.json");
    let o = bin(&[&["--scen", s(&scen)][..], &one, &["--out", s(&plain)]].concat());
    let p = json(&plain);
    let failed = p["success"] == false;
    assert_eq!(o.status.code(), Some(i32::from(failed)));
    assert_eq!(p["finish"], serde_json::Value::Null);

    let out = dir.join("out.json");
    let o = bin(&[
        &["--scen", s(&scen)][..],
        &one,
        &["--finish", "--out", s(&out)],
    ]
    .concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    let v = json(&out);
    assert_eq!(
        (v["success"].clone(), v["makespan"].clone()),
        (true.into(), 4.into())
    );
    assert_eq!(v["status"], if failed { "finished" } else { "success" });
    assert_eq!(
        v["members"], p["members"],
        "the members' own runs are unchanged"
    );
    if failed {
        let f = &v["finish"];
        assert_eq!(
            (
                f["member"].clone(),
                f["handover"].clone(),
                f["planned"].clone()
            ),
            (0.into(), 0.into(), 4.into())
        );
        assert_eq!(v["diagnosis"], p["diagnosis"]);
        assert!(err.contains("finished by LaCAM in 4 steps"), "{err}");
        let ends: Vec<&serde_json::Value> = (0..2)
            .map(|a| v["paths"][a].as_array().unwrap().last().unwrap())
            .collect();
        assert_eq!(
            ends,
            [&serde_json::json!([0, 4]), &serde_json::json!([0, 2])]
        );
    } else {
        assert_eq!(v["finish"], serde_json::Value::Null);
    }
    // The benchmark runner counts finished instances as successes, and says which they are.
    let bench = dir.join("bench.json");
    let window = [
        "bench",
        "--scen-glob",
        s(&scen),
        "--agents",
        "2",
        "--finish",
    ];
    let o = bin(&[&window[..], &one, &["--out", s(&bench)]].concat());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b = json(&bench);
    let st = &b["settings"][0];
    assert_eq!(b["finish"], true);
    assert_eq!(
        (
            st["success_rate"].as_f64(),
            st["mean_episode_length"].as_f64()
        ),
        (Some(1.0), Some(4.0))
    );
    assert_eq!(st["finished"], usize::from(failed));
    assert_eq!(st["results"][0]["finish"].is_object(), failed);
    assert_eq!(
        text.contains("1 finished by LaCAM after every member failed"),
        failed,
        "{text}"
    );
}

/// An ensemble over several models is the union of their single-model ensembles: model by model
/// the same runs, then the reference's selection over all of them (first model first), and the
/// lockstep early stop changes none of it. Two genuinely different networks: the shipped one and
/// the random parity fixture.
#[test]
fn an_ensemble_over_several_models_is_the_union_of_their_ensembles() {
    use eph::ensemble::select;
    let a = repo("models/eph.onnx");
    let b = repo("tests/fixtures/random-eph-seed0.onnx");
    let single = [Planner::load(&a).unwrap(), Planner::load(&b).unwrap()];
    let both = Planner::load_all(&[&a, &b]).unwrap();
    let flipped = Planner::load_all(&[&b, &a]).unwrap();
    let ort_both = Planner::load_all(&[&a, &b])
        .unwrap()
        .with_backend(eph::ensemble::Backend::Ort)
        .unwrap();
    assert_eq!(both.models().len(), 2);
    for (scen, agents) in [
        ("maps/random-40-demo.scen", 24),
        ("maps/warehouse-demo.scen", 16),
    ] {
        let problem = Problem::load(&Source::Scen {
            path: repo(scen),
            agents: Some(agents),
            map: None,
        })
        .unwrap();
        let full = SolveOptions::for_problem(&problem)
            .max_steps(96)
            .full_ensemble(true);
        let m = full.members.len();
        let alone: Vec<_> = single
            .iter()
            .map(|p| p.solve(&problem, &full).unwrap())
            .collect();
        let union = both.solve(&problem, &full).unwrap();
        assert_eq!(union.runs.len(), 2 * m);
        assert_eq!(union.models, [vec![0; m], vec![1; m]].concat());
        for (k, run) in union.runs.iter().enumerate() {
            let want = &alone[k / m].runs[k % m];
            assert_eq!(
                (run.success, run.steps, &run.trajectory),
                (want.success, want.steps, &want.trajectory),
                "{scen}: member {k}"
            );
        }
        let all: Vec<_> = alone.iter().flat_map(|o| o.runs.clone()).collect();
        let chosen = select(&all);
        assert_eq!(union.solution.selected_member, chosen, "{scen}");
        assert_eq!(union.solution.makespan, all[chosen].steps, "{scen}");
        let best = alone
            .iter()
            .filter(|o| o.solution.success)
            .map(|o| o.solution.makespan)
            .min();
        assert_eq!(union.solution.success, best.is_some(), "{scen}");
        if let Some(best) = best {
            assert_eq!(union.solution.makespan, best, "{scen}");
        }
        let json = serde_json::to_value(&union.solution).unwrap();
        assert_eq!(json["models"].as_array().unwrap().len(), 2);
        assert_eq!(json["members"][m]["model"], 1);
        // Early stop: the same selection and plan.
        let fast = both
            .solve(&problem, &full.clone().full_ensemble(false))
            .unwrap();
        assert_eq!(fast.solution.selected_member, chosen, "{scen}");
        assert_eq!(fast.solution.paths, union.solution.paths, "{scen}");
        // Early stop per model: the same union result, and each model's own selection, which
        // the full ensemble knows as well.
        let per = both
            .solve(&problem, &full.clone().full_ensemble(false).per_model(true))
            .unwrap();
        assert_eq!(per.solution.selected_member, chosen, "{scen}");
        assert_eq!(per.solution.paths, union.solution.paths, "{scen}");
        for (k, a) in alone.iter().enumerate() {
            let want = a
                .solution
                .success
                .then(|| (a.solution.makespan, &a.runs[a.selected_run].trajectory));
            for o in [&per, &union] {
                let got = o
                    .model_selection(k)
                    .map(|r| (o.runs[r].steps, &o.runs[r].trajectory));
                assert_eq!(got, want, "{scen}: model {k}");
            }
        }
        assert!(
            per.runs.iter().map(|r| r.steps).sum::<usize>()
                <= union.runs.iter().map(|r| r.steps).sum::<usize>(),
            "{scen}: per-model early stop runs no more than the full ensemble"
        );
        // The order of the models only decides ties.
        let other = flipped.solve(&problem, &full).unwrap();
        assert_eq!(other.solution.makespan, union.solution.makespan, "{scen}");
        assert_eq!(other.solution.success, union.solution.success, "{scen}");
        // A member of the second model alone, by its index over both; ONNX Runtime agrees.
        let one = both
            .solve(&problem, &full.clone().only_member(m + 1))
            .unwrap();
        assert_eq!(one.models, vec![1]);
        assert_eq!(one.runs[0].trajectory, alone[1].runs[1].trajectory);
        let ort = ort_both
            .solve(&problem, &full.clone().only_member(m + 1))
            .unwrap();
        assert_eq!(ort.runs[0].trajectory, one.runs[0].trajectory, "{scen}");
    }
}

/// The shipped list's models of one network differ only in the state-value head, so the native
/// engine runs them on one shared network (one cache, one set of weights), one per network. That
/// is exact: every member of the list gives, step by step, the Q-values (every bit),
/// communication and moves of its model alone.
#[test]
fn models_that_share_a_trunk_give_the_runs_of_each_model_alone() {
    use eph::record::{StepObserver, StepRecord};
    /// Per step: the bits of every Q-value, and the communication pairs.
    type Step = (Vec<u32>, Vec<(u32, u32)>);
    #[derive(Default)]
    struct Bits(Vec<Step>);
    impl StepObserver for Bits {
        fn on_step(&mut self, s: &StepRecord<'_>) {
            let q = s.q_values.iter().flatten().map(|v| v.to_bits()).collect();
            self.0.push((q, s.comm_pairs.to_vec()));
        }
    }
    let bits = |run: &eph::ensemble::MemberRun| {
        let mut b = Bits::default();
        run.log.as_ref().expect("logged").replay(&mut b);
        b.0
    };
    let files = shipped_models();
    let nets: Vec<_> = files
        .iter()
        .map(|f| {
            let bytes = std::fs::read(f).unwrap();
            eph::network::native::NativeNet::from_onnx(&bytes).unwrap()
        })
        .collect();
    // Three trained networks (the pocket stage after its first and its last training, the dense
    // stage after its last round), each exported with its own priorities: three trunks, each
    // shared by its own files, so one solve of the list runs three shared networks side by side.
    let refs: Vec<_> = nets.iter().collect();
    assert!(eph::network::native::NativeNet::share_trunk(&refs).is_none());
    let mut groups: Vec<Vec<&eph::network::native::NativeNet>> = Vec::new();
    for n in &refs {
        match groups.iter_mut().find(|g| g[0].same_trunk(n)) {
            Some(g) => g.push(n),
            None => groups.push(vec![n]),
        }
    }
    assert_eq!(groups.len(), 3, "models/eph.models lists three networks");
    for group in &groups {
        let shared = eph::network::native::NativeNet::share_trunk(group).expect("one trunk");
        assert_eq!(shared.state_heads(), group.len());
    }
    let fixture = std::fs::read(repo("tests/fixtures/random-eph-seed0.onnx")).unwrap();
    let other = eph::network::native::NativeNet::from_onnx(&fixture).unwrap();
    assert!(eph::network::native::NativeNet::share_trunk(&[&nets[0], &other]).is_none());

    let list = Planner::load_all(&files).unwrap();
    let alone: Vec<_> = files.iter().map(|f| Planner::load(f).unwrap()).collect();
    let problem = Problem::load(&Source::Scen {
        path: repo("maps/warehouse-demo.scen"),
        agents: Some(24),
        map: None,
    })
    .unwrap();
    let opts = SolveOptions::for_problem(&problem)
        .max_steps(48)
        .full_ensemble(true)
        .log_steps(true);
    let m = opts.members.len();
    let union = list.solve(&problem, &opts).unwrap();
    assert_eq!(union.runs.len(), files.len() * m);
    let mut distinct = std::collections::HashSet::new();
    for (k, planner) in alone.iter().enumerate() {
        let one = planner.solve(&problem, &opts).unwrap();
        for (i, want) in one.runs.iter().enumerate() {
            let got = &union.runs[k * m + i];
            assert_eq!(
                (got.success, got.steps, got.num_comm, &got.trajectory),
                (want.success, want.steps, want.num_comm, &want.trajectory),
                "model {k}, member {i}"
            );
            let want_bits = bits(want);
            assert!(bits(got) == want_bits, "model {k}, member {i}: Q or comm");
            distinct.insert(want_bits);
        }
    }
    // The heads are really different: the models' members do not all compute the same.
    assert!(distinct.len() > m, "the priorities gave the same runs");
}

/// A fleet manager shares one planner between threads, and moves problems between them.
#[test]
fn planner_and_problem_are_send_and_sync() {
    fn shareable<T: Send + Sync>() {}
    shareable::<Planner>();
    shareable::<Problem>();
    shareable::<Error>();
}

/// Models that follow the contract but misbehave at run time: NaN or infinite Q-values still give
/// a valid plan (exit 0 or 1, validated), outputs of the wrong size are a model error (exit 3).
#[test]
fn misbehaving_models_never_give_invalid_plans() {
    use onnx::{node, Model};
    let dir = tmp("misbehaving");
    let scen = repo("maps/random-40-demo.scen");
    let sc = s(&scen).to_string();
    let write = |name: &str, m: &Model| {
        let p = dir.join(name);
        std::fs::write(&p, m.encode()).unwrap();
        p
    };
    // q = last_act / last_act: NaN everywhere at step 0, then NaN off the last action.
    let mut nan = Model::contract();
    nan.nodes[0] = node("Div", &["last_act", "last_act"], "q");
    // q = 1 / last_act: +inf off the last action, 1 on it.
    let mut inf = Model::contract();
    inf.nodes[0] = node("Reciprocal", &["last_act"], "q");
    for (name, m) in [("nan.onnx", &nan), ("inf.onnx", &inf)] {
        let model = write(name, m);
        let out = dir.join(format!("{name}.json"));
        let o = bin(&[
            "--scen",
            &sc,
            "--agents",
            "24",
            "--max-steps",
            "24",
            "--model",
            s(&model),
            "--out",
            s(&out),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(matches!(o.status.code(), Some(0 | 1)), "{name}: {err}");
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        assert_eq!(v["members"].as_array().unwrap().len(), 22, "{name}");
    }
    // q = concat(last_act, last_act): 2N rows for N agents.
    let mut wide = Model::contract();
    wide.nodes[0] = node("Concat", &["last_act", "last_act"], "q");
    wide.nodes[0].ints.push(("axis", 0));
    let model = write("wide.onnx", &wide);
    let err = solve_fails(
        &dir,
        &["--scen", &sc, "--agents", "3", "--model", s(&model)],
        3,
    );
    assert!(
        err.contains("output sizes q=30, hidden_out=12, comm="),
        "{err}"
    );
    assert!(err.contains("do not match N=3"), "{err}");
}

fn le_u32(b: &[u8]) -> Vec<u32> {
    b.chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// `eph-solve collect`: reproducible, self-consistent imitation data whose labels are legal
/// moves and whose expert-driven episodes reach every goal.
#[test]
fn collect_writes_consistent_reproducible_labelled_data() {
    let model = repo("tests/fixtures/random-eph-seed0.onnx");
    let (a, b) = (tmp("collect-a"), tmp("collect-b"));
    let args = |out: &Path| {
        vec![
            "collect".to_string(),
            "--model".into(),
            s(&model).into(),
            "--out".into(),
            s(out).into(),
            "--episodes".into(),
            "6".into(),
            "--first".into(),
            "40".into(),
            "--expert-share".into(),
            "0.5".into(),
            "--max-agents".into(),
            "12".into(),
            "--threads".into(),
            "2".into(),
        ]
    };
    let meta_a = ok_json(&args(&a).iter().map(String::as_str).collect::<Vec<_>>());
    ok_json(&args(&b).iter().map(String::as_str).collect::<Vec<_>>());
    for f in [
        "obs.u8",
        "hidden.f32",
        "label.u8",
        "teams.i64",
        "edges.u32",
        "episodes.jsonl",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between two identical runs"
        );
    }
    let n = meta_a["samples"].as_u64().unwrap() as usize;
    let h = meta_a["hidden"].as_u64().unwrap() as usize;
    let read = |f: &str| std::fs::read(a.join(f)).unwrap();
    assert_eq!(read("obs.u8").len(), n * 6 * 81);
    assert_eq!(read("hidden.f32").len(), n * h * 4);
    assert_eq!(read("q.f32").len(), n * 5 * 4);
    let labels = read("label.u8");
    let pos: Vec<i32> = le_u32(&read("pos.i32"))
        .into_iter()
        .map(|x| x as i32)
        .collect();
    let obs = read("obs.u8");
    let teams: Vec<i64> = read("teams.i64")
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(teams.len() / 4, meta_a["teams"].as_u64().unwrap() as usize);
    let (mut next_sample, mut next_edge) = (0i64, 0i64);
    for t in teams.chunks_exact(4) {
        assert_eq!(
            (t[0], t[2]),
            (next_sample, next_edge),
            "teams are contiguous"
        );
        next_sample += t[1];
        next_edge += t[3];
    }
    assert_eq!(next_sample as usize, n);
    let edges = le_u32(&read("edges.u32"));
    assert_eq!(edges.len() / 2, next_edge as usize);
    // Every edge joins two agents of its team within the 9x9 view.
    for t in teams.chunks_exact(4) {
        for e in edges[2 * t[2] as usize..2 * (t[2] + t[3]) as usize].chunks_exact(2) {
            let (i, j) = (t[0] as usize + e[0] as usize, t[0] as usize + e[1] as usize);
            assert!(e[0] < t[1] as u32 && e[1] < t[1] as u32 && i != j);
            assert!(
                (pos[2 * i] - pos[2 * j]).abs() <= 4
                    && (pos[2 * i + 1] - pos[2 * j + 1]).abs() <= 4
            );
        }
    }
    // A labelled move never enters a visible obstacle (channel 1 of the agent's own view).
    let mut labelled = 0;
    for (k, &l) in labels.iter().enumerate() {
        if l == 255 {
            continue;
        }
        labelled += 1;
        let (dr, dc) = [(-1, 0), (1, 0), (0, -1), (0, 1), (0, 0)][l as usize];
        let cell = 81 + (4 + dr) as usize * 9 + (4 + dc) as usize;
        assert_eq!(
            obs[k * 486 + cell],
            0,
            "sample {k}: label {l} enters an obstacle"
        );
    }
    assert_eq!(labelled, meta_a["labelled"].as_u64().unwrap() as usize);
    let episodes: Vec<serde_json::Value> = std::fs::read_to_string(a.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(episodes.len(), 6);
    assert!(episodes.iter().any(|e| e["driver"] == "expert"));
    assert!(episodes.iter().any(|e| e["driver"] == "policy"));
    for e in episodes.iter().filter(|e| e["driver"] == "expert") {
        assert_eq!(e["solved"], true, "expert episode {e}");
    }
    let err = fails(&[
        "collect",
        "--model",
        s(&model),
        "--out",
        s(&a),
        "--episodes",
        "1",
        "--expert-share",
        "2",
    ]);
    assert!(err.contains("--expert-share"), "{err}");

    // Pocket teams with the fresh-tie expert: reproducible too, pockets present, and the expert
    // still reaches every goal.
    let (c, d) = (tmp("collect-c"), tmp("collect-d"));
    let pocket_args = |out: &Path| {
        let mut v = args(out);
        v.extend(["--pockets".into(), "1".into(), "--fresh-ties".into()]);
        v
    };
    ok_json(
        &pocket_args(&c)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    ok_json(
        &pocket_args(&d)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    for f in ["label.u8", "episodes.jsonl"] {
        assert_eq!(
            std::fs::read(c.join(f)).unwrap(),
            std::fs::read(d.join(f)).unwrap(),
            "{f} differs between two identical pocket runs"
        );
    }
    let episodes: Vec<serde_json::Value> = std::fs::read_to_string(c.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(
        episodes.iter().any(|e| e["pockets"].as_u64() > Some(0)),
        "no pocket team in {episodes:?}"
    );
    for e in episodes.iter().filter(|e| e["driver"] == "expert") {
        assert_eq!(e["solved"], true, "expert pocket episode {e}");
    }
    let err = fails(&[
        "collect",
        "--model",
        s(&model),
        "--out",
        s(&c),
        "--episodes",
        "1",
        "--pockets",
        "1.5",
    ]);
    assert!(err.contains("--pockets 1.5 is not in [0, 1]"), "{err}");
    // A zero that would write an empty or unlabelled dataset is refused, naming the flag.
    for (flag, rest) in [
        ("--episodes", vec!["--episodes", "0"]),
        ("--max-nodes", vec!["--episodes", "1", "--max-nodes", "0"]),
        ("--max-agents", vec!["--episodes", "1", "--max-agents", "0"]),
    ] {
        let mut args = vec!["collect", "--model", s(&model), "--out", s(&c)];
        args.extend(rest);
        let err = fails(&args);
        assert!(err.contains(&format!("{flag} must be at least 1")), "{err}");
    }
}

/// `bench --skip/--limit` runs a window of a setting: instances keep their names and results, so
/// pieces of a long evaluation merge into the whole (models/evaluate.py --piece); an empty window
/// is an error, not an empty table.
#[test]
fn bench_windows_keep_instance_names_and_results() {
    let dir = tmp("bench-window");
    let ts = shared().join("benchmarks/eph-testsets/den312d_4agents.json");
    let model = repo("models/eph.onnx");
    let run = |name: &str, window: &[&str]| -> Vec<(String, u64, u64)> {
        let out = dir.join(name);
        let mut args = vec![
            "bench",
            "--instances",
            s(&ts),
            "--model",
            s(&model),
            "--member",
            "0",
            "--threads",
            "1",
            "--out",
            s(&out),
        ];
        args.extend_from_slice(window);
        let o = bin(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        v["settings"][0]["results"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["name"].as_str().unwrap().to_string(),
                    r["episode_length"].as_u64().unwrap(),
                    r["sum_of_costs"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    let head = run("head.json", &["--limit", "3"]);
    let names: Vec<&str> = head.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "den312d_4agents#0",
            "den312d_4agents#1",
            "den312d_4agents#2"
        ]
    );
    let pieces = [
        run("a.json", &["--limit", "1"]),
        run("b.json", &["--skip", "1", "--limit", "2"]),
    ]
    .concat();
    assert_eq!(pieces, head);
    let tail = run("tail.json", &["--skip", "98", "--limit", "5"]);
    let names: Vec<&str> = tail.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(names, ["den312d_4agents#98", "den312d_4agents#99"]);
    for (window, want) in [
        (
            ["--skip", "100"],
            "den312d_4agents has 100 instances: none left after --skip 100",
        ),
        (["--limit", "0"], "none left after --skip 0 --limit 0"),
    ] {
        let out = bin(&[&["bench", "--instances", s(&ts)][..], &window].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(want) && !err.contains("panicked"), "{err}");
    }
}
