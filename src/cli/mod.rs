//! Subcommands of `eph-solve`, one module each, and the arguments they share.

pub mod bench;
pub mod gen;
pub mod inspect;
pub mod solve;
pub mod source;

use eph::Error;

/// Exit code of a solve in which no ensemble member reached every goal.
pub const EXIT_UNSOLVED: u8 = 1;
/// Exit code for bad input or usage: unreadable or malformed files, invalid instances,
/// inconsistent arguments (the same code clap uses for its own argument errors).
pub const EXIT_INPUT: u8 = 2;
/// Exit code for a missing or broken model, or an ONNX Runtime failure.
pub const EXIT_MODEL: u8 = 3;

/// The documented exit code for an error.
pub fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Io { .. } | Error::Parse { .. } | Error::Instance { .. } | Error::Usage { .. } => {
            EXIT_INPUT
        }
        Error::Model { .. } | Error::Runtime { .. } => EXIT_MODEL,
    }
}

/// Prints one JSON value on stdout.
pub fn print_json(value: &impl serde::Serialize) -> eph::Result<()> {
    let text = serde_json::to_string(value).map_err(|e| {
        Error::usage(
            format!("cannot encode the output as JSON: {e}"),
            "report this as a bug",
        )
    })?;
    println!("{text}");
    Ok(())
}
