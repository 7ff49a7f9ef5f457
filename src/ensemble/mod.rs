//! The ensemble: every member rolls out independently (in parallel, one ONNX session per worker
//! thread), and the result is chosen exactly as the reference does (spec §6).

pub mod config;
pub mod member;

use rayon::prelude::*;

pub use config::{tau_rho_grid, AepChoice, MemberConfig, Preset};
pub use member::{run_member, MemberRun, Stopped};

use crate::error::{Error, Result};
use crate::instance::Instance;
use crate::network::SessionPool;
use crate::observe::GoalFields;
use crate::record::NoObserver;

/// The reference's choice: the successful member with the fewest steps, ties to the lowest index;
/// member 0 when none succeeded (quirk Q9).
pub fn select(runs: &[MemberRun]) -> usize {
    runs.iter()
        .enumerate()
        .filter(|(_, r)| r.success)
        .min_by_key(|&(i, r)| (r.steps, i))
        .map_or(0, |(i, _)| i)
}

/// How an ensemble runs.
#[derive(Clone, Debug)]
pub struct EnsembleOptions {
    /// Step cap of every member.
    pub max_steps: usize,
    /// Worker threads (None = rayon's global pool, i.e. all cores).
    pub threads: Option<usize>,
}

/// Runs every member and returns the runs in member order. Results do not depend on the thread
/// count: members share nothing mutable (each borrows its own session from `sessions`).
pub fn run_all(
    instance: &Instance,
    fields: &GoalFields,
    sessions: &SessionPool,
    members: &[MemberConfig],
    options: &EnsembleOptions,
) -> Result<Vec<MemberRun>> {
    let work = || -> Result<Vec<MemberRun>> {
        members
            .par_iter()
            .map(|config| {
                let mut session = sessions.get()?;
                let mut policy = session.policy();
                run_member(
                    instance,
                    fields,
                    config,
                    options.max_steps,
                    &mut policy,
                    &mut NoObserver,
                )
            })
            .collect()
    };
    match options.threads {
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
        }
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
