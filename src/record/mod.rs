//! Step observers: the solver reports every step to a [`StepObserver`], so traces and recorders
//! are plug-ins and the decision loop knows nothing about files or viewers: [`trace`] (JSON),
//! [`log`] (owned copies kept by the solve, replayed into the others later) and, with the cargo
//! feature `rerun` (on by default), `rerun` (Rerun recordings).

pub mod log;
#[cfg(feature = "rerun")]
pub mod rerun;
pub mod trace;

use serde::Serialize;

use crate::grid::{Action, Pos};
use crate::network::QValues;

/// Why an agent made the move it made at one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// The network's argmax survived every check.
    Network,
    /// Hybrid expert guidance replaced the network's action with the A* step.
    AstarGuidance,
    /// Conflict resolution (static masking, swap or vertex conflict) re-chose the action.
    Rechosen,
    /// The advanced escape policy chose the move.
    Escape,
    /// A safety-net rule sent the agent back to its cell (obstacle, swap, shared cell).
    ForcedStay,
}

/// Everything that happened at step `t` (from `positions` to `next`).
#[derive(Debug)]
pub struct StepRecord<'a> {
    pub t: usize,
    pub positions: &'a [Pos],
    /// The network's Q-values, before any masking.
    pub q_values: &'a [QValues],
    pub greedy_actions: &'a [Action],
    /// `last_act` as the network received it at this step (None = zeros).
    pub last_act_in: &'a [Option<Action>],
    /// The action stored for the next step's `last_act` (reference quirk Q8).
    pub last_act_out: &'a [Action],
    pub executed_moves: &'a [Action],
    pub next: &'a [Pos],
    pub reasons: &'a [Reason],
    /// True entries `(i, j)` of the communication mask.
    pub comm_pairs: &'a [(u32, u32)],
    /// Conflicts settled this step (re-choices in resolution).
    pub conflicts: usize,
    /// Agents the escape policy handled this step.
    pub escapes: usize,
}

/// A step the member could not complete (see `ensemble::Stopped`): what the network said there.
#[derive(Debug)]
pub struct StoppedRecord<'a> {
    pub t: usize,
    pub positions: &'a [Pos],
    pub q_values: &'a [QValues],
    pub greedy_actions: &'a [Action],
    pub last_act_in: &'a [Option<Action>],
    pub reason: &'a str,
}

/// Receives the steps of one episode.
pub trait StepObserver {
    fn on_step(&mut self, _step: &StepRecord<'_>) {}
    /// The member ended at a step it could not complete; no `on_step` follows.
    fn on_stopped(&mut self, _stop: &StoppedRecord<'_>) {}
}

/// Observes nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;

impl StepObserver for NoObserver {}
