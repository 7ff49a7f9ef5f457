//! `eph-solve` (the default command): solve one instance with an ensemble, validate the plan,
//! write the solution, trace and plan files, and summarise on stderr.

use std::path::{Path, PathBuf};

use eph::ensemble::{tau_rho_grid, AepChoice, Preset};
use eph::planner::{default_preset, Planner, Problem, SolveOptions};
use eph::record::trace::Trace;
use eph::solution::diagnose::Diagnosis;
use eph::solution::{plan_text, Solution};
use eph::{Error, Result};

use super::source::InstanceArgs;

#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    #[command(flatten)]
    pub instance: InstanceArgs,

    /// The ONNX model (contract: models/README.md), or several (`--model a.onnx,b.onnx` or a
    /// `.models` list file): the ensemble then runs on each, and the lowest makespan over all
    /// of them wins (ties to the first). Default: models/eph.models of this repository.
    #[arg(long, value_name = "FILE.onnx|FILE.models", value_delimiter = ',')]
    pub model: Vec<PathBuf>,

    /// Ensemble preset. Default by map kind: eph-random (the reference's configs/eph.py, 22
    /// members) for square 40x40 / 80x80 random maps, eph-structured (configs/eph-sacha.py, 15
    /// members) for everything else (den312d, warehouse, MovingAI maps).
    #[arg(long, value_enum, conflicts_with_all = ["tau", "rho"])]
    pub ensemble: Option<Preset>,

    /// A tau x rho grid instead of a preset: A* types in the paper's numbering (0: no agents,
    /// 1: all agents, 2: agents on their goals), e.g. `--tau 0,1,2`.
    #[arg(long, value_delimiter = ',', requires = "rho")]
    pub tau: Vec<u32>,

    /// Radii for the grid, e.g. `--rho 3,4`.
    #[arg(long, value_delimiter = ',', requires = "tau")]
    pub rho: Vec<u32>,

    /// Whether grid members use the advanced escape policy.
    #[arg(long, value_enum, default_value = "on", requires = "tau")]
    pub aep: AepChoice,

    /// Run only member K of the chosen ensemble.
    #[arg(long, value_name = "K")]
    pub member: Option<usize>,

    /// Step cap; default: the reference's cap for the map (256 for 40x40 and den312d, 386 for
    /// 80x80, 512 for warehouse) or the test set's max_steps.
    #[arg(long, value_name = "T")]
    pub max_steps: Option<usize>,

    /// Worker threads for the ensemble (default: all cores). Results do not depend on it.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,

    /// Keep every member running to its own end (default: stop the others once the selection is
    /// decided; their status is then "not needed").
    #[arg(long)]
    pub full_ensemble: bool,

    /// Return the best plan found so far after this many seconds (status "time limit").
    #[arg(long, value_name = "SECONDS")]
    pub time_limit: Option<f64>,

    /// Finish the plan with LaCAM from where members stopped making progress: when every member
    /// fails (status "finished"), or when that is shorter than the ensemble's plan (status
    /// "shortened"). Not in the reference or the paper. Traces and recordings show the members'
    /// own episodes, so they do not go with it.
    #[arg(long, conflicts_with_all = ["trace", "file", "connect", "spawn"])]
    pub finish: bool,

    /// Network engine: native (default; shared work, lockstep ensemble) or ort (ONNX Runtime, one
    /// Run per member and step).
    #[arg(long, value_enum)]
    pub backend: Option<eph::ensemble::Backend>,

    /// Write the solution JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,

    /// Write the selected member's per-step trace JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub trace: Option<PathBuf>,

    /// Write the plan in mapf-visualizer's `t:(x,y),...` text format here.
    #[arg(long, value_name = "FILE.txt")]
    pub plan: Option<PathBuf>,

    #[command(flatten)]
    pub rerun: super::rerun::RerunArgs,
}

/// How `solve` ended, for the exit code.
pub enum Outcome {
    Solved,
    Unsolved,
}

/// The shipped default: `models/eph.models` (found from the working directory, else from this
/// repository).
pub fn default_model() -> PathBuf {
    let local = PathBuf::from("models/eph.models");
    if local.is_file() {
        local
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/eph.models")
    }
}

/// The model files `--model` names (lists expanded), or the default's.
pub fn model_files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    if args.is_empty() {
        eph::network::set::model_files(&[default_model()])
    } else {
        eph::network::set::model_files(args)
    }
}

pub fn run(args: &SolveArgs) -> Result<Outcome> {
    let problem = Problem::load(&args.instance.source()?)?;
    let (ensemble_name, members) = if !args.tau.is_empty() {
        (
            "tau x rho grid".to_string(),
            tau_rho_grid(&args.tau, &args.rho, args.aep)?,
        )
    } else {
        let p = args
            .ensemble
            .unwrap_or_else(|| default_preset(problem.instance()));
        (p.name().to_string(), p.members())
    };
    let options = SolveOptions {
        members,
        only_member: args.member,
        max_steps: args.max_steps,
        threads: args.threads,
        full_ensemble: args.full_ensemble,
        per_model: false,
        time_limit: time_limit(args.time_limit)?,
        // Recordings and traces read the members' steps from the solve itself (no replay).
        log_steps: args.rerun.wanted() || args.trace.is_some(),
        finish: args.finish,
    };
    // Check the arguments against the instance before the (slower) model load.
    let models = model_files(&args.model)?;
    let seats = options.members.len() * models.len();
    if let Some(k) = args.member.filter(|&k| k >= seats) {
        let per_model = if models.len() > 1 {
            format!(" on each of {} models ({seats} in all)", models.len())
        } else {
            String::new()
        };
        return Err(Error::usage(
            format!(
                "--member {k} does not exist: {ensemble_name} has {} members{per_model}",
                options.members.len()
            ),
            format!("give --member 0..={}", seats - 1),
        ));
    }
    Planner::check_models(&problem, &options, models.len())?;
    args.rerun.check()?;
    super::check_outputs(&[
        ("--out", args.out.as_deref()),
        ("--trace", args.trace.as_deref()),
        ("--plan", args.plan.as_deref()),
        ("--rerun", args.rerun.file.as_deref()),
    ])?;
    let mut planner = Planner::load_all(&models)?;
    if let Some(b) = args.backend {
        planner = planner.with_backend(b)?;
    }
    let outcome = planner.solve(&problem, &options)?;
    let solution = &outcome.solution;
    let chosen = &outcome.members[outcome.selected_run];

    // Everything that can fail on input has been checked: write the outputs.
    if let Some(path) = &args.out {
        write(path, &to_json(solution)?)?;
    }
    if let Some(path) = &args.trace {
        let mut trace = Trace::default();
        let selected = &outcome.runs[outcome.selected_run];
        let again = match &selected.log {
            Some(log) => {
                log.replay(&mut trace);
                None
            }
            None => Some(planner.replay(
                &problem,
                outcome.models[outcome.selected_run],
                chosen,
                outcome.max_steps,
                &mut trace,
            )?),
        };
        if again.is_some_and(|again| again.trajectory != selected.trajectory) {
            return Err(Error::Runtime {
                message: "internal error: replaying the selected member for --trace gave a different episode".into(),
                fix: "this is a bug in eph; please report it".into(),
            });
        }
        write(path, &to_json(&trace)?)?;
    }
    if let Some(path) = &args.plan {
        write(path, &plan_text(&solution.positions()))?;
    }
    if args.rerun.wanted() {
        super::rerun::record(&args.rerun, &planner, &problem, &outcome)?;
    }
    let instance = problem.instance();
    let solved = outcome.runs.iter().filter(|r| r.success).count();
    let (on_models, of_model) = match planner.models().len() {
        1 => (String::new(), String::new()),
        n => (
            format!(" on {n} models"),
            format!(
                ", model {}",
                planner
                    .models()
                    .nth(outcome.models[outcome.selected_run])
                    .map(|m| m.path().display().to_string())
                    .unwrap_or_default()
            ),
        ),
    };
    eprintln!(
        "{}: {} agents, {} member(s) of {ensemble_name}{on_models}, {solved} solved; selected member {} ({}{of_model}): {} in {} steps (lower bound {}), sum of costs {} (lower bound {}); {:.2}s",
        instance.name,
        instance.num_agents(),
        outcome.members.len(),
        solution.selected_member,
        chosen.name(),
        match solution.status {
            "finished" => "finished by LaCAM",
            "shortened" => "shortened by LaCAM",
            _ if solution.success => "success",
            _ => "no success",
        },
        solution.makespan,
        problem.makespan_lower_bound(),
        solution.sum_of_costs,
        problem.soc_lower_bound(),
        outcome.elapsed.as_secs_f64()
    );
    if outcome.time_limited {
        eprintln!("  note: the time limit ran out; the plan is the best found so far (status \"time limit\")");
    }
    let not_needed = solution
        .members
        .iter()
        .filter(|m| m.status == "not needed")
        .count();
    if not_needed > 0 {
        eprintln!(
            "  note: {not_needed} member(s) stopped once the selection was decided (status \"not needed\"; --full-ensemble runs them to the end)"
        );
    }
    for (r, m) in outcome.runs.iter().zip(&solution.members) {
        if let Some(s) = &r.stopped {
            eprintln!(
                "  note: member {} stopped at step {}: {}",
                m.index, s.step, s.reason
            );
        }
    }
    if let Some(d) = &solution.diagnosis {
        eprintln!("{}", diagnosis_line(d, solution));
    }
    if let Some(f) = &solution.finish {
        let why = match f.shortened {
            Some(own) => format!("shortened: the ensemble's plan took {own} steps"),
            None => "finished: every member failed".to_string(),
        };
        eprintln!(
            "  {why}; LaCAM continued member {} from step {} ({} more steps, {} search(es)): success in {} steps",
            f.member, f.handover, f.planned, f.searches, solution.makespan
        );
    }
    Ok(if solution.success {
        Outcome::Solved
    } else {
        Outcome::Unsolved
    })
}

/// The failure's diagnosis in one line: the closest member and the agents it left (the first
/// few; the JSON has them all).
fn diagnosis_line(d: &Diagnosis, solution: &Solution) -> String {
    const SHOWN: usize = 6;
    let name = solution
        .members
        .iter()
        .find(|m| m.index == d.member && m.model == d.model)
        .map(|m| m.config.name())
        .unwrap_or_default();
    let agents: Vec<String> = d
        .left
        .iter()
        .take(SHOWN)
        .map(|a| {
            format!(
                "agent {} at row {}, col {}, {} from its goal{}",
                a.agent,
                a.at[0],
                a.at[1],
                a.distance,
                if a.walled_in { ", walled in" } else { "" }
            )
        })
        .collect();
    let more = d.left.len().saturating_sub(SHOWN);
    format!(
        "  diagnosis: closest member {} ({name}{}) ends with {} agent(s) off goal, {} walled in (every way to the goal crosses an agent parked on its own): {}{}",
        d.member,
        match solution.models.get(d.model) {
            Some(path) => format!(", model {path}"),
            None => String::new(),
        },
        d.left.len(),
        d.walled_in(),
        agents.join("; "),
        if more > 0 { format!("; {more} more in --out") } else { String::new() }
    )
}

/// `--time-limit SECONDS` as a duration (positive and finite).
pub fn time_limit(seconds: Option<f64>) -> Result<Option<std::time::Duration>> {
    match seconds {
        None => Ok(None),
        Some(s) if s.is_finite() && s > 0.0 => Ok(Some(std::time::Duration::from_secs_f64(s))),
        Some(s) => Err(Error::usage(
            format!("--time-limit {s} is not a positive number of seconds"),
            "give e.g. --time-limit 2.5",
        )),
    }
}

fn to_json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| Error::Runtime {
        message: format!("cannot serialise output: {e}"),
        fix: "this is a bug in eph".into(),
    })
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::write(path, e))
}
