//! The baseline a learned policy has to beat: our LaCAM expert alone, no network. It runs the
//! `--finish` search (the same limits: node budget, fresh tie-breakers, the swap operation, seed
//! 0) from t = 0, checks every plan with the independent validator, and prints one line per
//! instance and a summary in the benchmark runner's terms (failures count at the cap).
//!
//! ```text
//! cargo run --release --no-default-features --example lacam_alone -- TESTSET.json
//! cargo run --release --no-default-features --example lacam_alone -- FILE.scen N
//! ```
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use eph::ensemble::finish;
use eph::expert::lacam::lacam;
use eph::instance::{Instance, Source, TestSet};
use eph::planner::Problem;
use eph::solution::{agent_paths, sum_of_costs, validate::validate};

fn main() {
    match run() {
        Ok(()) => {}
        // The reader stopped reading (`| head`): like ripgrep, stop quietly.
        Err(eph::Error::Write { source, .. })
            if source.kind() == std::io::ErrorKind::BrokenPipe => {}
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
}

fn run() -> eph::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = |message: &str| {
        eph::Error::usage(
            message,
            "give TESTSET.json (an EPH test set) or FILE.scen N (the first N agents)",
        )
    };
    let instances: Vec<Instance> = match args.as_slice() {
        [path] if path.ends_with(".json") => {
            let set = TestSet::load(path.as_ref())?;
            (0..set.len())
                .map(|k| set.instance(k))
                .collect::<Result<_, _>>()?
        }
        [path, n] if path.ends_with(".scen") => {
            let n = n
                .parse()
                .map_err(|_| usage(&format!("agent count {n:?} is not a whole number")))?;
            let source = Source::Scen {
                path: PathBuf::from(path),
                agents: Some(n),
                map: None,
            };
            vec![source.load()?]
        }
        _ => {
            return Err(usage(
                "expected one test-set file or a scen file and an agent count",
            ))
        }
    };
    // Written, not println!, which panics when the pipe closes.
    let mut out = std::io::stdout().lock();
    let mut say =
        |line: String| writeln!(out, "{line}").map_err(|e| eph::Error::write("stdout", e));
    let total = instances.len();
    let (mut solved, mut steps, mut bounds) = (0usize, 0usize, 0usize);
    for instance in instances {
        let name = instance.name.clone();
        let cap = instance.step_cap().ok_or_else(|| {
            usage(&format!(
                "{name}: no step cap for this map kind (the reference has none)"
            ))
        })?;
        let problem = Problem::new(instance)?;
        let i = problem.instance();
        let started = Instant::now();
        let plan = lacam(
            &i.grid,
            problem.fields(),
            &i.starts,
            &i.goals,
            &finish::limits(i.goals.len(), None),
        )
        // A plan of plan.len() - 1 steps; one longer than the cap is a failure, as in a solve.
        .filter(|plan| plan.len() - 1 <= cap);
        let seconds = started.elapsed().as_secs_f64();
        let lb = problem.makespan_lower_bound() as usize;
        bounds += lb;
        match plan {
            Some(plan) => {
                let paths = agent_paths(&plan);
                if let Err(v) = validate(&i.grid, &i.starts, &i.goals, &paths, true) {
                    return Err(eph::Error::instance(
                        format!("{name}: LaCAM's plan fails the validator: {v}"),
                        "report this as a bug in src/expert/lacam.rs",
                    ));
                }
                solved += 1;
                let planned = plan.len() - 1;
                steps += planned;
                let soc = sum_of_costs(&paths, &i.goals);
                say(format!(
                    "{name}: solved in {planned} steps (lower bound {lb}), sum of costs {soc}, {seconds:.3}s"
                ))?;
            }
            None => {
                steps += cap;
                say(format!(
                    "{name}: not solved within the cap {cap} ({seconds:.3}s)"
                ))?;
            }
        }
    }
    let n = total.max(1) as f64;
    say(format!(
        "{total} instance(s): {:.0}% solved, mean episode length {:.2} (failures at the cap), mean lower bound {:.2}",
        100.0 * solved as f64 / n,
        steps as f64 / n,
        bounds as f64 / n
    ))
}
