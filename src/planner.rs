//! The library's front door: load a model once, describe a problem, solve it as often as needed.
//!
//! - [`Problem`]: an instance checked for validity plus its per-goal data, from files
//!   ([`Problem::load`]) or memory ([`Problem::from_grid`]); [`Problem::with_starts`] re-plans.
//! - [`Planner`]: the model (or models, [`Planner::load_all`]) and its ONNX Runtime sessions,
//!   loaded once ([`Planner::load`]), shared by every [`Planner::solve`] (also across threads).
//! - [`SolveOptions`]: which ensemble or member, the step cap, threads; [`Planner::check`]
//!   validates them without solving.
//! - [`Outcome`]: the validated solution and every member's run.
//!
//! Every function here returns a typed [`Error`] instead of panicking on bad input.
//!
//! ```
//! use eph::planner::{Planner, Problem, SolveOptions};
//! use eph::{Grid, Pos};
//!
//! # fn main() -> eph::Result<()> {
//! # let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/eph.onnx");
//! let planner = Planner::load(model)?; // once, e.g. "models/eph.onnx"
//! let grid = Grid::open(12, 12);
//! let problem = Problem::from_grid(
//!     "demo",
//!     grid,
//!     vec![Pos::new(0, 0), Pos::new(11, 11)],
//!     vec![Pos::new(11, 0), Pos::new(0, 11)],
//! )?;
//! let outcome = planner.solve(&problem, &SolveOptions::for_problem(&problem).max_steps(64))?;
//! println!("success {} in {} steps", outcome.solution.success, outcome.solution.makespan);
//! for (member, run) in outcome.members.iter().zip(&outcome.runs) {
//!     println!("{}: success {}, {} steps", member.name(), run.success, run.steps);
//! }
//! // A fleet manager re-plans from new positions; the per-goal fields are reused.
//! let moved = problem.with_starts(vec![Pos::new(1, 0), Pos::new(10, 11)])?;
//! let again = planner.solve(&moved, &SolveOptions::for_problem(&moved).max_steps(64))?;
//! # let _ = again;
//! # Ok(())
//! # }
//! ```

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::ensemble::finish::finish;
use crate::ensemble::{
    best_success, run_all_profiled, run_member, select, Backend, Cut, EnsembleOptions,
    MemberConfig, MemberRun, Preset, Profile, Seat,
};
use crate::error::{Error, Result};
use crate::grid::{Grid, Pos};
use crate::instance::movingai::MAX_MAP_CELLS;
use crate::instance::{Instance, Source};
use crate::network::{OnnxModel, SessionPool};
use crate::observe::distance::UNREACHABLE;
use crate::observe::GoalFields;
use crate::record::log::StepLog;
use crate::record::StepObserver;
use crate::solution::diagnose::diagnose;
use crate::solution::validate::validate;
use crate::solution::Solution;

/// A checked instance plus the per-goal data every solve of it needs (computed once, shared by
/// every solve and by [`Problem::with_starts`]; cloning is cheap).
#[derive(Clone, Debug)]
pub struct Problem {
    instance: Instance,
    fields: Arc<GoalFields>,
    distances: Vec<u32>,
}

impl Problem {
    /// Checks that every goal is reachable and computes the per-goal fields (one BFS per goal).
    ///
    /// Fails with [`Error::Instance`] when a goal cannot be reached from its start, when the map
    /// has more than [`MAX_MAP_CELLS`] cells (the readers' limit), or when the fields would take
    /// more than [`MAX_MEMORY_BYTES`] (5 bytes per agent and cell), before allocating them.
    pub fn new(instance: Instance) -> Result<Problem> {
        let (h, w) = (instance.grid.height(), instance.grid.width());
        if instance.grid.len() > MAX_MAP_CELLS {
            return Err(Error::instance(
                format!("the {h}x{w} map has more than the limit of {MAX_MAP_CELLS} cells"),
                "use a smaller map",
            ));
        }
        let cells = instance.grid.len() as u64;
        let agents = instance.num_agents() as u64;
        let need = cells.saturating_mul(agents).saturating_mul(5);
        if need > MAX_MEMORY_BYTES {
            return Err(Error::instance(
                format!(
                    "{agents} agents on a {}x{} map need {} of per-goal fields (5 bytes per agent and cell), more than the limit of {}",
                    instance.grid.height(),
                    instance.grid.width(),
                    gib(need),
                    gib(MAX_MEMORY_BYTES)
                ),
                "use fewer agents (--agents N) or a smaller map",
            ));
        }
        let fields = Arc::new(GoalFields::new(instance.grid.clone(), &instance.goals));
        Problem::with_fields(instance, fields)
    }

    fn with_fields(instance: Instance, fields: Arc<GoalFields>) -> Result<Problem> {
        let mut distances = Vec::with_capacity(instance.num_agents());
        for (a, &s) in instance.starts.iter().enumerate() {
            let d = fields.distance(a, s);
            if d == UNREACHABLE {
                return Err(crate::instance::unreachable(a, s, instance.goals[a]));
            }
            distances.push(d);
        }
        Ok(Problem {
            instance,
            fields,
            distances,
        })
    }

    /// An in-memory problem: a grid, and one start and goal per agent (agent order matters).
    /// Errors ([`Error::Instance`]): no agents, different numbers of starts and goals, a start
    /// or goal off the grid or on an obstacle, two agents sharing a start or a goal, a goal that
    /// cannot be reached, a problem too large for [`MAX_MEMORY_BYTES`]. An agent may start on
    /// its goal. The step cap is not known for custom maps: give [`SolveOptions::max_steps`].
    pub fn from_grid(name: &str, grid: Grid, starts: Vec<Pos>, goals: Vec<Pos>) -> Result<Problem> {
        Problem::new(Instance::new(name, Arc::new(grid), starts, goals)?)
    }

    /// A problem from files (MovingAI scen, or an EPH test set). Errors: [`Error::Io`] for
    /// unreadable files, [`Error::Parse`] with file, line and column for malformed ones, and
    /// the instance errors of [`Problem::from_grid`].
    pub fn load(source: &Source) -> Result<Problem> {
        Problem::new(source.load()?)
    }

    /// The same map and goals with new start positions (re-planning); the per-goal fields are
    /// shared, not recomputed.
    pub fn with_starts(&self, starts: Vec<Pos>) -> Result<Problem> {
        let i = &self.instance;
        let mut instance = Instance::new(i.name.clone(), i.grid.clone(), starts, i.goals.clone())?;
        instance.max_steps = i.max_steps;
        Problem::with_fields(instance, self.fields.clone())
    }

    /// The instance: grid, starts, goals, and the file's step cap if it had one.
    pub fn instance(&self) -> &Instance {
        &self.instance
    }

    /// The per-goal distance fields and observation bits.
    pub fn fields(&self) -> &GoalFields {
        &self.fields
    }

    /// Shortest start-goal distance per agent.
    pub fn distances(&self) -> &[u32] {
        &self.distances
    }

    /// The makespan lower bound: the longest shortest start-goal distance.
    pub fn makespan_lower_bound(&self) -> u32 {
        self.distances.iter().copied().max().unwrap_or(0)
    }

    /// The sum-of-costs lower bound.
    pub fn soc_lower_bound(&self) -> u64 {
        self.distances.iter().map(|&d| d as u64).sum()
    }
}

/// The most memory one solve may plan for, per kind: the per-goal fields of a [`Problem`]
/// (5 bytes per agent and cell) and, separately, the members' trajectories (8 bytes per agent,
/// step and member at the step cap). Inputs beyond it fail fast with a clear error instead of
/// running the machine out of memory. 8 GiB; the benchmark instances need at most ~50 MB.
pub const MAX_MEMORY_BYTES: u64 = 8 << 30;

fn gib(bytes: u64) -> String {
    format!("{:.1} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// What to run.
#[derive(Clone, Debug)]
pub struct SolveOptions {
    /// The ensemble of each model, in order (selection ties go to the lowest index). A planner
    /// with several models runs all of them on every model: member `k` of model `m` has index
    /// `m × members.len() + k`.
    pub members: Vec<MemberConfig>,
    /// Run only this member (an index over all models' members, see `members`).
    pub only_member: Option<usize>,
    /// Step cap; None = the instance's own cap or the reference's cap for the map.
    pub max_steps: Option<usize>,
    /// Worker threads (None = all cores).
    pub threads: Option<usize>,
    /// Run every member to its own end instead of stopping the others once the selection is
    /// decided (only changes the non-selected members' reported numbers).
    pub full_ensemble: bool,
    /// With several models, stop each model's members at its own first success rather than at
    /// everyone's, so that [`Outcome::model_selection`] knows every model's own result (the
    /// union's is the same). Costs about what the models alone would.
    pub per_model: bool,
    /// Return the best result found so far when this much time has passed (status "time limit").
    pub time_limit: Option<Duration>,
    /// Keep every member's steps in [`Outcome::runs`] (`MemberRun::log`), so that traces and
    /// recordings need no second rollout. Skipped (logs stay `None`) where the logs of all members
    /// would take more than [`MAX_LOG_BYTES`].
    pub log_steps: bool,
    /// Continue the failed members with LaCAM from where they stopped making progress, when
    /// every member fails or when that is shorter than the ensemble's plan (`ensemble::finish`;
    /// not in the reference). Off by default: the paper's method as published.
    pub finish: bool,
}

/// The most memory step logs may take in one solve.
pub const MAX_LOG_BYTES: u64 = 1 << 30;

impl SolveOptions {
    /// The reference's preset for this kind of map (see [`default_preset`]).
    pub fn for_problem(problem: &Problem) -> SolveOptions {
        SolveOptions::preset(default_preset(problem.instance()))
    }

    /// One of the reference's two ensembles, all members, the instance's step cap, all cores.
    pub fn preset(preset: Preset) -> SolveOptions {
        SolveOptions {
            members: preset.members(),
            only_member: None,
            max_steps: None,
            threads: None,
            full_ensemble: false,
            per_model: false,
            time_limit: None,
            log_steps: false,
            finish: false,
        }
    }

    /// Sets the step cap (at least 1).
    pub fn max_steps(mut self, t: usize) -> SolveOptions {
        self.max_steps = Some(t);
        self
    }

    /// Sets the number of worker threads (1 to [`crate::ensemble::MAX_THREADS`], else the solve
    /// is an [`Error::Usage`]; more than the members are not used).
    pub fn threads(mut self, n: usize) -> SolveOptions {
        self.threads = Some(n);
        self
    }

    /// Runs member `k` of `members` only.
    pub fn only_member(mut self, k: usize) -> SolveOptions {
        self.only_member = Some(k);
        self
    }

    pub fn full_ensemble(mut self, full: bool) -> SolveOptions {
        self.full_ensemble = full;
        self
    }

    /// See [`SolveOptions::per_model`].
    pub fn per_model(mut self, per_model: bool) -> SolveOptions {
        self.per_model = per_model;
        self
    }

    /// See [`SolveOptions::log_steps`].
    pub fn log_steps(mut self, log: bool) -> SolveOptions {
        self.log_steps = log;
        self
    }

    /// See [`SolveOptions::finish`].
    pub fn finish(mut self, finish: bool) -> SolveOptions {
        self.finish = finish;
        self
    }

    pub fn time_limit(mut self, limit: Duration) -> SolveOptions {
        self.time_limit = Some(limit);
        self
    }
}

/// The preset the reference uses for this kind of map: `eph-random` for square 40×40 and 80×80
/// (random) maps, `eph-structured` for everything else.
pub fn default_preset(instance: &Instance) -> Preset {
    let g = &instance.grid;
    if g.height() == g.width() && (g.height() == 40 || g.height() == 80) {
        Preset::EphRandom
    } else {
        Preset::EphStructured
    }
}

/// A solve's result: the validated solution plus every member's run.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub solution: Solution,
    /// The members that ran, in order (one when `only_member` was set).
    pub members: Vec<MemberConfig>,
    /// The model each of them ran (an index into [`Planner::models`]).
    pub models: Vec<usize>,
    /// Their runs, in the same order.
    pub runs: Vec<MemberRun>,
    /// Position of the selected run in `runs` (with a LaCAM finish, the run it continued).
    pub selected_run: usize,
    /// The step cap the members ran with.
    pub max_steps: usize,
    /// Wall-clock time of the ensemble run.
    pub elapsed: Duration,
    /// Where the time went.
    pub profile: Profile,
    /// The time limit cut at least one member.
    pub time_limited: bool,
}

impl Outcome {
    /// What model `model` alone would have selected: the position in [`Outcome::runs`] of its
    /// successful member with the fewest steps (ties to the lowest index), or None if none of
    /// its members succeeded. Exact where that model's members ran until its own selection was
    /// decided: always with one model, with [`SolveOptions::per_model`] or
    /// [`SolveOptions::full_ensemble`]; otherwise the early stop may have cut them (None).
    pub fn model_selection(&self, model: usize) -> Option<usize> {
        best_success(
            self.runs
                .iter()
                .enumerate()
                .filter(|&(k, _)| self.models[k] == model),
        )
    }
}

/// Loaded models and their reusable ONNX Runtime sessions. `Send + Sync`: share one planner
/// (e.g. in an `Arc`) between threads; concurrent solves borrow separate sessions.
///
/// With several models (e.g. one network exported with several conflict priorities, see
/// `models/README.md`) every solve runs the whole ensemble on each of them and selects over all
/// members with the reference's rule, first model first: a superset of any one model's members,
/// so per instance it never solves less or later than the first model alone.
#[derive(Debug)]
pub struct Planner {
    sessions: Vec<SessionPool>,
    backend: Backend,
}

impl Planner {
    /// Loads and checks an ONNX model (contract: `models/README.md`). Errors: [`Error::Runtime`]
    /// when ONNX Runtime cannot be found or loaded, [`Error::Model`] when the file is missing,
    /// not ONNX, or breaks the contract (names, element types, shapes).
    pub fn load(model: impl AsRef<Path>) -> Result<Planner> {
        Ok(Planner::new(OnnxModel::load(model)?))
    }

    /// Loads several models (in order: selection ties go to the first) with the errors of
    /// [`Planner::load`]; [`crate::network::set::model_files`] expands `.models` list files.
    pub fn load_all<P: AsRef<Path>>(models: &[P]) -> Result<Planner> {
        let models = models
            .iter()
            .map(OnnxModel::load)
            .collect::<Result<Vec<_>>>()?;
        Planner::from_models(models)
    }

    /// A planner on the native engine where the model allows it (else ONNX Runtime).
    pub fn new(model: OnnxModel) -> Planner {
        Planner::from_models(vec![model]).expect("one model")
    }

    /// A planner over one or more models, on the native engine where all of them allow it.
    /// Fails ([`Error::Usage`]) when `models` is empty.
    pub fn from_models(models: Vec<OnnxModel>) -> Result<Planner> {
        if models.is_empty() {
            return Err(Error::usage(
                "no model given",
                "give at least one .onnx file",
            ));
        }
        let sessions: Vec<SessionPool> = models.into_iter().map(SessionPool::new).collect();
        let backend = if sessions.iter().all(|s| s.native().is_ok()) {
            Backend::Native
        } else {
            Backend::Ort
        };
        Ok(Planner { sessions, backend })
    }

    /// Chooses the engine for solves and replays (fails if the native engine cannot run a
    /// model).
    pub fn with_backend(mut self, backend: Backend) -> Result<Planner> {
        if backend == Backend::Native {
            for s in &self.sessions {
                s.native()?;
            }
        }
        self.backend = backend;
        Ok(self)
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The first model this planner runs (the only one, unless loaded with several).
    pub fn model(&self) -> &OnnxModel {
        self.sessions[0].model()
    }

    /// Every model, in order.
    pub fn models(&self) -> impl ExactSizeIterator<Item = &OnnxModel> {
        self.sessions.iter().map(SessionPool::model)
    }

    /// The step cap a solve of `problem` with `options` uses.
    pub fn step_cap(problem: &Problem, options: &SolveOptions) -> Result<usize> {
        let i = problem.instance();
        match options.max_steps.or_else(|| i.step_cap()) {
            Some(0) => Err(Error::usage(
                "the step cap must be at least 1",
                "give --max-steps 256, say",
            )),
            Some(t) => Ok(t),
            None => Err(Error::usage(
                format!(
                    "the map is {}x{}: the reference has no step cap for it",
                    i.grid.height(),
                    i.grid.width()
                ),
                "give --max-steps T (or SolveOptions::max_steps)",
            )),
        }
    }

    /// Checks `options` against `problem` without running anything and returns the step cap:
    /// a step cap of at least 1 ([`Planner::step_cap`]), at least one thread, a non-empty
    /// ensemble, `only_member` in range, and trajectories that fit [`MAX_MEMORY_BYTES`].
    /// [`Planner::solve`] runs the same checks; the CLI calls this before loading the model.
    pub fn check(problem: &Problem, options: &SolveOptions) -> Result<usize> {
        Planner::check_models(problem, options, 1)
    }

    /// [`Planner::check`] for a planner that will run `models` models.
    pub fn check_models(problem: &Problem, options: &SolveOptions, models: usize) -> Result<usize> {
        Planner::plan(problem, options, models).map(|(t, _, _)| t)
    }

    /// The checks of [`Planner::check`]; also returns the seats to run and their indices.
    fn plan(
        problem: &Problem,
        options: &SolveOptions,
        models: usize,
    ) -> Result<(usize, Vec<Seat>, Vec<usize>)> {
        let max_steps = Planner::step_cap(problem, options)?;
        crate::ensemble::check_threads(options.threads)?;
        let all = Seat::all(models, &options.members);
        let (members, indices): (Vec<Seat>, Vec<usize>) = match options.only_member {
            None => (all.clone(), (0..all.len()).collect()),
            Some(k) if k < all.len() => (vec![all[k]], vec![k]),
            Some(k) => {
                let per_model = if models > 1 {
                    format!(" ({models} models × {})", options.members.len())
                } else {
                    String::new()
                };
                return Err(Error::usage(
                    format!(
                        "member {k} does not exist: the ensemble has {} members{per_model}",
                        all.len()
                    ),
                    format!("choose a member in 0..={}", all.len().saturating_sub(1)),
                ));
            }
        };
        if members.is_empty() {
            return Err(Error::usage(
                "the ensemble has no members",
                "give at least one member",
            ));
        }
        let agents = problem.instance().num_agents() as u64;
        let need = (max_steps as u64)
            .saturating_add(1)
            .saturating_mul(agents)
            .saturating_mul(members.len() as u64)
            .saturating_mul(8);
        if need > MAX_MEMORY_BYTES {
            return Err(Error::usage(
                format!(
                    "a step cap of {max_steps} for {agents} agents and {} member(s) needs up to {} of trajectories, more than the limit of {}",
                    members.len(),
                    gib(need),
                    gib(MAX_MEMORY_BYTES)
                ),
                "give a smaller --max-steps (the reference uses 256 to 512), or run fewer members (--member K)",
            ));
        }
        Ok((max_steps, members, indices))
    }

    /// Runs the ensemble, selects a member as the reference does, and validates its plan.
    ///
    /// Errors: the checks of [`Planner::check`] ([`Error::Usage`]); [`Error::Model`] or
    /// [`Error::Runtime`] when ONNX Runtime fails. A plan that fails validation would be a bug
    /// in eph and is reported as [`Error::Runtime`], never returned.
    pub fn solve(&self, problem: &Problem, options: &SolveOptions) -> Result<Outcome> {
        let (max_steps, seats, indices) = Planner::plan(problem, options, self.sessions.len())?;
        let members: Vec<MemberConfig> = seats.iter().map(|s| s.config).collect();
        let models: Vec<usize> = seats.iter().map(|s| s.model).collect();
        let instance = problem.instance();
        let started = Instant::now();
        let log_bytes = (max_steps as u64)
            .saturating_mul(members.len() as u64)
            .saturating_mul(StepLog::bytes_per_step(instance.num_agents()) as u64);
        let pools: Vec<&SessionPool> = self.sessions.iter().collect();
        let (runs, profile) = run_all_profiled(
            instance,
            problem.fields(),
            &pools,
            &seats,
            &EnsembleOptions {
                max_steps,
                threads: options.threads,
                full: options.full_ensemble,
                per_model: options.per_model,
                time_limit: options.time_limit,
                backend: self.backend,
                log_steps: options.log_steps && log_bytes <= MAX_LOG_BYTES,
            },
        )?;
        let time_limited = runs.iter().any(|r| r.cut == Some(Cut::TimeLimit));
        let elapsed = started.elapsed();
        let mut chosen = select(&runs);
        let mut solution = Solution::new(
            &instance.name,
            &instance.goals,
            max_steps,
            &members,
            &runs,
            chosen,
        );
        solution.selected_member = indices[chosen];
        solution.diagnosis = diagnose(problem.fields(), &instance.goals, &runs).map(|mut d| {
            (d.member, d.model) = (indices[d.member], models[d.member]);
            d
        });
        for ((m, &i), &model) in solution.members.iter_mut().zip(&indices).zip(&models) {
            m.index = i;
            m.model = model;
        }
        if self.sessions.len() > 1 {
            solution.models = self
                .models()
                .map(|m| m.path().display().to_string())
                .collect();
        }
        if time_limited {
            solution.status = "time limit";
        }
        if options.finish {
            let deadline = options.time_limit.map(|d| started + d);
            let done = finish(
                &instance.grid,
                problem.fields(),
                &instance.goals,
                &runs,
                max_steps,
                deadline,
            );
            if let Some(done) = done {
                chosen = done.member;
                solution.finished(&instance.goals, done, indices[chosen]);
            }
        }
        if let Err(v) = validate(
            &instance.grid,
            &instance.starts,
            &instance.goals,
            &solution.positions(),
            solution.success,
        ) {
            return Err(Error::Runtime {
                message: format!(
                    "internal error: the plan of member {} fails validation: {v}",
                    solution.selected_member
                ),
                fix: "this is a bug in eph; please report it with the input".into(),
            });
        }
        Ok(Outcome {
            solution,
            members,
            models,
            runs,
            selected_run: chosen,
            max_steps,
            elapsed,
            profile,
            time_limited,
        })
    }

    /// Runs one member of model `model` again with an observer (for traces and recordings).
    /// Members are deterministic, so this replays exactly the episode the solve produced.
    pub fn replay(
        &self,
        problem: &Problem,
        model: usize,
        member: &MemberConfig,
        max_steps: usize,
        observer: &mut dyn StepObserver,
    ) -> Result<MemberRun> {
        let Some(sessions) = self.sessions.get(model) else {
            return Err(Error::usage(
                format!(
                    "model {model} does not exist: the planner has {}",
                    self.sessions.len()
                ),
                "replay a model of Outcome::models",
            ));
        };
        if self.backend == Backend::Native {
            let mut policy =
                crate::network::native::NativePolicy::new(sessions.native()?, problem.fields());
            return run_member(
                problem.instance(),
                problem.fields(),
                member,
                max_steps,
                &mut policy,
                observer,
            );
        }
        let mut session = sessions.get()?;
        let mut policy = session.policy();
        run_member(
            problem.instance(),
            problem.fields(),
            member,
            max_steps,
            &mut policy,
            observer,
        )
    }
}
