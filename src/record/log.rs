//! An in-memory [`StepObserver`] that keeps owned copies of every step, so a recorder can be fed
//! a member's episode after the solve without running the member again.
//!
//! The ensemble logs every member while it runs (the selected one is only known at the end);
//! replaying the log costs a copy per step instead of a second network rollout.

use super::{Reason, StepObserver, StepRecord, StoppedRecord};
use crate::grid::{Action, Pos};
use crate::network::QValues;

#[derive(Clone, Debug)]
struct Step {
    t: usize,
    positions: Vec<Pos>,
    q_values: Vec<QValues>,
    greedy_actions: Vec<Action>,
    last_act_in: Vec<Option<Action>>,
    last_act_out: Vec<Action>,
    executed_moves: Vec<Action>,
    next: Vec<Pos>,
    reasons: Vec<Reason>,
    comm_pairs: Vec<(u32, u32)>,
    conflicts: usize,
    escapes: usize,
}

#[derive(Clone, Debug)]
struct Stop {
    t: usize,
    positions: Vec<Pos>,
    q_values: Vec<QValues>,
    greedy_actions: Vec<Action>,
    last_act_in: Vec<Option<Action>>,
    reason: String,
}

/// Every step of one member's episode, owned.
#[derive(Clone, Debug, Default)]
pub struct StepLog {
    steps: Vec<Step>,
    stop: Option<Stop>,
}

impl StepLog {
    /// Steps held.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Reports the logged episode to `observer`, exactly as the member reported it.
    pub fn replay(&self, observer: &mut dyn StepObserver) {
        for s in &self.steps {
            observer.on_step(&StepRecord {
                t: s.t,
                positions: &s.positions,
                q_values: &s.q_values,
                greedy_actions: &s.greedy_actions,
                last_act_in: &s.last_act_in,
                last_act_out: &s.last_act_out,
                executed_moves: &s.executed_moves,
                next: &s.next,
                reasons: &s.reasons,
                comm_pairs: &s.comm_pairs,
                conflicts: s.conflicts,
                escapes: s.escapes,
            });
        }
        if let Some(s) = &self.stop {
            observer.on_stopped(&StoppedRecord {
                t: s.t,
                positions: &s.positions,
                q_values: &s.q_values,
                greedy_actions: &s.greedy_actions,
                last_act_in: &s.last_act_in,
                reason: &s.reason,
            });
        }
    }

    /// Bytes one logged step of `agents` agents takes, about (for memory checks).
    pub fn bytes_per_step(agents: usize) -> usize {
        agents * (2 * std::mem::size_of::<Pos>() + std::mem::size_of::<QValues>() + 8) + 16 * agents
        // comm pairs, typical
    }
}

impl StepObserver for StepLog {
    fn on_step(&mut self, s: &StepRecord<'_>) {
        self.steps.push(Step {
            t: s.t,
            positions: s.positions.to_vec(),
            q_values: s.q_values.to_vec(),
            greedy_actions: s.greedy_actions.to_vec(),
            last_act_in: s.last_act_in.to_vec(),
            last_act_out: s.last_act_out.to_vec(),
            executed_moves: s.executed_moves.to_vec(),
            next: s.next.to_vec(),
            reasons: s.reasons.to_vec(),
            comm_pairs: s.comm_pairs.to_vec(),
            conflicts: s.conflicts,
            escapes: s.escapes,
        });
    }

    fn on_stopped(&mut self, s: &StoppedRecord<'_>) {
        self.stop = Some(Stop {
            t: s.t,
            positions: s.positions.to_vec(),
            q_values: s.q_values.to_vec(),
            greedy_actions: s.greedy_actions.to_vec(),
            last_act_in: s.last_act_in.to_vec(),
            reason: s.reason.to_string(),
        });
    }
}

/// Forwards every step to two observers.
pub struct Tee<'a, 'b>(pub &'a mut dyn StepObserver, pub &'b mut dyn StepObserver);

impl StepObserver for Tee<'_, '_> {
    fn on_step(&mut self, s: &StepRecord<'_>) {
        self.0.on_step(s);
        self.1.on_step(s);
    }

    fn on_stopped(&mut self, s: &StoppedRecord<'_>) {
        self.0.on_stopped(s);
        self.1.on_stopped(s);
    }
}
