//! Errors as types: every failure names what went wrong, where (file, line, column when there is
//! one) and how to fix it. The CLI maps each kind to a documented exit code.

use std::path::PathBuf;

/// Where in an input file a problem sits. `line` and `column` are 1-based; 0 means "not applicable".
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    pub path: PathBuf,
    pub line: usize,
    pub column: usize,
}

impl Location {
    pub fn new(path: impl Into<PathBuf>, line: usize, column: usize) -> Self {
        Location {
            path: path.into(),
            line,
            column,
        }
    }

    pub fn file(path: impl Into<PathBuf>) -> Self {
        Location::new(path, 0, 0)
    }
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.path.display())?;
        if self.line > 0 {
            write!(f, ":{}", self.line)?;
            if self.column > 0 {
                write!(f, ":{}", self.column)?;
            }
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read at all (missing, a folder, no permission, ...).
    #[error("{path}: cannot read file: {source}\n  fix: {}", read_fix(.source))]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// An output file could not be written.
    #[error("{path}: cannot write file: {source}\n  fix: {}", write_fix(.source))]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// An input file is malformed at a known place.
    #[error("{at}: {message}\n  fix: {fix}")]
    Parse {
        at: Location,
        message: String,
        fix: String,
    },

    /// The input parsed but does not describe a valid problem (agent on an obstacle, duplicate
    /// goals, unreachable goal, ...).
    #[error("invalid instance{}: {message}\n  fix: {fix}", .at.as_ref().map(|l| format!(" ({l})")).unwrap_or_default())]
    Instance {
        at: Option<Location>,
        message: String,
        fix: String,
    },

    /// The ONNX model is missing, unreadable or does not follow the contract in models/README.md.
    #[error("model {path}: {message}\n  fix: {fix}")]
    Model {
        path: PathBuf,
        message: String,
        fix: String,
    },

    /// ONNX Runtime could not be found, loaded or run.
    #[error("ONNX Runtime: {message}\n  fix: {fix}")]
    Runtime { message: String, fix: String },

    /// Command-line arguments that do not fit together.
    #[error("{message}\n  fix: {fix}")]
    Usage { message: String, fix: String },
}

impl Error {
    pub fn parse(at: Location, message: impl Into<String>, fix: impl Into<String>) -> Error {
        Error::Parse {
            at,
            message: message.into(),
            fix: fix.into(),
        }
    }

    pub fn instance(message: impl Into<String>, fix: impl Into<String>) -> Error {
        Error::Instance {
            at: None,
            message: message.into(),
            fix: fix.into(),
        }
    }

    pub fn usage(message: impl Into<String>, fix: impl Into<String>) -> Error {
        Error::Usage {
            message: message.into(),
            fix: fix.into(),
        }
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    pub fn write(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Write {
            path: path.into(),
            source,
        }
    }
}

fn read_fix(e: &std::io::Error) -> &'static str {
    use std::io::ErrorKind::*;
    match e.kind() {
        NotFound => "check the path (a relative path starts at the current folder)",
        PermissionDenied => "check the file's permissions",
        IsADirectory => "give the path of a file, not of a folder",
        _ => "check that the path names a readable file",
    }
}

fn write_fix(e: &std::io::Error) -> &'static str {
    use std::io::ErrorKind::*;
    match e.kind() {
        NotFound => "create the folder first, or write somewhere else",
        PermissionDenied => "write to a folder you have permission to write to",
        IsADirectory => "give a file name, not a folder",
        AlreadyExists | NotADirectory => {
            "a file is in the way of a folder on the path: choose another path"
        }
        _ => "check the path and the free disk space",
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
