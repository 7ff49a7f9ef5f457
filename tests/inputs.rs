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
    assert!(
        err.contains("agent 0's goal (row 0, col 2) cannot be reached"),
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
