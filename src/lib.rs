//! # eph — an inference engine for EPH learned multi-agent path finding
//!
//! The data path, one module each:
//! instance (files, generators) → observe (6×9×9 views) → network (ONNX policy) →
//! strategies (A*, conflict resolution, escape policy) → step (one environment step) →
//! ensemble (members, selection) → solution (paths, validation) → record (step observers).

pub mod bench;
pub mod ensemble;
pub mod error;
pub mod grid;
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
