//! `eph-solve`: the command-line front end.
//!
//! Without a subcommand it solves one instance (`eph-solve --model M.onnx --scen F.scen`);
//! subcommands: `inspect` (instance summary as JSON), `gen` (seeded instance generators),
//! `bench` (benchmark suites) and `collect` (imitation-learning data for `models/train.py`).
//!
//! Exit codes: 0 success (for a solve: every agent reached its goal); 1 a solve where no ensemble
//! member succeeded (output files are still written, with `"success": false`); 2 bad input or
//! usage (unreadable or malformed files, invalid instances, arguments that do not fit together;
//! clap's own argument errors also exit 2; nothing is written); 3 model or ONNX Runtime problems.
//! Errors are printed to stderr as `error: <message>` with a `fix:` line.

mod cli;

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "eph-solve",
    version,
    about = "EPH learned multi-agent path finding: inference engine and instance tools",
    subcommand_negates_reqs = true,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    solve: cli::solve::SolveArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print a JSON summary of one instance: size, free cells, agents, lower bounds.
    Inspect(cli::inspect::InspectArgs),
    /// Generate a seeded instance and write NAME.map + NAME.scen.
    Gen(cli::gen::GenArgs),
    /// Benchmark a suite (test sets or scen files): quality and speed per setting.
    Bench(cli::bench::BenchArgs),
    /// Roll out episodes and label them with the expert: training data for models/train.py.
    Collect(cli::collect::CollectArgs),
}

/// Lets every option that takes a value take a negative number as it, in every subcommand, so
/// that `--max-steps -5` gets the option's own "invalid value" error (or our range check) rather
/// than clap's "unexpected argument '-5'", which does not say which option was wrong.
fn negative_values(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| {
        if a.get_action().takes_values() {
            a.allow_negative_numbers(true)
        } else {
            a
        }
    })
    .mut_subcommands(negative_values)
}

fn main() -> ExitCode {
    // What `Cli::parse` does, on the adjusted command (its errors formatted against it).
    let mut command = negative_values(Cli::command());
    let matches = command.get_matches_mut();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.format(&mut command).exit());
    let result = match &cli.command {
        Some(Command::Inspect(args)) => cli::inspect::run(args),
        Some(Command::Gen(args)) => cli::gen::run(args),
        Some(Command::Bench(args)) => cli::bench::run(args),
        Some(Command::Collect(args)) => cli::collect::run(args),
        None => match cli::solve::run(&cli.solve) {
            Ok(cli::solve::Outcome::Solved) => Ok(()),
            Ok(cli::solve::Outcome::Unsolved) => return ExitCode::from(cli::EXIT_UNSOLVED),
            Err(e) => Err(e),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(cli::exit_code(&e))
        }
    }
}
