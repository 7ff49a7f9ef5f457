//! Golden parity: every member of the reference's 22-member ensemble on the 13 golden instances,
//! run with the committed export of `random-eph-seed0.pth`, must reproduce the reference's whole
//! trajectory, its `last_actions` feedback, its first five steps' Q-values (within 1e-4), greedy
//! actions and communication counts, its hangs (as deterministic stops) and the ensemble choice.

use std::path::PathBuf;
use std::sync::OnceLock;

use eph::ensemble::{run_all, run_member, select, Backend, EnsembleOptions, Preset};
use eph::instance::{Instance, Source};
use eph::network::native::{NativeNet, NativePolicy, CACHE_BYTES};
use eph::network::{OnnxModel, OnnxSession, Policy, SessionPool};
use eph::observe::GoalFields;
use eph::record::{StepObserver, StepRecord, StoppedRecord};
use serde_json::Value;

fn shared() -> PathBuf {
    let dir = std::env::var_os("EPH_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    assert!(
        dir.join("golden").is_dir(),
        "shared material not found: set $EPH_SHARED or put it at {} (looked for {}/golden)",
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../shared")
            .display(),
        dir.display()
    );
    dir
}

fn model() -> &'static OnnxModel {
    static MODEL: OnceLock<OnnxModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let path =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/random-eph-seed0.onnx");
        OnnxModel::load(&path).unwrap_or_else(|e| panic!("{e}"))
    })
}

fn native() -> std::sync::Arc<NativeNet> {
    static NET: OnceLock<std::sync::Arc<NativeNet>> = OnceLock::new();
    NET.get_or_init(|| {
        std::sync::Arc::new(NativeNet::from_onnx(model().bytes()).unwrap_or_else(|e| panic!("{e}")))
    })
    .clone()
}

fn session() -> OnnxSession {
    model().session().unwrap_or_else(|e| panic!("{e}"))
}

/// Records what the golden files hold.
#[derive(Default)]
struct Recorder {
    moves: Vec<String>,
    greedy: Vec<String>,
    last_act_diff: Vec<(usize, usize, usize)>,
    first: Vec<FirstStep>,
    stopped_greedy: Option<String>,
}

struct FirstStep {
    positions: Vec<[i32; 2]>,
    last_act_in: Vec<i64>,
    q: Vec<[f32; 5]>,
    comm: usize,
}

fn digits(a: &[eph::Action]) -> String {
    a.iter()
        .map(|a| char::from(b'0' + a.index() as u8))
        .collect()
}

impl StepObserver for Recorder {
    fn on_stopped(&mut self, s: &StoppedRecord<'_>) {
        self.stopped_greedy = Some(digits(s.greedy_actions));
    }

    fn on_step(&mut self, s: &StepRecord<'_>) {
        self.moves.push(digits(s.executed_moves));
        self.greedy.push(digits(s.greedy_actions));
        for (i, (l, m)) in s.last_act_out.iter().zip(s.executed_moves).enumerate() {
            if l != m {
                self.last_act_diff.push((s.t, i, l.index()));
            }
        }
        if s.t < 5 {
            self.first.push(FirstStep {
                positions: s.positions.iter().map(|p| [p.row, p.col]).collect(),
                last_act_in: s
                    .last_act_in
                    .iter()
                    .map(|a| a.map_or(-1, |a| a.index() as i64))
                    .collect(),
                q: s.q_values.to_vec(),
                comm: s.comm_pairs.len(),
            });
        }
    }
}

/// `cache_budget`: the native engine's activation-cache budget (results must not depend on it).
fn check_instance(file: &str, backend: Backend, cache_budget: usize) {
    let shared = shared();
    let golden: Value = serde_json::from_str(
        &std::fs::read_to_string(shared.join("golden").join(file)).expect("golden file"),
    )
    .expect("golden JSON");
    let setting = golden["setting"].as_str().unwrap();
    let index = golden["instance_index"].as_u64().unwrap() as usize;
    let instance: Instance = Source::TestSet {
        path: shared
            .join("benchmarks/eph-testsets")
            .join(format!("{setting}.json")),
        index,
    }
    .load()
    .unwrap_or_else(|e| panic!("{e}"));
    let max_steps = golden["max_steps"].as_u64().unwrap() as usize;
    let fields = GoalFields::new(instance.grid.clone(), &instance.goals);
    let members = Preset::EphRandom.members();
    let mut session = session();
    let mut failures = Vec::new();
    let mut max_q_dev = 0f32;
    for (k, (config, g)) in members
        .iter()
        .zip(golden["members"].as_array().unwrap())
        .enumerate()
    {
        let cfg = &g["config"];
        let want_tuple = format!(
            "({}, {}, {}, {}, {})",
            if cfg["use_stepinfer_method"].as_bool().unwrap() {
                "True"
            } else {
                "False"
            },
            cfg["astar_type"]
                .as_u64()
                .map_or("None".into(), |v| v.to_string()),
            cfg["active_agent_radius"]
                .as_u64()
                .map_or("None".into(), |v| v.to_string()),
            if cfg["use_aep"].as_bool().unwrap() {
                "True"
            } else {
                "False"
            },
            cfg["aep_astar_type"]
                .as_u64()
                .map_or("None".into(), |v| v.to_string()),
        );
        assert_eq!(config.reference_tuple(), want_tuple, "member {k} config");
        let mut rec = Recorder::default();
        let mut policy: Box<dyn Policy> = match backend {
            Backend::Native => {
                Box::new(NativePolicy::new(native(), &fields).with_cache_budget(cache_budget))
            }
            Backend::Ort => Box::new(session.policy()),
        };
        let run = run_member(
            &instance,
            &fields,
            config,
            max_steps,
            &mut *policy,
            &mut rec,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let mut fail = |what: String| failures.push(format!("{file} member {k}: {what}"));
        let want_moves: Vec<String> = g["moves"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m.as_str().unwrap().to_string())
            .collect();
        if let Some(t) = want_moves.iter().zip(&rec.moves).position(|(a, b)| a != b) {
            fail(format!(
                "trajectory diverges at step {t}: reference {} ours {} (greedy ref {} ours {})",
                want_moves[t],
                rec.moves[t],
                g["greedy_actions"][t].as_str().unwrap_or("?"),
                rec.greedy[t]
            ));
            continue;
        }
        if g["timeout"].as_bool() == Some(true) {
            let hang = g["hang_at_step"].as_u64().unwrap() as usize;
            match &run.stopped {
                Some(s) if s.step == hang && rec.moves.len() == hang => {}
                other => fail(format!(
                    "reference hangs at step {hang}; we stopped {other:?} after {} steps",
                    rec.moves.len()
                )),
            }
            let hs = &g["hang_step"];
            let want_greedy = hs["greedy_actions"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap().to_string())
                .collect::<String>();
            if rec.stopped_greedy.as_ref() != Some(&want_greedy) {
                fail(format!(
                    "greedy actions at the hang step: reference {want_greedy}, ours {:?}",
                    rec.stopped_greedy
                ));
            }
        } else {
            if rec.moves.len() != want_moves.len() {
                fail(format!(
                    "episode length: reference {}, ours {}",
                    want_moves.len(),
                    rec.moves.len()
                ));
            }
            if run.success != g["success"].as_bool().unwrap()
                || run.steps as u64 != g["episode_length"].as_u64().unwrap()
                || run.arrived as u64 != g["arrived"].as_u64().unwrap()
                || run.num_comm != g["num_comm"].as_u64().unwrap()
            {
                fail(format!(
                    "summary: reference success={} steps={} arrived={} comm={}; ours success={} steps={} arrived={} comm={}",
                    g["success"], g["episode_length"], g["arrived"], g["num_comm"], run.success, run.steps, run.arrived, run.num_comm
                ));
            }
            let fin: Vec<[i32; 2]> = run
                .trajectory
                .last()
                .unwrap()
                .iter()
                .map(|p| [p.row, p.col])
                .collect();
            let want_fin: Vec<[i32; 2]> =
                serde_json::from_value(g["final_positions"].clone()).unwrap();
            if fin != want_fin {
                fail("final positions differ".into());
            }
        }
        let want_greedy: Vec<&str> = g["greedy_actions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m.as_str().unwrap())
            .collect();
        if let Some(t) = want_greedy
            .iter()
            .zip(&rec.greedy)
            .position(|(a, b)| a != b)
        {
            fail(format!(
                "greedy actions differ at step {t}: reference {} ours {}",
                want_greedy[t], rec.greedy[t]
            ));
        }
        let want_diff: Vec<(usize, usize, usize)> =
            serde_json::from_value(g["env_last_actions_diff"].clone()).unwrap();
        let ours_diff: Vec<_> = rec
            .last_act_diff
            .iter()
            .copied()
            .filter(|d| d.0 < want_moves.len())
            .collect();
        if ours_diff != want_diff {
            fail(format!(
                "last_actions feedback differs: reference {want_diff:?}, ours {ours_diff:?}"
            ));
        }
        for (fs, ours) in g["first_steps"].as_array().unwrap().iter().zip(&rec.first) {
            let t = fs["t"].as_u64().unwrap();
            let pos: Vec<[i32; 2]> = serde_json::from_value(fs["positions"].clone()).unwrap();
            let la: Vec<i64> = serde_json::from_value(fs["last_act_in"].clone()).unwrap();
            let q: Vec<[f32; 5]> = serde_json::from_value(fs["q_values"].clone()).unwrap();
            if pos != ours.positions || la != ours.last_act_in {
                fail(format!("step {t}: positions or last_act_in differ"));
            }
            for (a, (qa, qb)) in q.iter().zip(&ours.q).enumerate() {
                for (x, y) in qa.iter().zip(qb) {
                    let d = (x - y).abs();
                    max_q_dev = max_q_dev.max(d);
                    if d > 1e-4 {
                        fail(format!("step {t} agent {a}: Q {qa:?} vs ours {qb:?}"));
                    }
                }
            }
            if fs["comm_pairs"].as_u64().unwrap() as usize != ours.comm {
                fail(format!(
                    "step {t}: comm count reference {} ours {}",
                    fs["comm_pairs"], ours.comm
                ));
            }
        }
    }
    eprintln!("{file} ({backend:?}): 22 members checked, max |dQ| over the first 5 steps = {max_q_dev:.2e}");
    assert!(
        failures.is_empty(),
        "{} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// Each golden instance with the native engine (the default) and with ONNX Runtime.
macro_rules! golden {
    ($($name:ident => $file:literal),+ $(,)?) => {
        mod native {
            use super::*;
            $(#[test] fn $name() { check_instance($file, Backend::Native, CACHE_BYTES); })+
        }
        mod ort {
            use super::*;
            $(#[test] fn $name() { check_instance($file, Backend::Ort, CACHE_BYTES); })+
        }
    };
}

golden! {
    den312d_4_0 => "den312d_4agents_inst0.json",
    den312d_4_1 => "den312d_4agents_inst1.json",
    den312d_4_2 => "den312d_4agents_inst2.json",
    den312d_4_7 => "den312d_4agents_inst7.json",
    den312d_16_0 => "den312d_16agents_inst0.json",
    den312d_16_1 => "den312d_16agents_inst1.json",
    den312d_16_2 => "den312d_16agents_inst2.json",
    warehouse_8_0 => "warehouse_8agents_inst0.json",
    warehouse_8_1 => "warehouse_8agents_inst1.json",
    warehouse_8_2 => "warehouse_8agents_inst2.json",
    random40_16_0 => "40length_16agents_0.3density_inst0.json",
    random40_16_1 => "40length_16agents_0.3density_inst1.json",
    random40_16_2 => "40length_16agents_0.3density_inst2.json",
}

/// The native engine keeping no activations between steps (cache budget 0: everything older is
/// recomputed) gives the same numbers; one golden case per map kind, the most crowded ones.
mod native_no_cache {
    use super::*;
    #[test]
    fn den312d_16_0() {
        check_instance("den312d_16agents_inst0.json", Backend::Native, 0);
    }
    #[test]
    fn warehouse_8_0() {
        check_instance("warehouse_8agents_inst0.json", Backend::Native, 0);
    }
    #[test]
    fn random40_16_0() {
        check_instance(
            "40length_16agents_0.3density_inst0.json",
            Backend::Native,
            0,
        );
    }
}

/// The ensemble picks member 14 on den312d_4agents #7 (members 14 and 18 tie at 63 steps), for
/// any thread count and both engines (full ensemble).
#[test]
fn ensemble_selects_first_of_tied_members() {
    let shared = shared();
    let instance = Source::TestSet {
        path: shared.join("benchmarks/eph-testsets/den312d_4agents.json"),
        index: 7,
    }
    .load()
    .unwrap_or_else(|e| panic!("{e}"));
    let fields = GoalFields::new(instance.grid.clone(), &instance.goals);
    let members = Preset::EphRandom.members();
    let pool = SessionPool::new(model().clone());
    for backend in [Backend::Native, Backend::Ort] {
        let opts = |threads| EnsembleOptions {
            threads: Some(threads),
            full: true,
            backend,
            ..EnsembleOptions::new(256)
        };
        let one = run_all(&instance, &fields, &pool, &members, &opts(1)).unwrap();
        let two = run_all(&instance, &fields, &pool, &members, &opts(2)).unwrap();
        assert_eq!(select(&one), 14);
        assert_eq!(one[14].steps, 63);
        assert_eq!(one[18].steps, 63);
        for (a, b) in one.iter().zip(&two) {
            assert_eq!(a.trajectory, b.trajectory);
        }
    }
}
