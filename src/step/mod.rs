//! One environment step.
//!
//! - [`infer_step`]: the reference's `Environment.step_infer` decision pipeline (spec §4.2):
//!   argmax, hybrid A\* guidance, Q-priority resolution, AEP.
//! - [`plain::plain_step`]: ensemble member 0's DHC-style `Environment.step` (spec §4.7).

pub mod plain;

use crate::grid::{Action, Grid, Pos};
use crate::strategies::aep::{advanced_escape, AepReport};
use crate::strategies::argmax;
use crate::strategies::astar::{AgentObstacles, Astar};
use crate::strategies::guidance::{free_of_live_agents, guide};
use crate::strategies::history::History;
use crate::strategies::resolve::{QRow, ResolveReport, Resolver, Stuck};

/// How a `step_infer` ensemble member turns Q-values into moves: the tuple fields
/// `astar_type`, `active_agent_radius`, `use_aep`/`aep_astar_type` of the reference's ensemble.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InferSettings {
    /// Hybrid guidance with this A\* type; `None` = no guidance (`astar_type = None`).
    pub guidance: Option<AgentObstacles>,
    /// ρ of the "no live agent nearby" window; only used with guidance.
    pub radius: u32,
    /// AEP with this A\* type; `None` = AEP off.
    pub aep: Option<AgentObstacles>,
}

/// Reusable buffers of one member's episode.
#[derive(Clone, Debug)]
pub struct InferScratch {
    astar: Astar,
    resolver: Resolver,
    free: Vec<bool>,
    q: Vec<QRow>,
    /// Seconds spent so far in guidance (window test + A*), the first resolution, and AEP
    /// (its A* calls and second resolution).
    pub seconds: StepSeconds,
}

/// Where [`infer_step`]'s time goes.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StepSeconds {
    pub guidance: f64,
    pub resolution: f64,
    pub aep: f64,
}

impl InferScratch {
    pub fn new(grid: &Grid, num_agents: usize) -> InferScratch {
        InferScratch {
            astar: Astar::new(grid),
            resolver: Resolver::new(grid, num_agents),
            free: Vec::with_capacity(num_agents),
            q: Vec::with_capacity(num_agents),
            seconds: StepSeconds::default(),
        }
    }
}

/// What one [`infer_step`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct InferReport {
    /// Agents whose action came from guidance A\*.
    pub guided: Vec<bool>,
    /// The first resolution.
    pub first: ResolveReport,
    /// AEP, when on.
    pub aep: Option<AepReport>,
}

/// One `Environment.step_infer(q)` for agents at `pos` (spec §4.2).
///
/// Writes the positions after the step into `next`, and into `last_act` the action list the
/// reference stores as `last_actions` (fed back to the network next step): argmax or guidance,
/// changed by phases A–D of the first resolution and by AEP's overrides, but not by phases E–G or
/// AEP's second resolution (quirk 8). `hist` changes only when AEP is on. Returns [`Stuck`] where
/// the reference never finishes the step (quirk 2); the member has then failed.
#[allow(clippy::too_many_arguments)]
pub fn infer_step(
    grid: &Grid,
    pos: &[Pos],
    goals: &[Pos],
    q: &[QRow],
    settings: InferSettings,
    scratch: &mut InferScratch,
    hist: &mut History,
    next: &mut Vec<Pos>,
    last_act: &mut Vec<Action>,
    report: &mut InferReport,
) -> Result<(), Stuck> {
    let n = pos.len();
    assert!(
        goals.len() == n && q.len() == n,
        "one goal and one Q row per agent"
    );
    last_act.clear();
    last_act.extend(q.iter().map(|row| Action::from_index(argmax(row))));

    report.guided.clear();
    report.guided.resize(n, false);
    let t0 = std::time::Instant::now();
    if let Some(kind) = settings.guidance {
        free_of_live_agents(grid, pos, goals, settings.radius, &mut scratch.free);
        guide(
            grid,
            pos,
            goals,
            &scratch.free,
            kind,
            &mut scratch.astar,
            last_act,
            &mut report.guided,
        );
    }

    let t1 = std::time::Instant::now();
    scratch.seconds.guidance += (t1 - t0).as_secs_f64();
    scratch.q.clear();
    scratch.q.extend_from_slice(q);
    let resolved =
        scratch
            .resolver
            .resolve(grid, pos, last_act, &mut scratch.q, next, &mut report.first);
    let t2 = std::time::Instant::now();
    scratch.seconds.resolution += (t2 - t1).as_secs_f64();
    resolved?;

    report.aep = None;
    if let Some(kind) = settings.aep {
        let aep = advanced_escape(
            grid,
            pos,
            goals,
            next,
            q,
            hist,
            last_act,
            kind,
            &mut scratch.astar,
            &mut scratch.resolver,
        );
        scratch.seconds.aep += t2.elapsed().as_secs_f64();
        report.aep = Some(aep?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::plain::{plain_step, PlainReport};
    use super::*;
    use serde_json::Value;
    use std::path::PathBuf;

    #[test]
    fn pipeline_order_guidance_then_resolution() {
        // 1×3: agent 0 at (0,0), goal (0,2), network wants left (off the map); agent 1 finished
        // at (0,2). No live agent within ρ = 1 of agent 0, so A*0 guidance sets "right".
        let g = Grid::open(1, 3);
        let pos = [Pos::new(0, 0), Pos::new(0, 2)];
        let goals = [Pos::new(0, 2), Pos::new(0, 2)];
        let q = [[0.0, 0.0, 0.9, 0.1, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0]];
        let settings = InferSettings {
            guidance: Some(AgentObstacles::None),
            radius: 1,
            aep: None,
        };
        let mut scratch = InferScratch::new(&g, 2);
        let (mut hist, mut next, mut act, mut rep) = (
            History::new(2),
            Vec::new(),
            Vec::new(),
            InferReport::default(),
        );
        infer_step(
            &g,
            &pos,
            &goals,
            &q,
            settings,
            &mut scratch,
            &mut hist,
            &mut next,
            &mut act,
            &mut rep,
        )
        .unwrap();
        assert_eq!(rep.guided, vec![true, false]);
        assert_eq!(act, vec![Action::Right, Action::Stay]);
        assert_eq!(next, vec![Pos::new(0, 1), Pos::new(0, 2)]);
        assert_eq!(hist, History::new(2));
        // Without guidance the network's left is masked in phase A and right (0.1) wins.
        let settings = InferSettings {
            guidance: None,
            ..settings
        };
        infer_step(
            &g,
            &pos,
            &goals,
            &q,
            settings,
            &mut scratch,
            &mut hist,
            &mut next,
            &mut act,
            &mut rep,
        )
        .unwrap();
        assert_eq!(rep.guided, vec![false, false]);
        assert!(rep.first.rechosen[0]);
        assert_eq!(next, vec![Pos::new(0, 1), Pos::new(0, 2)]);
    }

    // ---- Golden parity: ../shared/golden (what the reference did, see its README) ----

    fn shared_dir() -> Option<PathBuf> {
        let dir = std::env::var_os("EPH_SHARED")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
        dir.join("golden").is_dir().then_some(dir)
    }

    fn read_json(path: &std::path::Path) -> Value {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    fn positions(v: &Value) -> Vec<Pos> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|rc| {
                Pos::new(
                    rc[0].as_i64().unwrap() as i32,
                    rc[1].as_i64().unwrap() as i32,
                )
            })
            .collect()
    }

    fn actions(v: &Value) -> Vec<Action> {
        match v {
            Value::String(s) => s
                .bytes()
                .map(|b| Action::from_index((b - b'0') as usize))
                .collect(),
            Value::Array(a) => a
                .iter()
                .map(|x| Action::from_index(x.as_u64().unwrap() as usize))
                .collect(),
            _ => panic!("not an action list: {v}"),
        }
    }

    /// Float32 Q rows; parsed through the decimal text so no f64 double rounding creeps in.
    fn q_rows(v: &Value) -> Vec<QRow> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|row| {
                let mut r = [0f32; 5];
                for (k, x) in row.as_array().unwrap().iter().enumerate() {
                    r[k] = x.to_string().parse::<f32>().unwrap();
                }
                r
            })
            .collect()
    }

    fn load_grid(shared: &std::path::Path, setting: &str, k: usize) -> Grid {
        let set = read_json(&shared.join(format!("benchmarks/eph-testsets/{setting}.json")));
        let rows = set
            .get("grid")
            .unwrap_or_else(|| &set["instances"][k]["grid"]);
        let rows: Vec<&str> = rows
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        let cells = rows
            .iter()
            .flat_map(|r| r.bytes().map(|b| b == b'@'))
            .collect();
        Grid::new(rows.len(), rows[0].len(), cells)
    }

    fn settings_of(config: &Value) -> InferSettings {
        let kind = |v: &Value| {
            v.as_u64()
                .map(|t| AgentObstacles::from_reference(t as u8).unwrap())
        };
        InferSettings {
            guidance: kind(&config["astar_type"]),
            radius: config["active_agent_radius"].as_u64().unwrap_or(0) as u32,
            aep: if config["use_aep"].as_bool().unwrap() {
                kind(&config["aep_astar_type"])
            } else {
                None
            },
        }
    }

    /// Replays every golden member: member 0 (plain step) over its whole trajectory from the
    /// recorded greedy actions; `step_infer` members over the first five steps from the recorded
    /// Q-values (executed moves and stored last actions); hanging members at their hang step
    /// (expects [`Stuck`]). Skipped when ../shared is not there.
    #[test]
    fn golden_parity() {
        let Some(shared) = shared_dir() else {
            eprintln!("golden_parity: no shared/golden, skipped");
            return;
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(shared.join("golden"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        files.sort();
        assert!(!files.is_empty());
        let (mut plain_steps, mut infer_steps, mut hangs) = (0, 0, 0);
        for file in &files {
            let name = file.file_name().unwrap().to_string_lossy().into_owned();
            let d = read_json(file);
            let grid = load_grid(
                &shared,
                d["setting"].as_str().unwrap(),
                d["instance_index"].as_u64().unwrap() as usize,
            );
            let starts = positions(&d["starts"]);
            let goals = positions(&d["goals"]);
            let n = starts.len();
            for m in d["members"].as_array().unwrap() {
                let idx = m["index"].as_u64().unwrap();
                let cfg = &m["config"];
                let moves: Vec<Vec<Action>> =
                    m["moves"].as_array().unwrap().iter().map(actions).collect();
                let mut next = Vec::new();
                if !cfg["use_stepinfer_method"].as_bool().unwrap() {
                    let greedy: Vec<Vec<Action>> = m["greedy_actions"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(actions)
                        .collect();
                    let mut diffs = Vec::new();
                    let (mut pos, mut rep) = (starts.clone(), PlainReport::default());
                    for (t, (want, acts)) in moves.iter().zip(&greedy).enumerate() {
                        plain_step(&grid, &pos, acts, &mut next, &mut rep);
                        let got: Vec<Action> = pos
                            .iter()
                            .zip(&next)
                            .map(|(&a, &b)| Action::between(a, b).unwrap())
                            .collect();
                        assert_eq!(&got, want, "{name} member {idx} step {t}");
                        for i in 0..n {
                            if acts[i] != got[i] {
                                diffs.push((t as u64, i as u64, acts[i].index() as u64));
                            }
                        }
                        pos.clone_from(&next);
                        plain_steps += 1;
                    }
                    let want: Vec<(u64, u64, u64)> = m["env_last_actions_diff"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|x| {
                            (
                                x[0].as_u64().unwrap(),
                                x[1].as_u64().unwrap(),
                                x[2].as_u64().unwrap(),
                            )
                        })
                        .collect();
                    assert_eq!(diffs, want, "{name} member {idx} last_actions");
                    continue;
                }
                let settings = settings_of(cfg);
                let mut scratch = InferScratch::new(&grid, n);
                let mut hist = History::new(n);
                let (mut act, mut rep) = (Vec::new(), InferReport::default());
                let mut pos = starts.clone();
                for fs in m["first_steps"].as_array().unwrap() {
                    let t = fs["t"].as_u64().unwrap();
                    assert_eq!(
                        positions(&fs["positions"]),
                        pos,
                        "{name} member {idx} step {t} positions"
                    );
                    let q = q_rows(&fs["q_values"]);
                    let greedy: Vec<Action> =
                        q.iter().map(|r| Action::from_index(argmax(r))).collect();
                    assert_eq!(
                        greedy,
                        actions(&fs["greedy_actions"]),
                        "{name} member {idx} step {t} argmax"
                    );
                    infer_step(
                        &grid,
                        &pos,
                        &goals,
                        &q,
                        settings,
                        &mut scratch,
                        &mut hist,
                        &mut next,
                        &mut act,
                        &mut rep,
                    )
                    .unwrap_or_else(|e| panic!("{name} member {idx} step {t}: {e}"));
                    let got: Vec<Action> = pos
                        .iter()
                        .zip(&next)
                        .map(|(&a, &b)| Action::between(a, b).unwrap())
                        .collect();
                    assert_eq!(
                        got,
                        actions(&fs["executed_moves"]),
                        "{name} member {idx} step {t} moves"
                    );
                    assert_eq!(
                        act,
                        actions(&fs["env_last_actions"]),
                        "{name} member {idx} step {t} last_actions"
                    );
                    pos.clone_from(&next);
                    infer_steps += 1;
                }
                if m.get("timeout").and_then(Value::as_bool) == Some(true) {
                    // Rebuild the positions up to the hang step from the moves, and the history
                    // from them: slot k holds the positions at the start of step t - k, for t - k >= 1.
                    let t = m["hang_at_step"].as_u64().unwrap() as usize;
                    assert_eq!(moves.len(), t);
                    let mut traj = vec![starts.clone()];
                    for mv in &moves {
                        let last = traj.last().unwrap();
                        traj.push(last.iter().zip(mv).map(|(&p, &a)| p.step(a)).collect());
                    }
                    let hs = &m["hang_step"];
                    assert_eq!(
                        positions(&hs["positions"]),
                        traj[t],
                        "{name} member {idx} hang positions"
                    );
                    let slots = (0..n)
                        .map(|a| std::array::from_fn(|k| (t > k).then(|| traj[t - k][a])))
                        .collect();
                    let mut hist = History::from_slots(slots);
                    let q = q_rows(&hs["q_values"]);
                    let err = infer_step(
                        &grid,
                        &traj[t],
                        &goals,
                        &q,
                        settings,
                        &mut scratch,
                        &mut hist,
                        &mut next,
                        &mut act,
                        &mut rep,
                    )
                    .expect_err("the reference hangs here");
                    assert_eq!(err.phase, "C", "{name} member {idx}");
                    hangs += 1;
                }
            }
        }
        eprintln!(
            "golden_parity: {} files, {plain_steps} plain steps, {infer_steps} step_infer steps, {hangs} hangs detected",
            files.len()
        );
        assert!(plain_steps > 0 && infer_steps > 0);
    }
}
