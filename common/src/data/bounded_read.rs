//! Reading a data file whole, with a bound on its size checked before anything is allocated: a path that
//! names a huge file (or a device that never ends) fails with the file's name instead of exhausting memory.

use std::io::Read;
use std::path::Path;

use super::error::DataError;

/// Largest split file read (Monodepth2's largest list is a few MB).
pub const MAX_SPLIT_BYTES: u64 = 64 << 20;
/// Largest calibration file read (KITTI's are a few KB).
pub const MAX_CALIB_BYTES: u64 = 1 << 20;
/// Largest velodyne scan read (KITTI's are about 2 MB).
pub const MAX_VELODYNE_BYTES: u64 = 64 << 20;
/// Largest image file read.
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// The bytes of the regular file at `path`, refused (naming the file and the bound, never its content) when
/// it is not a regular file or holds more than `limit` bytes. `needed_by` says what wanted it, for a missing
/// file.
pub fn read_bounded(path: &Path, limit: u64, needed_by: &str) -> Result<Vec<u8>, DataError> {
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, needed_by, e))?;
    let meta = file
        .metadata()
        .map_err(|e| DataError::io(path, needed_by, e))?;
    if !meta.is_file() {
        return Err(DataError::Corrupt {
            path: path.to_path_buf(),
            reason: format!("is not a regular file (wanted as {needed_by})"),
        });
    }
    let too_big = || DataError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("is larger than {limit} bytes, more than {needed_by} can be"),
    };
    if meta.len() > limit {
        return Err(too_big());
    }
    // The length can change under us: read at most one byte past the bound to tell.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| DataError::io(path, needed_by, e))?;
    if bytes.len() as u64 > limit {
        return Err(too_big());
    }
    Ok(bytes)
}

/// [`read_bounded`] as UTF-8 text; text that is not UTF-8 is refused without being quoted.
pub fn read_text_bounded(path: &Path, limit: u64, needed_by: &str) -> Result<String, DataError> {
    let bytes = read_bounded(path, limit, needed_by)?;
    String::from_utf8(bytes).map_err(|e| DataError::Corrupt {
        path: path.to_path_buf(),
        reason: format!(
            "is not UTF-8 text (invalid byte at offset {}), so it is not {needed_by}",
            e.utf8_error().valid_up_to()
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_over_the_bound_and_non_files_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.txt");
        std::fs::write(&p, vec![b'a'; 101]).unwrap();
        let e = read_bounded(&p, 100, "a split file")
            .unwrap_err()
            .to_string();
        assert!(e.contains("big.txt") && e.contains("100 bytes"), "{e}");
        assert!(!e.contains("aaa"), "{e}");
        assert_eq!(read_bounded(&p, 101, "x").unwrap().len(), 101);
        let e = read_bounded(dir.path(), 100, "a split file").unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let e = read_bounded(&dir.path().join("nope"), 100, "a split file").unwrap_err();
        assert!(matches!(e, DataError::Missing { .. }), "{e}");
    }

    #[test]
    fn text_that_is_not_utf8_is_refused_without_its_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bin");
        std::fs::write(&p, b"secret\xff\xfe").unwrap();
        let e = read_text_bounded(&p, 100, "a split file")
            .unwrap_err()
            .to_string();
        assert!(e.contains("offset 6") && !e.contains("secret"), "{e}");
    }
}
