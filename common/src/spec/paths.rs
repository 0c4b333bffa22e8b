//! The check every user-given path of a spec passes: no `..`, inside one of the coordinator's data roots
//! (when any are configured), and present as the kind of entry the field expects.

use std::path::{Component, Path, PathBuf};

use super::SpecError;

/// A user-given path: no `..`, inside one of the data roots (when any are configured), and present.
pub(super) fn check_path(
    field: &str,
    p: &Path,
    roots: &[PathBuf],
    want_dir: bool,
) -> Result<(), SpecError> {
    if p.components().any(|c| matches!(c, Component::ParentDir)) {
        return Err(SpecError::new(
            field,
            format!("{}: '..' is not allowed in paths", p.display()),
        ));
    }
    if !roots.is_empty() && !roots.iter().any(|r| p.starts_with(r)) {
        return Err(SpecError::new(
            field,
            format!(
                "{}: outside the coordinator's data roots ({})",
                p.display(),
                join_paths(roots)
            ),
        ));
    }
    let meta = std::fs::metadata(p).map_err(|err| {
        SpecError::new(
            field,
            format!("{}: does not exist or cannot be read ({err})", p.display()),
        )
    })?;
    if want_dir && !meta.is_dir() {
        return Err(SpecError::new(
            field,
            format!("{}: is not a directory", p.display()),
        ));
    }
    if !want_dir && !meta.is_file() {
        return Err(SpecError::new(
            field,
            format!("{}: is not a file", p.display()),
        ));
    }
    Ok(())
}

fn join_paths(roots: &[PathBuf]) -> String {
    roots
        .iter()
        .map(|r| r.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}
