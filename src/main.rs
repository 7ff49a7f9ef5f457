//! `eph-solve`: the command-line front end.
//!
//! Subcommands: `inspect` (instance summary as JSON) and `gen` (seeded instance generators).
//!
//! Exit codes: 0 success; 2 bad input or usage (unreadable or malformed files, invalid instances,
//! arguments that do not fit together; clap's own argument errors also exit 2); 3 model or ONNX
//! Runtime problems. Errors are printed to stderr as `error: <message>` with a `fix:` line.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "eph-solve",
    version,
    about = "EPH learned multi-agent path finding: inference engine and instance tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print a JSON summary of one instance: size, free cells, agents, lower bounds.
    Inspect(cli::inspect::InspectArgs),
    /// Generate a seeded instance and write NAME.map + NAME.scen.
    Gen(cli::gen::GenArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Inspect(args) => cli::inspect::run(args),
        Command::Gen(args) => cli::gen::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(cli::exit_code(&e))
        }
    }
}
