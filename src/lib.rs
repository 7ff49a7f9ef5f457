//! # eph — an inference engine for EPH learned multi-agent path finding
//!
//! eph plans collision-free paths for many agents on a 4-connected grid with the learned EPH
//! policy (Ensembling Prioritized Hybrid Policies): an ONNX network proposes moves, Q-priority
//! conflict resolution, A\* guidance and an escape policy make them safe, and an ensemble of
//! such strategies picks the best rollout. The command-line tool is `eph-solve`; this page is
//! about the library.
//!
//! ## Embedding eph
//!
//! Load a model once, describe a problem (from files or in memory), and solve it as often as
//! needed. This is `examples/embed.rs` (`cargo run --example embed`): a custom warehouse built
//! in memory, solved, then re-planned from where the robots are.
//!
//! ```
#![doc = include_str!("../examples/embed.rs")]
//! ```
//!
//! ## The API, in one place: [`planner`]
//!
//! - [`planner::Problem`]: a checked instance plus its per-goal data (one BFS field per goal),
//!   built [from files](planner::Problem::load) (MovingAI `.map`/`.scen`, EPH test sets, see
//!   [`instance::Source`]) or [in memory](planner::Problem::from_grid) from a [`Grid`] and
//!   starts/goals as [`Pos`] (`(row, col)`, row 0 at the top; agent order matters).
//!   [`Problem::with_starts`](planner::Problem::with_starts) re-plans from new positions
//!   without recomputing the per-goal data.
//! - [`planner::Planner`]: a loaded, contract-checked ONNX model plus a pool of ONNX Runtime
//!   sessions; load it once and call [`solve`](planner::Planner::solve) as often as you like,
//!   from one thread or several (it is `Send + Sync`; share it with an `Arc`).
//! - [`planner::SolveOptions`]: the ensemble ([`ensemble::Preset`] or your own
//!   [`ensemble::MemberConfig`]s), one member only, the step cap, the worker threads, and
//!   whether LaCAM finishes a plan that every member failed, or shortens the ensemble's
//!   ([`ensemble::finish`], opt-in).
//!   [`Planner::check`](planner::Planner::check) validates options without solving.
//! - [`planner::Outcome`]: the validated [`solution::Solution`] (paths, makespan, sum of costs,
//!   the selected member, and for a failure its [`solution::diagnose`] diagnosis) and every
//!   member's [`ensemble::MemberRun`] (success, steps, communication count, why it stopped
//!   early).
//! - [`Planner::replay`](planner::Planner::replay) re-runs one member with a
//!   [`record::StepObserver`] that sees every step (positions, Q-values, moves and why each
//!   agent made them); [`record::trace::Trace`] is the observer behind `eph-solve --trace`.
//!   With [`SolveOptions::log_steps`](planner::SolveOptions::log_steps) the solve keeps every
//!   member's steps instead ([`record::log::StepLog`]), so no second rollout is needed.
//! - [`imitation`]: the grid side of training (rollouts through the real decision loop, expert
//!   labels, the on-disk training set behind `eph-solve collect` and `models/train.py`).
//!
//! ## Guarantees
//!
//! - **Errors, not panics.** Every failure is an [`Error`]: [`Error::Io`] / [`Error::Write`]
//!   (files), [`Error::Parse`] (malformed input, with file, line and column in
//!   [`error::Location`]), [`Error::Instance`] (starts/goals off the map, on obstacles,
//!   duplicated, unreachable; problems too large for memory), [`Error::Usage`] (options that do
//!   not fit together), [`Error::Model`] (not ONNX, or breaks the contract in
//!   `models/README.md`), [`Error::Runtime`] (ONNX Runtime missing, too old or failing). Each
//!   message says what, where and how to fix it. `eph-solve` exits with 2 for the first five and
//!   3 for the last two (1: solved by no member, 0: solved).
//! - **Valid plans only.** Every returned plan has passed the independent validator
//!   ([`solution::validate`]): no vertex or swap conflicts, unit moves, starts respected and,
//!   when `success` is true, every agent on its goal at the end.
//! - **Deterministic.** The same problem and options give the same solution, byte for byte,
//!   for any thread count and across runs and processes.
//! - **Bounded.** Inputs are size-checked before allocation (maps up to
//!   [`instance::movingai::MAX_MAP_CELLS`] cells, files up to [`instance::MAX_INPUT_BYTES`], per-goal
//!   fields and trajectories up to [`planner::MAX_MEMORY_BYTES`]); every member ends within
//!   its step cap, and a step the reference would never finish ends the member with a reason.
//!
//! ONNX Runtime (1.31 or newer) is loaded at run time from `$ORT_DYLIB_PATH`, else a
//! repository-local `.ort/`, else the `onnxruntime` package of `python3`
//! ([`network::runtime`]).
//!
//! ## Modules along the data path
//!
//! [`instance`] (files, generators) → [`observe`] (6×9×9 views) → [`network`] (ONNX policy) →
//! [`strategies`] (A\*, conflict resolution, escape policy) → [`step`] (one environment step) →
//! [`ensemble`] (members, selection, the opt-in LaCAM finish) → [`solution`] (paths, validation, diagnosis) →
//! [`record`] (step observers).

pub mod bench;
pub mod ensemble;
pub mod error;
pub mod expert;
pub mod grid;
pub mod imitation;
pub mod instance;
pub mod network;
pub mod observe;
pub mod planner;
pub mod record;
pub mod solution;
pub mod step;
pub mod strategies;

pub use error::{Error, Result};
pub use grid::{Action, Grid, Pos};
