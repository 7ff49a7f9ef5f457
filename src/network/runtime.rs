//! Finding and starting ONNX Runtime, once per process.
//!
//! ort is built with `load-dynamic`: nothing is downloaded at build time, and the shared library
//! comes from the `onnxruntime` pip wheel. Search order: `$ORT_DYLIB_PATH` (when set, it must name
//! a file: there is no fallback), a repo-local `.ort/` folder (filled by [`INSTALL_HINT`]), then
//! the `onnxruntime` package of `python3`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use crate::error::{Error, Result};

/// The ONNX Runtime release this crate is built against (ort's `api-31`).
pub const REQUIRED_MINOR: u32 = 31;

/// How to get a matching ONNX Runtime without setting any variable.
pub const INSTALL_HINT: &str =
    "python3 -m pip install --no-deps --target .ort onnxruntime==1.31.1   (run in the eph repository root)";

const LIB_NAME: &str = "libonnxruntime.so";

/// The library path and the environment; the environment must stay alive for the whole process
/// (ort keeps only a weak reference to it).
static RUNTIME: OnceLock<std::result::Result<(PathBuf, ort::environment::Environment), String>> =
    OnceLock::new();

/// Loads ONNX Runtime and creates the process-wide environment (ONNX Runtime allows exactly one per
/// process, so the result is cached, errors included). Returns the library path.
pub fn ensure() -> Result<&'static Path> {
    environment().map(|(p, _)| p)
}

/// The library path and the process-wide environment, loading them on first use.
pub fn environment() -> Result<(&'static Path, &'static ort::environment::Environment)> {
    let r = RUNTIME.get_or_init(|| {
        // An explicit $ORT_DYLIB_PATH that names no file is an error, not a reason to fall back
        // silently to another library.
        if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
            let p = PathBuf::from(p);
            if !p.is_file() {
                return Err(format!(
                    "$ORT_DYLIB_PATH is {}, which is not a file",
                    p.display()
                ));
            }
        }
        let candidates = candidates();
        let lib = candidates
            .iter()
            .find(|p| p.is_file())
            .cloned()
            .ok_or_else(|| {
                format!(
                    "no ONNX Runtime shared library found (looked at: {})",
                    candidates
                        .iter()
                        .map(|p| p.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
        check_version_from_name(&lib)?;
        let env = ort::init_from(&lib)
            .map_err(|e| format!("cannot load {}: {e}", lib.display()))?
            .with_name("eph")
            .build()
            .map_err(|e| format!("cannot start ONNX Runtime from {}: {e}", lib.display()))?;
        Ok((lib, env))
    });
    match r {
        Ok((p, env)) => Ok((p.as_path(), env)),
        Err(message) => Err(Error::Runtime {
            message: message.clone(),
            fix: format!("install it with `{INSTALL_HINT}`, or point $ORT_DYLIB_PATH at a libonnxruntime.so of version 1.{REQUIRED_MINOR}"),
        }),
    }
}

/// Every place we look, in order.
fn candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        out.push(PathBuf::from(p));
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    let mut seen = std::collections::HashSet::new();
    for root in roots {
        if seen.insert(root.clone()) {
            let capi = root.join(".ort/onnxruntime/capi");
            out.extend(versioned_libs(&capi));
        }
    }
    if let Some(dir) = python_package_dir() {
        out.extend(versioned_libs(&dir.join("capi")));
    }
    out
}

/// `libonnxruntime.so.1.31.1` and friends in `dir` (the wheel ships only the versioned name).
fn versioned_libs(dir: &Path) -> Vec<PathBuf> {
    let mut libs: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(LIB_NAME))
        })
        .collect();
    libs.sort();
    libs
}

fn python_package_dir() -> Option<PathBuf> {
    let out = Command::new("python3")
        .args([
            "-c",
            "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))",
        ])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let s = String::from_utf8(out.stdout).ok()?;
    Some(PathBuf::from(s.trim()))
}

/// The pip wheel names the library `libonnxruntime.so.1.MINOR.PATCH`; reject an older minor
/// before ort aborts on it. Unversioned names are checked by ort itself when it loads them.
fn check_version_from_name(lib: &Path) -> std::result::Result<(), String> {
    let name = lib.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if let Some(ver) = name.strip_prefix("libonnxruntime.so.") {
        let minor = ver.split('.').nth(1).and_then(|m| m.parse::<u32>().ok());
        if let Some(minor) = minor {
            if minor < REQUIRED_MINOR {
                return Err(format!(
                    "{} is ONNX Runtime {ver}, but eph needs 1.{REQUIRED_MINOR} or newer",
                    lib.display()
                ));
            }
        }
    }
    Ok(())
}
