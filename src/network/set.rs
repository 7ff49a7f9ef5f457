//! Model lists: which ONNX files one solve runs as one ensemble.
//!
//! `--model` takes `.onnx` files and `.models` list files, in order. A list file names one
//! model per line, relative to the list's own folder; blank lines and `#` comments are ignored.
//! The shipped default, `models/eph.models`, lists three trained networks (the training run's
//! pocket stage after its first and its third training, and its dense stage after its third
//! round), each exported with the conflict priorities the run chose for it (see
//! `models/README.md`); a single `.onnx` runs exactly the reference's ensemble.
//!
//! ```
//! # fn main() -> eph::Result<()> {
//! let dir = std::env::temp_dir().join(format!("eph-set-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! std::fs::write(dir.join("team.models"), "# priorities\na.onnx\n\nsub/b.onnx\n").unwrap();
//! std::fs::create_dir_all(dir.join("sub")).unwrap();
//! for f in ["a.onnx", "sub/b.onnx"] {
//!     std::fs::write(dir.join(f), "").unwrap(); // a real list names exported models
//! }
//! let files = eph::network::set::model_files(&[dir.join("team.models")])?;
//! assert_eq!(files, vec![dir.join("a.onnx"), dir.join("sub/b.onnx")]);
//! # std::fs::remove_dir_all(&dir).unwrap();
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use crate::error::{Error, Location, Result};

/// The extension that marks a model list (anything else is read as one ONNX file).
pub const LIST_EXTENSION: &str = "models";

/// Expands `.models` list files (one level: a list may not name another list) and keeps other
/// paths as they are. Errors: [`Error::Io`] for an unreadable list, [`Error::Parse`] (file and
/// line) for a list entry that names a list or a file that is not there, and [`Error::Usage`]
/// when nothing is left. Whether the named files follow the contract is checked when they are
/// loaded.
pub fn model_files<P: AsRef<Path>>(args: &[P]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for arg in args {
        let arg = arg.as_ref();
        if !is_list(arg) {
            out.push(arg.to_path_buf());
            continue;
        }
        let text = std::fs::read_to_string(arg).map_err(|source| Error::Io {
            path: arg.to_path_buf(),
            source,
        })?;
        let base = arg.parent().unwrap_or(Path::new(""));
        let before = out.len();
        for (k, line) in text.lines().enumerate() {
            let entry = line.split('#').next().unwrap_or("").trim();
            if entry.is_empty() {
                continue;
            }
            let path = base.join(entry);
            if is_list(&path) {
                return Err(Error::parse(
                    Location::new(arg, k + 1, 1),
                    format!("`{entry}` is itself a model list"),
                    "list .onnx files only (lists do not nest)",
                ));
            }
            // Checked here, not at load time, so that the error can name the list's line.
            if !path.is_file() {
                return Err(Error::parse(
                    Location::new(arg, k + 1, 1),
                    format!("`{entry}` is not a file (looked for {})", path.display()),
                    "list paths are relative to the list's own folder; fix the line or the file",
                ));
            }
            out.push(path);
        }
        if out.len() == before {
            return Err(Error::parse(
                Location::file(arg),
                "the model list names no model",
                "put one .onnx path per line (relative to the list's folder)",
            ));
        }
    }
    if out.is_empty() {
        return Err(Error::usage("no model given", "give --model FILE.onnx"));
    }
    Ok(out)
}

fn is_list(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == LIST_EXTENSION)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("eph-set-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn lists_expand_in_order_relative_to_their_folder() {
        let d = dir("order");
        std::fs::write(d.join("x.models"), "b.onnx # second\n  c.onnx  \n").unwrap();
        for f in ["b.onnx", "c.onnx"] {
            std::fs::write(d.join(f), "").unwrap();
        }
        let got = model_files(&[d.join("a.onnx"), d.join("x.models"), d.join("z.onnx")]).unwrap();
        assert_eq!(
            got,
            vec![
                d.join("a.onnx"),
                d.join("b.onnx"),
                d.join("c.onnx"),
                d.join("z.onnx")
            ]
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn bad_lists_name_the_file_and_line() {
        let d = dir("bad");
        std::fs::write(d.join("a.onnx"), "").unwrap();
        let err = |name: &str, text: &str| {
            std::fs::write(d.join(name), text).unwrap();
            model_files(&[d.join(name)]).unwrap_err().to_string()
        };
        let e = err("nest.models", "a.onnx\nother.models\n");
        assert!(e.contains("nest.models:2"), "{e}");
        assert!(e.contains("do not nest"), "{e}");
        let e = err("empty.models", "# nothing\n\n");
        assert!(e.contains("names no model"), "{e}");
        let e = err("gap.models", "a.onnx\n\nb.onnx\n");
        assert!(e.contains("gap.models:3"), "{e}");
        assert!(e.contains("`b.onnx` is not a file"), "{e}");
        let e = model_files(&[d.join("missing.models")]).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
        assert!(model_files::<PathBuf>(&[]).is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
