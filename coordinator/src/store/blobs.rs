//! Checkpoint blobs as files: written atomically (temp file, fsync, rename, fsync of the directory) with a
//! SHA-256 that is verified on every read, so a half-written or corrupted file is never used.

use sha2::{Digest, Sha256};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, thiserror::Error)]
pub enum BlobError {
    #[error("checkpoint blob {path}: {op}: {source}")]
    Io {
        path: PathBuf,
        op: &'static str,
        source: std::io::Error,
    },
    #[error("checkpoint blob {path}: checksum mismatch (stored {expected}, file has {actual}); the file is corrupt")]
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("checkpoint blob {path}: {actual} bytes received, {expected} announced")]
    Size {
        path: PathBuf,
        expected: u64,
        actual: u64,
    },
    #[error("checkpoint blob name '{0}' is not a plain relative file name")]
    BadName(String),
}

/// What a committed blob is.
#[derive(Clone, Debug, PartialEq)]
pub struct BlobInfo {
    /// Name relative to the blob directory.
    pub name: String,
    pub size_bytes: u64,
    pub sha256: String,
}

/// A directory of checksummed blob files.
pub struct BlobStore {
    dir: PathBuf,
    temp_counter: AtomicU64,
    /// The test hook `MDD_FAULT_ABORT_IN_BLOB_WRITE` ([`crate::store::fault_hook`]): abort the process in the middle
    /// of the n-th blob begun (1-based; 0 = off).
    abort_in_write: AtomicU64,
}

fn io(path: &Path, op: &'static str) -> impl FnOnce(std::io::Error) -> BlobError {
    let path = path.to_path_buf();
    move |source| BlobError::Io { path, op, source }
}

impl BlobStore {
    /// Use (and create) `dir`; temp files left by a crash in the middle of a write are removed.
    pub fn open(dir: &Path) -> Result<BlobStore, BlobError> {
        fs::create_dir_all(dir).map_err(io(dir, "create directory"))?;
        let store = BlobStore {
            dir: dir.to_path_buf(),
            temp_counter: AtomicU64::new(0),
            abort_in_write: AtomicU64::new(0),
        };
        store.remove_stale_temps(dir)?;
        Ok(store)
    }

    fn remove_stale_temps(&self, dir: &Path) -> Result<(), BlobError> {
        for entry in fs::read_dir(dir).map_err(io(dir, "list"))? {
            let entry = entry.map_err(io(dir, "list"))?;
            let path = entry.path();
            let is_dir = entry.file_type().map_err(io(&path, "stat"))?.is_dir();
            if is_dir {
                self.remove_stale_temps(&path)?;
            } else if entry.file_name().to_string_lossy().starts_with(".tmp-") {
                tracing::warn!(path = %path.display(), "removing a half-written checkpoint blob");
                fs::remove_file(&path).map_err(io(&path, "remove"))?;
            }
        }
        Ok(())
    }

    /// Arm the crash hook: the process aborts half-way through the first write to the `n`-th blob begun from
    /// now on (counting from 1), leaving a half-written temp file as a crash would. For the fault tests only.
    pub fn abort_in_write(&self, n: u64) {
        let begun = self.temp_counter.load(Ordering::Relaxed);
        self.abort_in_write.store(begun + n, Ordering::Relaxed);
    }

    fn path_of(&self, name: &str) -> Result<PathBuf, BlobError> {
        let rel = Path::new(name);
        let plain = !name.is_empty()
            && rel.components().all(
                |c| matches!(c, Component::Normal(p) if !p.to_string_lossy().starts_with('.')),
            );
        if !plain {
            return Err(BlobError::BadName(name.to_string()));
        }
        Ok(self.dir.join(rel))
    }

    /// Start writing blob `name` (a relative path such as `job-1/sup-00000010-g1.safetensors`).
    pub fn begin(&self, name: &str) -> Result<PendingBlob, BlobError> {
        let final_path = self.path_of(name)?;
        let parent = final_path
            .parent()
            .expect("a joined relative name has a parent")
            .to_path_buf();
        fs::create_dir_all(&parent).map_err(io(&parent, "create directory"))?;
        let n = self.temp_counter.fetch_add(1, Ordering::Relaxed);
        let file_name = final_path
            .file_name()
            .expect("a plain name ends in a file name")
            .to_string_lossy()
            .into_owned();
        let temp_path = parent.join(format!(".tmp-{}-{n}-{file_name}", std::process::id()));
        let file = File::create(&temp_path).map_err(io(&temp_path, "create"))?;
        let abort_mid_write = self.abort_in_write.load(Ordering::Relaxed) == n + 1;
        Ok(PendingBlob {
            name: name.to_string(),
            final_path,
            temp_path,
            file: Some(file),
            hasher: Sha256::new(),
            written: 0,
            abort_mid_write,
        })
    }

    /// Write a whole blob at once.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<BlobInfo, BlobError> {
        let mut p = self.begin(name)?;
        p.write(bytes)?;
        p.commit(None, None)
    }

    /// Read blob `name` and check it against the checksum recorded when it was written.
    pub fn read(&self, name: &str, expected_sha256: &str) -> Result<Vec<u8>, BlobError> {
        let path = self.path_of(name)?;
        let bytes = fs::read(&path).map_err(io(&path, "read"))?;
        let actual = hex::encode(Sha256::digest(&bytes));
        if actual != expected_sha256 {
            return Err(BlobError::Checksum {
                path,
                expected: expected_sha256.to_string(),
                actual,
            });
        }
        Ok(bytes)
    }

    /// Check a blob without keeping its bytes.
    pub fn verify(&self, name: &str, expected_sha256: &str) -> Result<(), BlobError> {
        self.read(name, expected_sha256).map(|_| ())
    }

    /// Remove the (emptied) directory of a job's blobs; a missing or non-empty one is left alone.
    pub fn remove_dir(&self, name: &str) -> Result<(), BlobError> {
        let path = self.path_of(name)?;
        match fs::remove_dir(&path) {
            Ok(()) => Ok(()),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::NotFound | std::io::ErrorKind::DirectoryNotEmpty
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(io(&path, "remove directory")(e)),
        }
    }

    /// Remove every blob file no name in `referenced` is (a crash between removing a checkpoint's index
    /// entry and its blob, or between a blob's commit and its indexing, leaves one); returns how many.
    pub fn remove_unreferenced(
        &self,
        referenced: &std::collections::HashSet<String>,
    ) -> Result<usize, BlobError> {
        fn walk(dir: &Path, rel: &str, out: &mut Vec<String>) -> Result<(), BlobError> {
            for entry in fs::read_dir(dir).map_err(io(dir, "list"))? {
                let entry = entry.map_err(io(dir, "list"))?;
                let path = entry.path();
                let name = entry.file_name().to_string_lossy().into_owned();
                let rel = if rel.is_empty() {
                    name
                } else {
                    format!("{rel}/{name}")
                };
                if entry.file_type().map_err(io(&path, "stat"))?.is_dir() {
                    walk(&path, &rel, out)?;
                } else {
                    out.push(rel);
                }
            }
            Ok(())
        }
        let mut files = Vec::new();
        walk(&self.dir, "", &mut files)?;
        let mut n = 0;
        for f in files.iter().filter(|f| !referenced.contains(*f)) {
            tracing::warn!(blob = %f, "removing a checkpoint blob no index entry names");
            self.remove(f)?;
            n += 1;
        }
        Ok(n)
    }

    /// Remove blob `name` (a replaced checkpoint); a missing file is not an error.
    pub fn remove(&self, name: &str) -> Result<(), BlobError> {
        let path = self.path_of(name)?;
        match fs::remove_file(&path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(io(&path, "remove")(e)),
        }
    }
}

/// A blob being written: bytes go to a temp file; nothing appears under the final name until [`commit`]
/// succeeds, and dropping it uncommitted removes the temp file.
///
/// [`commit`]: PendingBlob::commit
pub struct PendingBlob {
    name: String,
    final_path: PathBuf,
    temp_path: PathBuf,
    file: Option<File>,
    hasher: Sha256,
    written: u64,
    abort_mid_write: bool,
}

impl PendingBlob {
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), BlobError> {
        let file = self
            .file
            .as_mut()
            .expect("a pending blob has its file until commit");
        if self.abort_mid_write && !bytes.is_empty() {
            // The crash hook: half of this chunk reaches the temp file, then the process dies.
            let half = &bytes[..bytes.len().div_ceil(2)];
            let written = file.write_all(half).and_then(|()| file.sync_data());
            tracing::error!(path = %self.temp_path.display(), bytes = self.written + half.len() as u64, ok = written.is_ok(), "MDD_FAULT_ABORT_IN_BLOB_WRITE: aborting in the middle of a blob write (test hook)");
            std::process::abort();
        }
        file.write_all(bytes)
            .map_err(io(&self.temp_path, "write"))?;
        self.hasher.update(bytes);
        self.written += bytes.len() as u64;
        Ok(())
    }

    pub fn written(&self) -> u64 {
        self.written
    }

    /// Check the size and checksum the sender announced (when given), make the bytes durable and give the blob
    /// its name.
    pub fn commit(
        mut self,
        expected_size: Option<u64>,
        expected_sha256: Option<&str>,
    ) -> Result<BlobInfo, BlobError> {
        let sha256 = hex::encode(std::mem::take(&mut self.hasher).finalize());
        if let Some(expected) = expected_size {
            if expected != self.written {
                return Err(BlobError::Size {
                    path: self.final_path.clone(),
                    expected,
                    actual: self.written,
                });
            }
        }
        if let Some(expected) = expected_sha256 {
            if !expected.eq_ignore_ascii_case(&sha256) {
                return Err(BlobError::Checksum {
                    path: self.final_path.clone(),
                    expected: expected.to_string(),
                    actual: sha256,
                });
            }
        }
        let file = self
            .file
            .take()
            .expect("a pending blob has its file until commit");
        file.sync_all().map_err(io(&self.temp_path, "fsync"))?;
        drop(file);
        fs::rename(&self.temp_path, &self.final_path).map_err(io(&self.final_path, "rename"))?;
        let parent = self.final_path.parent().expect("blob paths have a parent");
        File::open(parent)
            .and_then(|d| d.sync_all())
            .map_err(io(parent, "fsync directory"))?;
        Ok(BlobInfo {
            name: self.name.clone(),
            size_bytes: self.written,
            sha256,
        })
    }
}

impl Drop for PendingBlob {
    fn drop(&mut self) {
        if self.file.is_some() {
            // Not committed: the temp file must not survive.
            self.file = None;
            if let Err(e) = fs::remove_file(&self.temp_path) {
                tracing::warn!(path = %self.temp_path.display(), error = %e, "cannot remove an abandoned blob");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sha(bytes: &[u8]) -> String {
        hex::encode(Sha256::digest(bytes))
    }

    #[test]
    fn written_blobs_read_back_with_their_checksum() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        let info = store.write("job-1/sup-1.safetensors", b"weights").unwrap();
        assert_eq!(info.size_bytes, 7);
        assert_eq!(info.sha256, sha(b"weights"));
        assert_eq!(
            store.read("job-1/sup-1.safetensors", &info.sha256).unwrap(),
            b"weights"
        );
    }

    #[test]
    fn a_corrupt_blob_is_detected() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        let info = store.write("job-1/sup-1.safetensors", b"weights").unwrap();
        std::fs::write(dir.path().join("job-1/sup-1.safetensors"), b"weightz").unwrap();
        let err = store
            .read("job-1/sup-1.safetensors", &info.sha256)
            .unwrap_err();
        assert!(matches!(err, BlobError::Checksum { .. }), "{err}");
        assert!(err.to_string().contains("corrupt"), "{err}");
    }

    #[test]
    fn an_uncommitted_write_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        let mut p = store.begin("job-1/unsup-2.safetensors").unwrap();
        p.write(b"half of it").unwrap();
        // While writing, only the temp file exists; the final name does not.
        assert!(!dir.path().join("job-1/unsup-2.safetensors").exists());
        drop(p);
        let left: Vec<_> = std::fs::read_dir(dir.path().join("job-1"))
            .unwrap()
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }

    #[test]
    fn a_wrong_announced_checksum_or_size_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        let mut p = store.begin("a.bin").unwrap();
        p.write(b"abc").unwrap();
        assert!(matches!(
            p.commit(None, Some(&sha(b"abd"))),
            Err(BlobError::Checksum { .. })
        ));
        let mut p = store.begin("a.bin").unwrap();
        p.write(b"abc").unwrap();
        assert!(matches!(
            p.commit(Some(4), None),
            Err(BlobError::Size { .. })
        ));
        assert!(!dir.path().join("a.bin").exists());
        let mut p = store.begin("a.bin").unwrap();
        p.write(b"abc").unwrap();
        p.commit(Some(3), Some(&sha(b"abc").to_uppercase()))
            .unwrap();
        assert!(dir.path().join("a.bin").exists());
    }

    #[test]
    fn temp_files_of_a_crash_are_swept_at_open() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("job-1")).unwrap();
        std::fs::write(dir.path().join("job-1/.tmp-1-0-sup.safetensors"), b"x").unwrap();
        std::fs::write(dir.path().join("job-1/sup.safetensors"), b"y").unwrap();
        BlobStore::open(dir.path()).unwrap();
        assert!(!dir.path().join("job-1/.tmp-1-0-sup.safetensors").exists());
        assert!(dir.path().join("job-1/sup.safetensors").exists());
    }

    #[test]
    fn blobs_no_index_names_are_swept_and_empty_directories_removed() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        store.write("job-1/sup-1.safetensors", b"a").unwrap();
        store.write("job-1/unsup-1.safetensors", b"b").unwrap();
        store.write("job-2/sup-1.safetensors", b"c").unwrap();
        let referenced = ["job-1/sup-1.safetensors".to_string()].into();
        assert_eq!(store.remove_unreferenced(&referenced).unwrap(), 2);
        assert!(dir.path().join("job-1/sup-1.safetensors").exists());
        assert!(!dir.path().join("job-1/unsup-1.safetensors").exists());
        assert!(!dir.path().join("job-2/sup-1.safetensors").exists());
        store.remove_dir("job-2").unwrap();
        assert!(!dir.path().join("job-2").exists());
        // A directory that still holds blobs stays.
        store.remove_dir("job-1").unwrap();
        assert!(dir.path().join("job-1/sup-1.safetensors").exists());
        store.remove_dir("job-404").unwrap();
    }

    #[test]
    fn names_cannot_escape_the_directory() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        for bad in ["../x", "/etc/passwd", "", "a/../../b", ".tmp-x"] {
            assert!(
                matches!(store.begin(bad), Err(BlobError::BadName(_))),
                "{bad}"
            );
        }
    }
}
