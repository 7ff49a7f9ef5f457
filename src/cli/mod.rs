//! Subcommands of `eph-solve`, one module each, and the arguments they share.

pub mod bench;
pub mod collect;
pub mod gen;
pub mod inspect;
pub mod rerun;
pub mod solve;
pub mod source;

use eph::Error;

/// Exit code of a solve in which no ensemble member reached every goal.
pub const EXIT_UNSOLVED: u8 = 1;
/// Exit code for bad input or usage: unreadable or malformed files, invalid instances,
/// unwritable output paths, inconsistent arguments (the same code clap uses for its own argument errors).
pub const EXIT_INPUT: u8 = 2;
/// Exit code for a missing or broken model, or an ONNX Runtime failure.
pub const EXIT_MODEL: u8 = 3;

/// The documented exit code for an error.
pub fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Io { .. }
        | Error::Write { .. }
        | Error::Parse { .. }
        | Error::Instance { .. }
        | Error::Usage { .. } => EXIT_INPUT,
        Error::Model { .. } | Error::Runtime { .. } => EXIT_MODEL,
    }
}

/// Checks, before any work, that every output file can be created: its folder exists, it is
/// not a folder itself, and no two flags name the same file. (So a bad output path fails at once
/// with exit code 2, and a failed solve never leaves some outputs written and others not.)
pub fn check_outputs(outputs: &[(&str, Option<&std::path::Path>)]) -> eph::Result<()> {
    let mut seen: Vec<(&str, &std::path::Path)> = Vec::new();
    for &(flag, path) in outputs {
        let Some(path) = path else { continue };
        if path.is_dir() {
            return Err(Error::usage(
                format!("{flag} {} is a folder", path.display()),
                format!("give {flag} a file name, e.g. {}/out.json", path.display()),
            ));
        }
        let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
        if let Some(dir) = parent.filter(|d| !d.is_dir()) {
            return Err(Error::usage(
                format!(
                    "{flag} {}: the folder {} does not exist",
                    path.display(),
                    dir.display()
                ),
                format!("create it first (mkdir -p {})", dir.display()),
            ));
        }
        if let Some((other, _)) = seen.iter().find(|(_, p)| *p == path) {
            return Err(Error::usage(
                format!("{other} and {flag} both name {}", path.display()),
                "give each output its own file",
            ));
        }
        seen.push((flag, path));
    }
    Ok(())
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
