//! `eph-solve` (the default command): solve one instance with an ensemble, validate the plan,
//! write the solution, trace and plan files, and summarise on stderr.

use std::path::{Path, PathBuf};

use eph::ensemble::{run_all, run_member, select, tau_rho_grid, AepChoice, MemberConfig, Preset};
use eph::instance::Instance;
use eph::network::OnnxModel;
use eph::observe::GoalFields;
use eph::record::trace::Trace;
use eph::solution::{plan_text, validate::validate, Solution};
use eph::{Error, Result};

use super::source::InstanceArgs;

#[derive(Debug, clap::Args)]
pub struct SolveArgs {
    #[command(flatten)]
    pub instance: InstanceArgs,

    /// The ONNX model (contract: models/README.md). Default: models/eph.onnx of this repository.
    #[arg(long, value_name = "FILE.onnx")]
    pub model: Option<PathBuf>,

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

    /// Write the solution JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,

    /// Write the selected member's per-step trace JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub trace: Option<PathBuf>,

    /// Write the plan in mapf-visualizer's `t:(x,y),...` text format here.
    #[arg(long, value_name = "FILE.txt")]
    pub plan: Option<PathBuf>,
}

/// How `solve` ended, for the exit code.
pub enum Outcome {
    Solved,
    Unsolved,
}

pub fn default_model() -> PathBuf {
    let local = PathBuf::from("models/eph.onnx");
    if local.is_file() {
        local
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/eph.onnx")
    }
}

/// The preset the reference uses for this kind of map.
pub fn default_preset(instance: &Instance) -> Preset {
    let g = &instance.grid;
    if g.height() == g.width() && (g.height() == 40 || g.height() == 80) {
        Preset::EphRandom
    } else {
        Preset::EphStructured
    }
}

pub fn run(args: &SolveArgs) -> Result<Outcome> {
    let instance = args.instance.source()?.load()?;
    instance.check_reachable()?;
    let max_steps = match args.max_steps.or_else(|| instance.step_cap()) {
        Some(0) => {
            return Err(Error::usage(
                "--max-steps must be at least 1",
                "give --max-steps 256, say",
            ))
        }
        Some(t) => t,
        None => {
            return Err(Error::usage(
                format!(
                    "the map is {}x{}: the reference has no step cap for it",
                    instance.grid.height(),
                    instance.grid.width()
                ),
                "give --max-steps T",
            ))
        }
    };
    if args.threads == Some(0) {
        return Err(Error::usage(
            "--threads must be at least 1",
            "omit --threads to use all cores",
        ));
    }
    let (ensemble_name, mut members): (String, Vec<MemberConfig>) = if !args.tau.is_empty() {
        (
            "tau x rho grid".into(),
            tau_rho_grid(&args.tau, &args.rho, args.aep)?,
        )
    } else {
        let p = args.ensemble.unwrap_or_else(|| default_preset(&instance));
        (p.name().into(), p.members())
    };
    let mut indices: Vec<usize> = (0..members.len()).collect();
    if let Some(k) = args.member {
        if k >= members.len() {
            return Err(Error::usage(
                format!(
                    "--member {k} does not exist: {ensemble_name} has {} members",
                    members.len()
                ),
                format!("give --member 0..={}", members.len() - 1),
            ));
        }
        members = vec![members[k]];
        indices = vec![k];
    }
    let model_path = args.model.clone().unwrap_or_else(default_model);
    let model = OnnxModel::load(&model_path)?;
    let fields = GoalFields::new(instance.grid.clone(), &instance.starts, &instance.goals);

    let started = std::time::Instant::now();
    let runs = run_all(
        &instance,
        &fields,
        &model,
        &members,
        max_steps,
        args.threads,
    )?;
    let elapsed = started.elapsed();
    let chosen = select(&runs);
    let mut solution = Solution::new(
        &instance.name,
        &instance.goals,
        max_steps,
        &members,
        &runs,
        chosen,
    );
    // Report members by their index in the full ensemble.
    solution.selected_member = indices[chosen];
    for (m, &i) in solution.members.iter_mut().zip(&indices) {
        m.index = i;
    }
    let paths = solution.positions();
    if let Err(v) = validate(
        &instance.grid,
        &instance.starts,
        &instance.goals,
        &paths,
        solution.success,
    ) {
        return Err(Error::Runtime {
            message: format!(
                "internal error: the plan of member {} fails validation: {v}",
                solution.selected_member
            ),
            fix: "this is a bug in eph; please report it with the command line".into(),
        });
    }

    if let Some(path) = &args.out {
        write(path, &to_json(&solution)?)?;
    }
    if let Some(path) = &args.trace {
        // Re-run the selected member with a trace observer: members are deterministic, so this
        // replays exactly the same episode without keeping every member's trace in memory.
        let mut trace = Trace::default();
        let mut session = model.session()?;
        let mut policy = session.policy();
        let again = run_member(
            &instance,
            &fields,
            &members[chosen],
            max_steps,
            &mut policy,
            &mut trace,
        )?;
        if again.trajectory != runs[chosen].trajectory {
            return Err(Error::Runtime {
                message: "internal error: replaying the selected member for --trace gave a different episode".into(),
                fix: "this is a bug in eph; please report it".into(),
            });
        }
        write(path, &to_json(&trace)?)?;
    }
    if let Some(path) = &args.plan {
        write(path, &plan_text(&paths))?;
    }
    let solved = runs.iter().filter(|r| r.success).count();
    eprintln!(
        "{}: {} agents, {} members ({ensemble_name}), {solved} solved; selected member {} ({}): {} in {} steps, sum of costs {}; {:.2}s",
        instance.name,
        instance.num_agents(),
        members.len(),
        solution.selected_member,
        members[chosen].name(),
        if solution.success { "success" } else { "no success" },
        solution.makespan,
        solution.sum_of_costs,
        elapsed.as_secs_f64()
    );
    for r in &runs {
        if let Some(s) = &r.stopped {
            eprintln!("  note: a member stopped at step {}: {}", s.step, s.reason);
        }
    }
    Ok(if solution.success {
        Outcome::Solved
    } else {
        Outcome::Unsolved
    })
}

fn to_json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| Error::Runtime {
        message: format!("cannot serialise output: {e}"),
        fix: "this is a bug in eph".into(),
    })
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}
