//! Rerun recordings, checked from outside Rust: `eph-solve --rerun` writes a file, the Rerun CLI
//! (`rerun rrd verify`) accepts it, Python's `rerun` package reads the agent positions back and
//! they match the solution's paths; a headless viewer screenshot is taken where the machine can
//! start the viewer (skipped with a message otherwise).
//!
//! The tooling is PyPI's `rerun-sdk==0.36.3` (the SDK version eph links): in `.rerun/` of this
//! repository (a venv, what `.ci/run` installs), else `rerun` and a `python3` that imports `rerun`
//! on PATH.

use std::path::PathBuf;
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("rerun-tests")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[cfg(feature = "rerun")]
mod with_rerun {
    use super::*;
    use std::path::Path;
    use std::process::{Output, Stdio};
    use std::time::{Duration, Instant};

    use serde_json::Value;

    const RERUN_VERSION: &str = "0.36.3";

    fn solve(args: &[&str]) -> Output {
        let out = Command::new(env!("CARGO_BIN_EXE_eph-solve"))
            .current_dir(repo())
            .args(args)
            .output()
            .expect("eph-solve runs");
        let code = out.status.code();
        assert!(
            matches!(code, Some(0) | Some(1)),
            "eph-solve {args:?} failed ({code:?}):\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }

    fn read_json(path: &Path) -> Value {
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    /// `rerun` and a Python that imports `rerun`, both of version 0.36.3.
    struct Tools {
        rerun: PathBuf,
        python: PathBuf,
    }

    fn tools() -> Tools {
        let local = repo().join(".rerun/bin");
        let candidates = [
            (local.join("rerun"), local.join("python")),
            (PathBuf::from("rerun"), PathBuf::from("python3")),
        ];
        for (rerun, python) in candidates {
            let version = Command::new(&rerun).arg("--version").output();
            let Ok(version) = version else { continue };
            let version = String::from_utf8_lossy(&version.stdout).to_string();
            let imports = Command::new(&python)
                .args(["-c", "import rerun, sys; print(rerun.__version__)"])
                .output()
                .is_ok_and(|o| o.status.success());
            if !imports {
                continue;
            }
            assert!(
                version.contains(RERUN_VERSION),
                "{} is `{}`, but eph records with Rerun {RERUN_VERSION}: install the matching \
                 viewer with `python3 -m venv .rerun && .rerun/bin/pip install rerun-sdk=={RERUN_VERSION}`",
                rerun.display(),
                version.trim()
            );
            return Tools { rerun, python };
        }
        panic!(
            "the Rerun tooling is not installed: run `python3 -m venv .rerun && .rerun/bin/pip \
             install rerun-sdk=={RERUN_VERSION}` in the repository (what .ci/run does), or put \
             `rerun` and a python3 that imports `rerun` on PATH"
        );
    }

    fn run_ok(cmd: &mut Command) -> String {
        let out = cmd.output().expect("tool runs");
        assert!(
            out.status.success(),
            "{cmd:?} failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    }

    /// Reads every temporal `Points2D:positions` row of `*/agents`, the `at_goal` scalars, and the
    /// entity paths of the recording.
    const READ_BACK: &str = r#"
import json, sys
from rerun.experimental import RrdReader

entities, static, agents, at_goal = set(), set(), {}, {}
for chunk in RrdReader(sys.argv[1]).stream().to_chunks():
    path = str(chunk.entity_path)
    entities.add(path)
    if chunk.is_static:
        static.add(path)
        continue
    batch = chunk.to_record_batch()
    names = batch.schema.names
    if "step" not in names:
        continue
    steps = batch.column("step").to_pylist()
    if path.endswith("/agents") and "Points2D:positions" in names:
        for t, p in zip(steps, batch.column("Points2D:positions").to_pylist()):
            if p is not None:
                agents.setdefault(path, {})[t] = p
    if path.endswith("/stats/at_goal") and "Scalars:scalars" in names:
        for t, v in zip(steps, batch.column("Scalars:scalars").to_pylist()):
            if v is not None:
                at_goal.setdefault(path, {})[t] = v[0]
json.dump({"entities": sorted(entities), "static": sorted(static), "agents": agents,
           "at_goal": at_goal}, sys.stdout)
"#;

    struct ReadBack {
        entities: Vec<String>,
        statics: Vec<String>,
        /// entity → step → positions `[x, y]`.
        agents: serde_json::Map<String, Value>,
        at_goal: serde_json::Map<String, Value>,
    }

    fn read_back(tools: &Tools, rrd: &Path) -> ReadBack {
        let script = rrd.with_extension("py");
        std::fs::write(&script, READ_BACK).unwrap();
        let out = run_ok(Command::new(&tools.python).arg(&script).arg(rrd));
        let v: Value = serde_json::from_str(&out).expect("read-back prints JSON");
        let strings = |k: &str| -> Vec<String> {
            v[k].as_array()
                .unwrap()
                .iter()
                .map(|s| s.as_str().unwrap().to_string())
                .collect()
        };
        ReadBack {
            entities: strings("entities"),
            statics: strings("static"),
            agents: v["agents"].as_object().unwrap().clone(),
            at_goal: v["at_goal"].as_object().unwrap().clone(),
        }
    }

    fn verify(tools: &Tools, rrd: &Path) {
        let out = Command::new(&tools.rerun)
            .args(["rrd", "verify"])
            .arg(rrd)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "rerun rrd verify {} failed:\n{}{}",
            rrd.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// The member entity whose path starts with `members/<k>_`.
    fn member_entity(r: &ReadBack, k: u64) -> String {
        let prefix = format!("/members/{k:02}_");
        let found: Vec<&String> = r.agents.keys().filter(|e| e.starts_with(&prefix)).collect();
        assert_eq!(
            found.len(),
            1,
            "one agents entity for member {k}: {found:?}"
        );
        found[0].trim_end_matches("/agents").to_string()
    }

    /// Positions of one agents entity at step t, as `[row, col]`.
    fn cells_at(r: &ReadBack, entity: &str, t: usize) -> Vec<[i64; 2]> {
        let rows = r.agents[&format!("{entity}/agents")]
            .get(t.to_string())
            .unwrap_or_else(|| panic!("{entity}/agents has no row at step {t}"));
        rows.as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let x = p[0].as_f64().unwrap();
                let y = p[1].as_f64().unwrap();
                [(y - 0.5).round() as i64, (x - 0.5).round() as i64]
            })
            .collect()
    }

    fn path_cells(sol: &Value, t: usize) -> Vec<[i64; 2]> {
        sol["paths"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let q = &p[t];
                [q[0].as_i64().unwrap(), q[1].as_i64().unwrap()]
            })
            .collect()
    }

    #[test]
    fn recording_verifies_and_reads_back_the_solution_paths() {
        let tools = tools();
        let dir = scratch("best");
        let rrd = dir.join("warehouse.rrd");
        let sol = dir.join("solution.json");
        let plain = dir.join("plain.json");
        let common = [
            "--scen",
            "maps/warehouse-demo.scen",
            "--agents",
            "24",
            "--max-steps",
            "64",
        ];
        let mut args: Vec<&str> = common.to_vec();
        let (sol_s, rrd_s, plain_s) = (
            sol.to_str().unwrap(),
            rrd.to_str().unwrap(),
            plain.to_str().unwrap(),
        );
        args.extend(["--out", sol_s, "--rerun", rrd_s]);
        let out = solve(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("rerun: recorded 1 member(s)"), "{stderr}");

        // Recording changes nothing: the same solve without it gives the same solution.
        let mut args: Vec<&str> = common.to_vec();
        args.extend(["--out", plain_s]);
        solve(&args);
        assert_eq!(read_json(&sol), read_json(&plain));

        verify(&tools, &rrd);
        let r = read_back(&tools, &rrd);
        let sol = read_json(&sol);
        let selected = sol["selected_member"].as_u64().unwrap();
        let makespan = sol["makespan"].as_u64().unwrap() as usize;
        let entity = member_entity(&r, selected);
        for e in ["/map", "/goals", "/summary", "/members"] {
            assert!(
                r.statics.iter().any(|s| s == e),
                "static {e} missing: {:?}",
                r.statics
            );
        }
        for leaf in [
            "plan",
            "trail",
            "comm",
            "reasons",
            "moves",
            "stats/conflicts",
            "events",
        ] {
            let e = format!("{entity}/{leaf}");
            assert!(r.entities.contains(&e), "{e} missing: {:?}", r.entities);
        }
        let steps: Vec<usize> = r.agents[&format!("{entity}/agents")]
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.parse().unwrap())
            .collect();
        assert_eq!(
            steps.len(),
            makespan + 1,
            "one agents row per step 0..={makespan}"
        );
        assert_eq!(steps.iter().max(), Some(&makespan));
        for t in [0, 1, makespan / 2, makespan - 1, makespan] {
            assert_eq!(
                cells_at(&r, &entity, t),
                path_cells(&sol, t),
                "positions at step {t} differ from the solution's paths"
            );
        }
        let arrived = sol["members"][selected as usize]["arrived"]
            .as_f64()
            .unwrap();
        let last_at_goal = r.at_goal[&format!("{entity}/stats/at_goal")][makespan.to_string()]
            .as_f64()
            .unwrap();
        assert_eq!(last_at_goal, arrived);

        screenshot(&tools, &rrd, &dir);
    }

    #[test]
    fn every_member_is_recorded_under_its_own_path() {
        let tools = tools();
        let dir = scratch("all");
        let rrd = dir.join("all.rrd");
        let sol = dir.join("solution.json");
        solve(&[
            "--scen",
            "maps/warehouse-demo.scen",
            "--agents",
            "8",
            "--max-steps",
            "24",
            "--out",
            sol.to_str().unwrap(),
            "--rerun",
            rrd.to_str().unwrap(),
            "--rerun-members",
            "all",
        ]);
        verify(&tools, &rrd);
        let r = read_back(&tools, &rrd);
        let sol = read_json(&sol);
        let members = sol["members"].as_array().unwrap();
        assert_eq!(r.agents.len(), members.len(), "{:?}", r.agents.keys());
        for m in members {
            let k = m["index"].as_u64().unwrap();
            let entity = member_entity(&r, k);
            let last = r.agents[&format!("{entity}/agents")]
                .as_object()
                .unwrap()
                .keys()
                .map(|s| s.parse::<u64>().unwrap())
                .max()
                .unwrap();
            let stopped = m["stopped"]["step"].as_u64();
            assert_eq!(
                last,
                stopped.unwrap_or(m["episode_length"].as_u64().unwrap()),
                "member {k}"
            );
        }
        let entity = member_entity(&r, sol["selected_member"].as_u64().unwrap());
        let makespan = sol["makespan"].as_u64().unwrap() as usize;
        assert_eq!(cells_at(&r, &entity, makespan), path_cells(&sol, makespan));
    }

    /// What recording costs, on the 64-agent warehouse test set (instance 0, 128-step cap): a
    /// plain solve against a solve that keeps step logs plus the recording made from them,
    /// alternated. Run it on a quiet machine.
    #[test]
    #[ignore = "measurement; run: cargo test --test rerun -- --ignored --nocapture"]
    fn recording_overhead_on_a_64_agent_warehouse() {
        use eph::instance::Source;
        use eph::planner::{Planner, Problem, SolveOptions};
        use eph::record::rerun::{record_solve, Members, Sink};

        let shared = std::env::var_os("EPH_SHARED")
            .map(PathBuf::from)
            .unwrap_or_else(|| repo().join("../shared"));
        let problem = Problem::load(&Source::TestSet {
            path: shared.join("benchmarks/eph-testsets/warehouse_64agents.json"),
            index: 0,
        })
        .expect("the shared warehouse test set ($EPH_SHARED or ../shared)");
        let planner = Planner::load(repo().join("models/eph.onnx")).unwrap();
        // Capped at 128 steps so that a run takes seconds even with weights that never finish.
        let plain = SolveOptions::for_problem(&problem).max_steps(128);
        let logged = plain.clone().log_steps(true);
        let dir = scratch("overhead");
        let rrd = dir.join("warehouse64.rrd");
        // Alternate plain and recorded solves so that machine noise hits both alike.
        let (mut base, mut total) = (Vec::new(), Vec::new());
        for round in 0..5 {
            let t = Instant::now();
            let outcome = planner.solve(&problem, &plain).unwrap();
            let solve = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let with_log = planner.solve(&problem, &logged).unwrap();
            let solve_logged = t.elapsed().as_secs_f64();
            assert_eq!(
                with_log.solution.positions(),
                outcome.solution.positions(),
                "logging changed the solve"
            );
            let report = record_solve(
                &planner,
                &problem,
                &with_log,
                &[Sink::File(rrd.clone())],
                Members::Best,
            )
            .unwrap();
            let recorded = report.elapsed.as_secs_f64();
            let steps = report.members[0].steps;
            let logging = report.members[0].logging.as_secs_f64();
            base.push(solve);
            total.push(solve_logged + recorded);
            eprintln!(
                "round {round}: solve {solve:.3}s ({} members, {} steps); solve with step logs \
                 {solve_logged:.3}s; recording from the logs {recorded:.3}s (logging in the \
                 callbacks {logging:.3}s = {:.0} us/step); overhead {:+.1}% of the solve; file \
                 {:.2} MB",
                outcome.members.len(),
                steps,
                logging * 1e6 / steps.max(1) as f64,
                100.0 * (solve_logged + recorded - solve) / solve,
                report.files[0].1 as f64 / 1e6,
            );
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (b, t) = (median(&mut base), median(&mut total));
        eprintln!(
            "median: solve {b:.3}s, solve + recording {t:.3}s: overhead {:+.1}%",
            100.0 * (t - b) / b
        );
    }

    /// A real viewer renders the recording headless (software Vulkan); skips, with the reason,
    /// where the viewer cannot start.
    fn screenshot(tools: &Tools, rrd: &Path, dir: &Path) {
        let png = dir.join("screenshot.png");
        let log_path = dir.join("viewer.log");
        let log_file = std::fs::File::create(&log_path).unwrap();
        let child = Command::new(&tools.rerun)
            .args(["--headless", "--port", "auto", "--window-size", "1380x880"])
            .arg("--screenshot-to")
            .arg(&png)
            .arg(rrd)
            .stdout(Stdio::null())
            .stderr(log_file)
            .spawn();
        let mut child = match child {
            Ok(c) => c,
            Err(e) => {
                eprintln!("skipping the screenshot check: cannot start the viewer: {e}");
                return;
            }
        };
        let started = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break Some(s);
            }
            if started.elapsed() > Duration::from_secs(180) {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(200));
        };
        let log = std::fs::read_to_string(&log_path).unwrap_or_default();
        let tail: String = log
            .lines()
            .filter(|l| l.contains("panicked") || l.contains("ERROR") || l.contains("rror"))
            .take(4)
            .collect::<Vec<_>>()
            .join(" | ");
        match status {
            Some(s) if s.success() && png.is_file() => {}
            Some(s) => {
                eprintln!(
                    "skipping the screenshot check: the viewer could not render ({s}): {tail}"
                );
                return;
            }
            None => {
                eprintln!(
                    "skipping the screenshot check: the viewer did not finish in 180 s: {tail}"
                );
                return;
            }
        }
        // The map's light free cells and many distinct agent colours must be on screen.
        let stats = run_ok(Command::new(&tools.python).arg("-c").arg(
            "import sys, json\nfrom PIL import Image\nim = Image.open(sys.argv[1]).convert('RGB')\n\
             px = list(im.getdata())\n\
             free = sum(1 for p in px if all(200 <= c <= 240 for c in p) and max(p) - min(p) < 8)\n\
             vivid = {p for p in px if max(p) - min(p) > 90}\n\
             print(json.dumps({'size': im.size, 'free': free / len(px), 'vivid': len(vivid)}))",
        ).arg(&png));
        let v: Value = serde_json::from_str(&stats).unwrap();
        eprintln!("screenshot {}: {v}", png.display());
        assert!(v["size"][0].as_u64().unwrap() > 600, "{v}");
        assert!(
            v["free"].as_f64().unwrap() > 0.05,
            "the map is not visible: {v}"
        );
        assert!(
            v["vivid"].as_u64().unwrap() > 24,
            "agents and paths are not visible: {v}"
        );
    }
}

/// Built without the feature, the flags must fail clearly rather than be ignored.
#[cfg(not(feature = "rerun"))]
#[test]
fn rerun_flags_fail_clearly_without_the_feature() {
    let dir = scratch("off");
    let rrd = dir.join("x.rrd");
    let out = Command::new(env!("CARGO_BIN_EXE_eph-solve"))
        .current_dir(repo())
        .args([
            "--scen",
            "maps/warehouse-demo.scen",
            "--agents",
            "4",
            "--max-steps",
            "8",
            "--rerun",
        ])
        .arg(&rrd)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("built without it"), "{stderr}");
    assert!(!rrd.exists());
}
