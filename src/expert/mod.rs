//! Centralised experts: fast, complete-in-practice MAPF planners that label states for
//! imitation learning (training a default model) and serve as a quality baseline in benchmarks.

pub mod lacam;
pub mod pibt;

pub use pibt::Pibt;
