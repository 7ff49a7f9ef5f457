//! The ensemble savings are exact: lockstep early stop selects the same member with the same
//! plan as the full ensemble, and the time limit only changes anything when it runs out.

use std::path::PathBuf;
use std::time::Duration;

use eph::ensemble::{run_all, select, Backend, Cut, EnsembleOptions, Preset};
use eph::instance::Source;
use eph::network::{OnnxModel, SessionPool};
use eph::planner::{Planner, Problem, SolveOptions};

fn shared() -> PathBuf {
    let dir = std::env::var_os("EPH_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    assert!(
        dir.join("golden").is_dir(),
        "shared material not found at {}",
        dir.display()
    );
    dir
}

fn model_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-eph-seed0.onnx")
}

fn golden_instances() -> Vec<(String, Source, usize)> {
    let shared = shared();
    let mut out = Vec::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(shared.join("golden"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    for f in files {
        let g: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        let setting = g["setting"].as_str().unwrap();
        out.push((
            f.file_name().unwrap().to_string_lossy().into_owned(),
            Source::TestSet {
                path: shared.join(format!("benchmarks/eph-testsets/{setting}.json")),
                index: g["instance_index"].as_u64().unwrap() as usize,
            },
            g["max_steps"].as_u64().unwrap() as usize,
        ));
    }
    out
}

/// On every golden instance (incl. den312d_4agents #7, where members 14 and 18 tie at 63
/// steps): the lockstep early stop picks the same member with the same episode as the full
/// ensemble; members cut short are "not needed" at the deciding step, and their state there is
/// the full run's state at that step.
#[test]
fn early_stop_keeps_the_selection() {
    let pool = SessionPool::new(OnnxModel::load(model_path()).unwrap());
    let members = Preset::EphRandom.members();
    let mut decided_early = 0;
    for (name, source, cap) in golden_instances() {
        let problem = Problem::load(&source).unwrap();
        let (inst, fields) = (problem.instance(), problem.fields());
        let opts = |full| EnsembleOptions {
            full,
            threads: Some(2),
            ..EnsembleOptions::new(cap)
        };
        let full = run_all(inst, fields, &pool, &members, &opts(true)).unwrap();
        let fast = run_all(inst, fields, &pool, &members, &opts(false)).unwrap();
        let (a, b) = (select(&full), select(&fast));
        assert_eq!(a, b, "{name}: selection");
        assert_eq!(full[a].steps, fast[b].steps, "{name}: makespan");
        assert_eq!(full[a].success, fast[b].success, "{name}: success");
        assert_eq!(full[a].trajectory, fast[b].trajectory, "{name}: plan");
        if name == "den312d_4agents_inst7.json" {
            assert_eq!((b, fast[b].steps), (14, 63));
            // Member 18 finished at the same step: it is a success, not cut.
            assert_eq!(
                (fast[18].success, fast[18].steps, fast[18].cut),
                (true, 63, None)
            );
        }
        for (k, (f, s)) in full.iter().zip(&fast).enumerate() {
            match s.cut {
                Some(Cut::NotNeeded {
                    decided_at,
                    by_member,
                }) => {
                    decided_early += 1;
                    assert_eq!(by_member, b, "{name} member {k}");
                    assert_eq!(decided_at, fast[b].steps, "{name} member {k}");
                    assert_eq!(s.steps, decided_at, "{name} member {k}");
                    assert_eq!(
                        s.trajectory[..],
                        f.trajectory[..=decided_at],
                        "{name} member {k}"
                    );
                    assert!(!s.success);
                }
                Some(Cut::TimeLimit) => panic!("{name} member {k}: no time limit was set"),
                None => {
                    assert_eq!(s.trajectory, f.trajectory, "{name} member {k}");
                    assert_eq!(
                        (s.success, s.steps, s.num_comm),
                        (f.success, f.steps, f.num_comm)
                    );
                }
            }
        }
    }
    assert!(
        decided_early > 0,
        "no golden instance exercised the early stop"
    );
}

/// A time limit that runs out returns the best plan so far with status "time limit" (validated
/// by the planner); one that does not run out changes nothing.
#[test]
fn time_limit() {
    let shared = shared();
    let planner = Planner::load(model_path()).unwrap();
    let problem = Problem::load(&Source::TestSet {
        path: shared.join("benchmarks/eph-testsets/den312d_64agents.json"),
        index: 0,
    })
    .unwrap();
    for backend in [Backend::Native, Backend::Ort] {
        let planner = Planner::load(model_path())
            .unwrap()
            .with_backend(backend)
            .unwrap();
        let base = SolveOptions::preset(Preset::EphRandom).max_steps(256);
        let cut = planner
            .solve(&problem, &base.clone().time_limit(Duration::from_millis(1)))
            .unwrap();
        assert!(cut.time_limited, "{backend:?}");
        assert_eq!(cut.solution.status, "time limit");
        assert!(cut.runs.iter().any(|r| r.cut == Some(Cut::TimeLimit)));
        assert!(cut.runs.iter().all(|r| r.steps < 256));
        let json = serde_json::to_value(&cut.solution).unwrap();
        assert_eq!(json["status"], "time limit");
        assert!(json["members"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m["status"] == "time limit"));
    }
    let small = Problem::load(&Source::TestSet {
        path: shared.join("benchmarks/eph-testsets/den312d_4agents.json"),
        index: 7,
    })
    .unwrap();
    let base = SolveOptions::preset(Preset::EphRandom).max_steps(256);
    let free = planner.solve(&small, &base).unwrap();
    let limited = planner
        .solve(&small, &base.clone().time_limit(Duration::from_secs(3600)))
        .unwrap();
    assert!(!limited.time_limited);
    assert_eq!(limited.solution.status, "success");
    assert_eq!(free.solution.paths, limited.solution.paths);
    assert_eq!(free.solution.selected_member, 14);
    assert_eq!(limited.solution.selected_member, 14);
}
