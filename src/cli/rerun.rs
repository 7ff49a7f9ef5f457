//! The `--rerun*` flags of a solve. They exist in every build; in one built without the cargo
//! feature `rerun` they fail with a clear message instead of being ignored.

use std::path::PathBuf;

use eph::planner::{Outcome, Planner, Problem};
use eph::Result;

/// Rerun recordings of the solve (see `src/record/rerun.rs` for what is logged).
#[derive(Debug, clap::Args)]
#[command(next_help_heading = "Rerun recordings")]
pub struct RerunArgs {
    /// Save a Rerun recording of the solve here (open it with `rerun FILE.rrd`).
    #[arg(long = "rerun", value_name = "FILE.rrd")]
    pub file: Option<PathBuf>,

    /// Stream the recording to a running Rerun viewer (default rerun+http://127.0.0.1:9876/proxy).
    #[arg(
        long = "rerun-connect",
        value_name = "URL",
        num_args = 0..=1,
        default_missing_value = "rerun+http://127.0.0.1:9876/proxy"
    )]
    pub connect: Option<String>,

    /// Start a Rerun viewer (`rerun` on PATH) and stream the recording to it.
    #[arg(long = "rerun-spawn")]
    pub spawn: bool,

    /// Which members to record: best (the selected member) or all (every member, each under its
    /// own entity path `members/<k>_<config>`).
    #[arg(
        long = "rerun-members",
        value_enum,
        default_value = "best",
        value_name = "WHICH"
    )]
    pub members: RerunMembers,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RerunMembers {
    Best,
    All,
}

impl RerunArgs {
    /// Whether any recording was asked for.
    pub fn wanted(&self) -> bool {
        self.file.is_some() || self.connect.is_some() || self.spawn
    }

    #[cfg(feature = "rerun")]
    fn sinks(&self) -> Result<Vec<eph::record::rerun::Sink>> {
        use eph::record::rerun::Sink;
        let mut sinks = Vec::new();
        if let Some(p) = &self.file {
            sinks.push(Sink::File(p.clone()));
        }
        if let Some(u) = &self.connect {
            sinks.push(Sink::Connect(u.clone()));
        }
        if self.spawn {
            sinks.push(Sink::Spawn);
        }
        for s in &sinks {
            s.check()?;
        }
        Ok(sinks)
    }

    /// Checks the flags before the solve.
    pub fn check(&self) -> Result<()> {
        #[cfg(feature = "rerun")]
        {
            self.sinks().map(|_| ())
        }
        #[cfg(not(feature = "rerun"))]
        {
            if self.wanted() {
                return Err(eph::Error::usage(
                    "--rerun, --rerun-connect and --rerun-spawn need Rerun support, and this eph-solve was built without it (cargo feature `rerun` is off)",
                    "rebuild with the default features (`cargo build --release`), or use --trace FILE.json",
                ));
            }
            Ok(())
        }
    }
}

/// Replays and records the solve as asked, and reports what it cost on stderr.
#[cfg(feature = "rerun")]
pub fn record(
    args: &RerunArgs,
    planner: &Planner,
    problem: &Problem,
    outcome: &Outcome,
) -> Result<()> {
    use eph::record::rerun::{record_solve, Members};
    let which = match args.members {
        RerunMembers::Best => Members::Best,
        RerunMembers::All => Members::All,
    };
    let report = record_solve(planner, problem, outcome, &args.sinks()?, which)?;
    let steps: usize = report.members.iter().map(|m| m.steps).sum();
    let logging: f64 = report.members.iter().map(|m| m.logging.as_secs_f64()).sum();
    let files: Vec<String> = report
        .files
        .iter()
        .map(|(p, n)| format!(" to {} ({:.2} MB)", p.display(), *n as f64 / 1e6))
        .collect();
    eprintln!(
        "rerun: recorded {} member(s), {steps} steps, recording id {}{}; {:.2}s to record (from the solve's step logs), of which {:.3}s logging ({:.1} us/step)",
        report.members.len(),
        report.recording_id,
        files.join(","),
        report.elapsed.as_secs_f64(),
        logging,
        logging * 1e6 / steps.max(1) as f64,
    );
    Ok(())
}

#[cfg(not(feature = "rerun"))]
pub fn record(
    args: &RerunArgs,
    _planner: &Planner,
    _problem: &Problem,
    _outcome: &Outcome,
) -> Result<()> {
    args.check()
}
