//! The network: from observations to Q-values, the hidden state carried across steps, and the
//! selective-communication mask (spec §3). The graph itself lives in an ONNX file (see
//! `models/README.md` for the contract); this module is the glue the contract asks of Rust.

pub mod native;
pub mod onnx;
pub mod passes;
pub mod runtime;
pub mod set;

use crate::error::Result;
use crate::grid::{Action, Grid, Pos};
use crate::observe::Occupancy;

pub use onnx::{OnnxModel, OnnxPolicy, OnnxSession, PooledSession, SessionPool};
pub use passes::Passes;

pub use crate::strategies::argmax;
/// Q-values of the five actions, in network order.
pub use crate::strategies::resolve::QRow as QValues;

/// What a policy sees at one step.
pub struct StepInput<'a> {
    pub grid: &'a Grid,
    /// `N × 6 × 9 × 9` observations.
    pub obs: &'a [f32],
    /// The action fed back as `last_act` (None = the all-zero one-hot of the first step).
    pub last_act: &'a [Option<Action>],
    pub pos: &'a [Pos],
    /// Must hold `pos`.
    pub occupancy: &'a Occupancy,
}

/// What a policy returns for one step.
#[derive(Clone, Debug, Default)]
pub struct NetOutput {
    /// Final Q-values per agent, after communication.
    pub q: Vec<QValues>,
    /// `argmax(q)` per agent.
    pub greedy: Vec<Action>,
    /// True entries `(i, j)` of the communication mask ("i needs j"), in row-major order.
    pub comm_pairs: Vec<(u32, u32)>,
}

/// A recurrent Q-network over all agents of one episode.
pub trait Policy {
    /// Starts a new episode of `num_agents` agents (hidden state back to zeros).
    fn reset(&mut self, num_agents: usize);
    /// One network step; updates the hidden state.
    fn step(&mut self, input: &StepInput<'_>, out: &mut NetOutput) -> Result<()>;
}
