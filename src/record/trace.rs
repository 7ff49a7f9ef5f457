//! The JSON trace of one episode (`eph-solve --trace`): per step the positions, the network's
//! Q-values before masking, greedy and executed moves, why each agent moved, and who talked.

use serde::Serialize;

use super::{Reason, StepObserver, StepRecord, StoppedRecord};

#[derive(Debug, Serialize)]
pub struct TraceStep {
    pub t: usize,
    /// `[row, col]` per agent before the step.
    pub positions: Vec<[i32; 2]>,
    pub q_values: Vec<[f32; 5]>,
    pub greedy_actions: Vec<u8>,
    pub executed_moves: Vec<u8>,
    pub reasons: Vec<Reason>,
    pub comm_pairs: Vec<[u32; 2]>,
}

/// The step a member could not complete.
#[derive(Debug, Serialize)]
pub struct TraceStop {
    pub t: usize,
    pub reason: String,
    pub positions: Vec<[i32; 2]>,
    pub q_values: Vec<[f32; 5]>,
    pub greedy_actions: Vec<u8>,
}

/// Collects every step in memory; serialise it with serde_json when the episode ends.
#[derive(Debug, Default, Serialize)]
pub struct Trace {
    pub steps: Vec<TraceStep>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopped: Option<TraceStop>,
}

impl StepObserver for Trace {
    fn on_stopped(&mut self, s: &StoppedRecord<'_>) {
        self.stopped = Some(TraceStop {
            t: s.t,
            reason: s.reason.to_string(),
            positions: s.positions.iter().map(|p| [p.row, p.col]).collect(),
            q_values: s.q_values.to_vec(),
            greedy_actions: s.greedy_actions.iter().map(|a| a.index() as u8).collect(),
        });
    }

    fn on_step(&mut self, s: &StepRecord<'_>) {
        self.steps.push(TraceStep {
            t: s.t,
            positions: s.positions.iter().map(|p| [p.row, p.col]).collect(),
            q_values: s.q_values.to_vec(),
            greedy_actions: s.greedy_actions.iter().map(|a| a.index() as u8).collect(),
            executed_moves: s.executed_moves.iter().map(|a| a.index() as u8).collect(),
            reasons: s.reasons.to_vec(),
            comm_pairs: s.comm_pairs.iter().map(|&(i, j)| [i, j]).collect(),
        });
    }
}
