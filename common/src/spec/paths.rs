//! The check every user-given path of a spec passes, on the coordinator at submission and on each worker
//! before it reads anything: no `..`, inside one of the data roots by its real path (symlinks resolved), and
//! present as the kind of entry the field expects. A path outside the roots gets the same answer whether or
//! not it exists, so the check cannot be used to probe the machine's files.

use std::path::{Component, Path, PathBuf};

use super::SpecError;

/// Longest path an error shows (a spec may hold a path the user made up).
const SHOWN_PATH_CHARS: usize = 256;

/// Why a process's data roots cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DataRootError {
    #[error("--data-root {path}: {source} (a data root must be an existing directory)")]
    Unusable {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("--data-root {path}: is not a directory")]
    NotADirectory { path: PathBuf },
    #[error("the working directory, the default data root: {0}")]
    WorkingDirectory(#[source] std::io::Error),
    #[error("--any-data-path and --data-root contradict each other; give one")]
    Contradiction,
}

/// The roots a process confines job paths to, resolved to real paths: the `--data-root`s given, else the
/// working directory; none at all (no confinement) only when `unconfined` (`--any-data-path`) says so.
pub fn data_roots(given: &[PathBuf], unconfined: bool) -> Result<Vec<PathBuf>, DataRootError> {
    if unconfined {
        return if given.is_empty() {
            Ok(vec![])
        } else {
            Err(DataRootError::Contradiction)
        };
    }
    if given.is_empty() {
        let cwd = std::env::current_dir()
            .and_then(std::fs::canonicalize)
            .map_err(DataRootError::WorkingDirectory)?;
        return Ok(vec![cwd]);
    }
    given
        .iter()
        .map(|r| {
            let real = std::fs::canonicalize(r).map_err(|source| DataRootError::Unusable {
                path: r.clone(),
                source,
            })?;
            if real.is_dir() {
                Ok(real)
            } else {
                Err(DataRootError::NotADirectory { path: r.clone() })
            }
        })
        .collect()
}

/// A user-given path: no `..`, inside one of `roots` by its real path (when any are given; none = no
/// confinement, existence still checked), and present as a directory (`want_dir`) or a regular file.
pub(super) fn check_path(
    field: &str,
    p: &Path,
    roots: &[PathBuf],
    want_dir: bool,
) -> Result<(), SpecError> {
    let shown = shown(p);
    if p.components().any(|c| matches!(c, Component::ParentDir)) {
        return Err(SpecError::new(
            field,
            format!("{shown}: '..' is not allowed in paths"),
        ));
    }
    let target = if roots.is_empty() {
        p.to_path_buf()
    } else {
        let inside = real_path(p).filter(|real| {
            roots
                .iter()
                .filter_map(|r| std::fs::canonicalize(r).ok())
                .any(|r| real.starts_with(r))
        });
        match inside {
            Some(real) => real,
            None => {
                return Err(SpecError::new(
                    field,
                    format!(
                        "{shown}: outside the data roots ({}); paths are resolved, symlinks included, before \
                         they are checked",
                        join_paths(roots)
                    ),
                ))
            }
        }
    };
    let meta = std::fs::metadata(&target).map_err(|err| {
        SpecError::new(
            field,
            format!("{shown}: does not exist or cannot be read ({})", err.kind()),
        )
    })?;
    if want_dir && !meta.is_dir() {
        return Err(SpecError::new(
            field,
            format!("{shown}: is not a directory"),
        ));
    }
    if !want_dir && !meta.is_file() {
        return Err(SpecError::new(
            field,
            format!("{shown}: is not a regular file"),
        ));
    }
    Ok(())
}

/// The real path of `p` (relative to the working directory): its canonical form when it exists, else that
/// of its deepest existing ancestor followed by the missing rest. `None` when it cannot be told where `p`
/// leads (a dangling or looping symlink on the way, no working directory): such a path is outside.
fn real_path(p: &Path) -> Option<PathBuf> {
    let absolute = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().ok()?.join(p)
    };
    if let Ok(real) = std::fs::canonicalize(&absolute) {
        return Some(real);
    }
    let mut missing = Vec::new();
    let mut at = absolute.as_path();
    loop {
        missing.push(at.file_name()?.to_os_string());
        at = at.parent()?;
        if let Ok(real) = std::fs::canonicalize(at) {
            // The first missing entry: absent (then nothing below it can be a symlink), or a symlink whose
            // target cannot be resolved, which may lead anywhere.
            let first = real.join(missing.last()?);
            if std::fs::symlink_metadata(&first).is_ok_and(|m| m.file_type().is_symlink()) {
                return None;
            }
            let mut out = real;
            out.extend(missing.iter().rev());
            return Some(out);
        }
    }
}

fn shown(p: &Path) -> String {
    let s = p.display().to_string();
    if s.chars().count() <= SHOWN_PATH_CHARS {
        s
    } else {
        let mut cut: String = s.chars().take(SHOWN_PATH_CHARS).collect();
        cut.push('…');
        cut
    }
}

fn join_paths(roots: &[PathBuf]) -> String {
    roots
        .iter()
        .map(|r| shown(r))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::super::JobSpec;
    use super::*;
    use std::os::unix::fs::symlink;

    /// `D` (the data root, with a KITTI tree and a split), `O` (outside it, with a secret), and the links
    /// `D/link → O`, `D/dangling → O/missing`, `D/to_secret → O/secret.txt`.
    struct Tree {
        _dir: tempfile::TempDir,
        d: PathBuf,
        o: PathBuf,
    }

    fn tree() -> Tree {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("D");
        let o = dir.path().join("O");
        std::fs::create_dir_all(d.join("kitti")).unwrap();
        std::fs::create_dir_all(&o).unwrap();
        std::fs::write(d.join("kitti/train.txt"), "a/b_sync 1 l\n").unwrap();
        std::fs::write(o.join("secret.txt"), "s3cret\n").unwrap();
        symlink(&o, d.join("link")).unwrap();
        symlink(o.join("missing"), d.join("dangling")).unwrap();
        symlink(o.join("secret.txt"), d.join("to_secret")).unwrap();
        Tree { _dir: dir, d, o }
    }

    fn kitti(root: &Path, split: &Path) -> JobSpec {
        let mut s = JobSpec::default();
        s.dataset.source = super::super::DataSource::Kitti;
        s.dataset.root = Some(root.to_path_buf());
        s.dataset.train_split = Some(split.to_path_buf());
        s
    }

    fn refusal(t: &Tree, split: &Path) -> SpecError {
        kitti(&t.d.join("kitti"), split)
            .check_paths(std::slice::from_ref(&t.d))
            .unwrap_err()
    }

    #[test]
    fn a_path_inside_the_roots_is_accepted() {
        let t = tree();
        let roots = std::slice::from_ref(&t.d);
        kitti(&t.d.join("kitti"), Path::new("train.txt"))
            .check_paths(roots)
            .unwrap();
        kitti(&t.d.join("kitti"), &t.d.join("kitti/train.txt"))
            .check_paths(roots)
            .unwrap();
        // A root given through a symlink is its target.
        let via = t.d.parent().unwrap().join("via");
        symlink(&t.d, &via).unwrap();
        kitti(&via.join("kitti"), Path::new("train.txt"))
            .check_paths(roots)
            .unwrap();
    }

    #[test]
    fn a_symlink_out_of_the_roots_is_refused() {
        let t = tree();
        for split in [t.d.join("link/secret.txt"), t.d.join("to_secret")] {
            let e = refusal(&t, &split);
            assert_eq!(e.field, "dataset.train_split", "{e}");
            assert!(e.message.contains("outside the data roots"), "{e}");
        }
        // The tree itself through the link.
        let e = kitti(&t.d.join("link"), Path::new("secret.txt"))
            .check_paths(std::slice::from_ref(&t.d))
            .unwrap_err();
        assert_eq!(e.field, "dataset.root", "{e}");
        assert!(e.message.contains("outside the data roots"), "{e}");
    }

    #[test]
    fn parent_components_are_refused() {
        let t = tree();
        let e = refusal(&t, &t.d.join("kitti/../../O/secret.txt"));
        assert!(e.message.contains("'..' is not allowed"), "{e}");
        let e = refusal(&t, Path::new("../../O/secret.txt"));
        assert!(e.message.contains("'..' is not allowed"), "{e}");
    }

    #[test]
    fn outside_the_roots_a_missing_path_is_answered_like_an_existing_one() {
        let t = tree();
        let answer = |p: &Path| {
            let e = refusal(&t, p);
            e.message.replace(&p.display().to_string(), "<path>")
        };
        let existing = answer(&t.o.join("secret.txt"));
        assert!(existing.contains("outside the data roots"), "{existing}");
        for missing in [
            t.o.join("missing.txt"),
            t.o.join("no/such/dir/file.txt"),
            t.d.join("link/missing.txt"),
            t.d.join("dangling"),
            t.d.join("dangling/below"),
            PathBuf::from("/nonexistent-root-dir/x.txt"),
        ] {
            assert_eq!(answer(&missing), existing, "{}", missing.display());
        }
        // Inside the roots, a missing file is said to be missing.
        let e = refusal(&t, &t.d.join("kitti/nope.txt"));
        assert!(e.message.contains("does not exist"), "{e}");
        let e = refusal(&t, &t.d.join("no/such/dir.txt"));
        assert!(e.message.contains("does not exist"), "{e}");
    }

    #[test]
    fn a_split_must_be_a_regular_file_and_a_root_a_directory() {
        let t = tree();
        let e = refusal(&t, &t.d.join("kitti"));
        assert!(e.message.contains("is not a regular file"), "{e}");
        let e = kitti(Path::new("/dev"), Path::new("null"))
            .check_paths(&[])
            .unwrap_err();
        assert!(e.message.contains("is not a regular file"), "{e}");
        let e = kitti(&t.d.join("kitti/train.txt"), Path::new("x"))
            .check_paths(std::slice::from_ref(&t.d))
            .unwrap_err();
        assert!(e.message.contains("is not a directory"), "{e}");
    }

    #[test]
    fn a_synthetic_job_names_no_paths() {
        for field in ["root", "train_split", "val_split", "test_split"] {
            let text = format!("[dataset]\nsource = \"synthetic\"\n{field} = \"/etc/shadow\"\n");
            let e = JobSpec::from_toml(&text)
                .unwrap()
                .validate(&[])
                .unwrap_err();
            assert_eq!(e.field, format!("dataset.{field}"), "{e}");
            assert!(e.message.contains("source = \"kitti\""), "{e}");
        }
    }

    #[test]
    fn weights_are_confined_too() {
        let t = tree();
        let mut s = JobSpec::default();
        s.model.pretrained = Some(t.d.join("link/secret.txt"));
        let e = s.check_paths(std::slice::from_ref(&t.d)).unwrap_err();
        assert_eq!(e.field, "model.pretrained", "{e}");
        assert!(e.message.contains("outside the data roots"), "{e}");
    }

    #[test]
    fn the_data_roots_default_to_the_working_directory() {
        let cwd = std::fs::canonicalize(std::env::current_dir().unwrap()).unwrap();
        assert_eq!(data_roots(&[], false).unwrap(), vec![cwd]);
        assert!(data_roots(&[], true).unwrap().is_empty());
        let t = tree();
        assert!(matches!(
            data_roots(std::slice::from_ref(&t.d), true),
            Err(DataRootError::Contradiction)
        ));
        assert_eq!(
            data_roots(&[t.d.join("link")], false).unwrap(),
            vec![std::fs::canonicalize(&t.o).unwrap()]
        );
        let e = data_roots(&[t.d.join("missing")], false).unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
        let e = data_roots(&[t.d.join("kitti/train.txt")], false).unwrap_err();
        assert!(e.to_string().contains("not a directory"), "{e}");
    }
}
