//! The ensemble: every member rolls out, and the result is chosen exactly as the reference does
//! (spec §6).
//!
//! Two drivers give the same selection:
//! - [`Backend::Native`] (default): members advance in **lockstep**, one step at a time together,
//!   and one batched native network step serves all live members (identical work is shared, see
//!   `network::native`). After the first step `t` at which some member has succeeded, the
//!   selection is decided (the lowest index among the members that succeeded at `t`: every other
//!   member could only succeed later), so the others stop there and are reported as
//!   [`Cut::NotNeeded`] with their state after `t` steps. `full` keeps every member running to its
//!   own end.
//! - [`Backend::Ort`]: every member rolls out independently on its own ONNX Runtime session, in
//!   parallel (the original engine, kept as a reference and for networks the native engine does
//!   not support); always the full ensemble.
//!
//! An ensemble may span several models ([`Seat`]: which model runs which decision loop), e.g.
//! one trained network exported with different conflict priorities. The selection is the same
//! rule over all seats in order, so with one model it is exactly the reference's. In lockstep,
//! models that differ only in the state-value head share one evaluator (bit-exact, see
//! `NativeNet::share_trunk`).

pub mod config;
pub mod finish;
pub mod member;

use std::sync::Arc;
use std::time::{Duration, Instant};

use rayon::prelude::*;

pub use config::{tau_rho_grid, AepChoice, MemberConfig, Preset};
pub use member::{run_member, Cut, MemberRun, MemberState, Stopped};

use crate::error::{Error, Result};
use crate::instance::Instance;
use crate::network::native::{Evaluator, NativeNet, NetStats, Slot, CACHE_BYTES, LIST_CACHE_BYTES};
use crate::network::SessionPool;
use crate::observe::GoalFields;
use crate::record::NoObserver;

/// The reference's choice: the successful member with the fewest steps, ties to the lowest index;
/// member 0 when none succeeded (quirk Q9).
pub fn select(runs: &[MemberRun]) -> usize {
    best_success(runs.iter().enumerate()).unwrap_or(0)
}

/// The reference's rule over some of the runs, given as (index, run): the successful one with
/// the fewest steps, ties to the lowest index; None if none succeeded.
pub fn best_success<'a>(runs: impl Iterator<Item = (usize, &'a MemberRun)>) -> Option<usize> {
    runs.filter(|(_, r)| r.success)
        .min_by_key(|&(i, r)| (r.steps, i))
        .map(|(i, _)| i)
}

/// One member of an ensemble over one or more models: the model (an index into the model list
/// the ensemble runs with) and the decision loop it drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Seat {
    pub model: usize,
    pub config: MemberConfig,
}

impl Seat {
    /// Every member of `members` on every model, model-major: all of model 0's members first,
    /// so that selection ties go to the first model (with one model: the reference's order).
    pub fn all(models: usize, members: &[MemberConfig]) -> Vec<Seat> {
        (0..models)
            .flat_map(|model| members.iter().map(move |&config| Seat { model, config }))
            .collect()
    }
}

/// Which engine computes the network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// The native engine with shared work, lockstep ensemble and early stop.
    #[default]
    Native,
    /// One ONNX Runtime `Run` per member and step, members independent (full ensemble).
    Ort,
}

/// How an ensemble runs.
#[derive(Clone, Debug)]
pub struct EnsembleOptions {
    /// Step cap of every member.
    pub max_steps: usize,
    /// Worker threads (None = rayon's global pool, i.e. all cores).
    pub threads: Option<usize>,
    /// Run every member to its own end (no lockstep early stop).
    pub full: bool,
    /// Early stop per model: a model's members stop at that model's own first success, not at
    /// everyone's, so each model's own selection is known as well as the union's (same union
    /// result; costs about what each model alone would). Ignored with `full`.
    pub per_model: bool,
    /// Stop all members when this much time has passed (members then carry [`Cut::TimeLimit`]).
    pub time_limit: Option<Duration>,
    pub backend: Backend,
    /// Keep every member's steps in its run ([`MemberRun::log`]).
    pub log_steps: bool,
}

impl EnsembleOptions {
    /// Defaults: all cores, early stop, no time limit, native backend.
    pub fn new(max_steps: usize) -> EnsembleOptions {
        EnsembleOptions {
            max_steps,
            threads: None,
            full: false,
            per_model: false,
            time_limit: None,
            backend: Backend::Native,
            log_steps: false,
        }
    }
}

/// Where the time of a solve went (seconds, summed over members where they ran in parallel).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Profile {
    /// Wall time of the whole ensemble.
    pub wall: f64,
    /// In the network (wall time of the batched steps; summed per member for ort).
    pub network: f64,
    /// In the decision loops of the members (A*, resolution, AEP, bookkeeping), summed.
    pub strategies: f64,
    /// Parts of `strategies`: guidance (window test + A*), first resolution, AEP (A* + second
    /// resolution); the rest of `strategies` is bookkeeping (moves, trajectory, occupancy).
    pub step: crate::step::StepSeconds,
    /// Network work counters (native backend).
    pub net: NetStats,
}

/// Runs every member of one model and returns the runs in member order. Results do not depend
/// on the thread count.
pub fn run_all(
    instance: &Instance,
    fields: &GoalFields,
    sessions: &SessionPool,
    members: &[MemberConfig],
    options: &EnsembleOptions,
) -> Result<Vec<MemberRun>> {
    let seats = Seat::all(1, members);
    run_all_profiled(instance, fields, &[sessions], &seats, options).map(|(r, _)| r)
}

/// Runs every seat (`seat.model` indexes `models`) and returns the runs in seat order, with
/// where the time went. In lockstep the members of all models advance together, so the first
/// success on any model stops every other member.
pub fn run_all_profiled(
    instance: &Instance,
    fields: &GoalFields,
    models: &[&SessionPool],
    seats: &[Seat],
    options: &EnsembleOptions,
) -> Result<(Vec<MemberRun>, Profile)> {
    if let Some(s) = seats.iter().find(|s| s.model >= models.len()) {
        return Err(Error::usage(
            format!(
                "an ensemble seat names model {} but only {} model(s) are loaded",
                s.model,
                models.len()
            ),
            "build seats with Seat::all over the loaded models",
        ));
    }
    let started = Instant::now();
    let work = || -> Result<(Vec<MemberRun>, Profile)> {
        match options.backend {
            Backend::Native => lockstep(instance, fields, models, seats, options),
            Backend::Ort => independent(instance, fields, models, seats, options),
        }
    };
    let mut out = with_threads(options.threads, work)?;
    out.1.wall = started.elapsed().as_secs_f64();
    Ok(out)
}

/// The most worker threads a pool may have. Far above any core count we run on, and low
/// enough that a typo (`--threads 99999`) is an error, not minutes of thread start-up and one
/// set of network buffers per thread.
pub const MAX_THREADS: usize = 1024;

/// Checks a thread count: `None` (all cores) or 1 to [`MAX_THREADS`].
pub fn check_threads(threads: Option<usize>) -> Result<()> {
    match threads {
        Some(0) => Err(Error::usage(
            "the thread count must be at least 1",
            "omit --threads to use all cores",
        )),
        Some(t) if t > MAX_THREADS => Err(Error::usage(
            format!("--threads {t} is more than the limit of {MAX_THREADS}"),
            "give at most the machine's core count (results do not depend on it)",
        )),
        _ => Ok(()),
    }
}

/// Runs `work` on a pool of `threads` workers (None = rayon's global pool, all cores); a count
/// over [`MAX_THREADS`] is an error ([`check_threads`]), 0 runs on one.
pub fn with_threads<T: Send>(
    threads: Option<usize>,
    work: impl FnOnce() -> Result<T> + Send,
) -> Result<T> {
    check_threads(threads.map(|t| t.max(1)))?;
    match threads {
        None => work(),
        Some(t) => rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| {
                Error::usage(
                    format!("cannot start {t} threads: {e}"),
                    "use fewer --threads",
                )
            })?
            .install(work),
    }
}

fn lockstep(
    instance: &Instance,
    fields: &GoalFields,
    models: &[&SessionPool],
    seats: &[Seat],
    options: &EnsembleOptions,
) -> Result<(Vec<MemberRun>, Profile)> {
    let started = Instant::now();
    let deadline = options.time_limit.map(|d| started + d);
    let (mut evals, head_of) = evaluators(models)?;
    let mut states: Vec<MemberState> = seats
        .iter()
        .map(|seat| {
            let mut s = MemberState::new(instance, fields, &seat.config, options.max_steps);
            if options.log_steps {
                s.keep_log();
            }
            s
        })
        .collect();
    let mut profile = Profile::default();
    loop {
        if !states.iter().any(MemberState::live) {
            break;
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            for s in states.iter_mut().filter(|s| s.live()) {
                s.cut(Cut::TimeLimit);
            }
            break;
        }
        let t0 = Instant::now();
        for (g, eval) in evals.iter_mut().enumerate() {
            let mut slots: Vec<Slot> = states
                .iter_mut()
                .zip(seats)
                .filter(|(s, seat)| head_of[seat.model].0 == g && s.live())
                .map(|(s, seat)| {
                    let (pos, occupancy, last_act, hidden, out) = s.batch_parts();
                    Slot {
                        pos,
                        occupancy,
                        last_act,
                        hidden,
                        out,
                        head: head_of[seat.model].1,
                    }
                })
                .collect();
            if !slots.is_empty() {
                eval.step(&instance.grid, fields, &mut slots)?;
            }
        }
        profile.network += t0.elapsed().as_secs_f64();
        states
            .par_iter_mut()
            .filter(|s| s.live())
            .for_each(|s| s.advance(&mut NoObserver));
        if !options.full {
            // Anyone who succeeded did so at this step (else the loop had ended earlier, or,
            // per model, that model's members had stopped).
            let decide = |states: &mut [MemberState], model: Option<usize>| {
                let of = |k: usize| model.is_none_or(|m| seats[k].model == m);
                let winner = (0..states.len()).find(|&k| of(k) && states[k].succeeded())?;
                let t = states[winner].steps();
                for (k, s) in states.iter_mut().enumerate() {
                    if of(k) && s.live() {
                        s.cut(Cut::NotNeeded {
                            decided_at: t,
                            by_member: winner,
                        });
                    }
                }
                Some(())
            };
            if options.per_model {
                // Only models still running can have been decided at this step.
                for m in 0..models.len() {
                    if (0..states.len()).any(|k| seats[k].model == m && states[k].live()) {
                        decide(&mut states, Some(m));
                    }
                }
            } else if decide(&mut states, None).is_some() {
                break;
            }
        }
    }
    profile.strategies = states.iter().map(|s| s.strategy_seconds).sum();
    for s in &states {
        let t = s.step_seconds();
        profile.step.guidance += t.guidance;
        profile.step.resolution += t.resolution;
        profile.step.aep += t.aep;
    }
    for eval in &evals {
        profile.net.add(&eval.stats);
    }
    Ok((
        states.into_iter().map(MemberState::finish).collect(),
        profile,
    ))
}

/// Where a model's members are evaluated: (evaluator, state head).
type HeadOf = (usize, usize);

/// One evaluator per group of models that differ only in the state-value head (one trained
/// network exported with several conflict priorities, like the shipped list), and for each model
/// its (evaluator, head). A group computes and caches its shared work once for all its models,
/// with results bit for bit those of the models alone ([`NativeNet::share_trunk`]); its cache
/// budget is the sum of its models' ([`model_cache_budget`]).
fn evaluators(models: &[&SessionPool]) -> Result<(Vec<Evaluator>, Vec<HeadOf>)> {
    let nets: Vec<Arc<NativeNet>> = models.iter().map(|m| m.native()).collect::<Result<_>>()?;
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut head_of = Vec::with_capacity(nets.len());
    for (k, net) in nets.iter().enumerate() {
        match groups.iter().position(|g| nets[g[0]].same_trunk(net)) {
            Some(g) => {
                head_of.push((g, groups[g].len()));
                groups[g].push(k);
            }
            None => {
                head_of.push((groups.len(), 0));
                groups.push(vec![k]);
            }
        }
    }
    let evals = groups
        .iter()
        .map(|g| {
            let net = match g.as_slice() {
                [k] => nets[*k].clone(),
                _ => {
                    let members: Vec<&NativeNet> = g.iter().map(|&k| &*nets[k]).collect();
                    // Grouped by `same_trunk` above, so no second comparison.
                    Arc::new(NativeNet::merge_heads(&members))
                }
            };
            Evaluator::new(net)
                .with_cache_budget(model_cache_budget(nets.len()).saturating_mul(g.len()))
        })
        .collect();
    Ok((evals, head_of))
}

/// Each model's cache budget in a solve of `models` models: [`CACHE_BYTES`], or an equal part of
/// [`LIST_CACHE_BYTES`] when the list is longer. Outputs do not depend on it.
fn model_cache_budget(models: usize) -> usize {
    CACHE_BYTES.min(LIST_CACHE_BYTES / models.max(1))
}

fn independent(
    instance: &Instance,
    fields: &GoalFields,
    models: &[&SessionPool],
    seats: &[Seat],
    options: &EnsembleOptions,
) -> Result<(Vec<MemberRun>, Profile)> {
    let started = Instant::now();
    let deadline = options.time_limit.map(|d| started + d);
    let runs: Vec<(MemberRun, f64, f64)> = seats
        .par_iter()
        .map(|seat| {
            let mut session = models[seat.model].get()?;
            let mut policy = session.policy();
            let mut state = MemberState::new(instance, fields, &seat.config, options.max_steps);
            if options.log_steps {
                state.keep_log();
            }
            use crate::network::Policy;
            policy.reset(instance.num_agents());
            let mut net = 0.0;
            while state.live() {
                if deadline.is_some_and(|d| Instant::now() >= d) {
                    state.cut(Cut::TimeLimit);
                    break;
                }
                let t0 = Instant::now();
                state.network_step(&mut policy)?;
                net += t0.elapsed().as_secs_f64();
                state.advance(&mut NoObserver);
            }
            let strategies = state.strategy_seconds;
            Ok((state.finish(), net, strategies))
        })
        .collect::<Result<_>>()?;
    let profile = Profile {
        network: runs.iter().map(|r| r.1).sum(),
        strategies: runs.iter().map(|r| r.2).sum(),
        ..Profile::default()
    };
    Ok((runs.into_iter().map(|r| r.0).collect(), profile))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(success: bool, steps: usize) -> MemberRun {
        MemberRun {
            success,
            steps,
            num_comm: 0,
            arrived: 0,
            trajectory: Vec::new(),
            stopped: None,
            cut: None,
            log: None,
        }
    }

    #[test]
    fn a_long_list_shares_one_cache_budget() {
        // Up to eight models each keep the full budget (the eight-file list runs as before);
        // twelve share the list's cap.
        for n in [1, 4, 8] {
            assert_eq!(model_cache_budget(n), CACHE_BYTES);
        }
        assert_eq!(
            model_cache_budget(12) * 12,
            LIST_CACHE_BYTES - LIST_CACHE_BYTES % 12
        );
        assert!(model_cache_budget(12) < CACHE_BYTES);
    }

    #[test]
    fn selection_follows_the_reference() {
        assert_eq!(select(&[run(false, 256), run(false, 256)]), 0);
        assert_eq!(
            select(&[run(false, 10), run(true, 63), run(true, 63), run(true, 70)]),
            1
        );
        assert_eq!(select(&[run(true, 80), run(false, 5), run(true, 63)]), 2);
    }
}
