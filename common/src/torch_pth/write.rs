//! Writing a state dict in the zip layout `torch.save` uses since PyTorch 1.6, which `torch.load` of every
//! version since reads:
//!
//! * `ARCHIVE/data.pkl`: the pickled `collections.OrderedDict` (protocol 2), each tensor as
//!   `torch._utils._rebuild_tensor_v2(storage, 0, size, stride, False, OrderedDict())` whose storage is the
//!   persistent id `('storage', torch.FloatStorage | torch.LongStorage, KEY, 'cpu', numel)`;
//! * `ARCHIVE/byteorder` (`little`), `ARCHIVE/data/KEY` (the storage's raw little-endian bytes, one per tensor,
//!   keys `0`, `1`, … in the dict's order) and `ARCHIVE/version` (`3`);
//!
//! every entry stored uncompressed, its data aligned to 64 bytes as PyTorch aligns it. `ARCHIVE` is the file's
//! stem, as `torch.save` names it.

use std::io::{Cursor, Write};
use std::path::Path;

use candle_core::{DType, Tensor};
use zip::write::SimpleFileOptions;

use super::pickle_writer::{PickleWriter, BATCH};
use super::storage::storage_class;
use super::{PthError, PthValue, StateDict};

/// Data alignment of the entries (PyTorch's `.storage_alignment`).
const ALIGNMENT: u16 = 64;

/// The contiguous little-endian bytes and row-major strides of a tensor the writer supports.
fn storage_bytes(t: &Tensor) -> Result<(Vec<u8>, Vec<usize>), String> {
    let flat = t.flatten_all().map_err(|e| e.to_string())?;
    let bytes: Vec<u8> = match t.dtype() {
        DType::F32 => {
            let v: Vec<f32> = flat.to_vec1().map_err(|e| e.to_string())?;
            v.iter().flat_map(|x| x.to_le_bytes()).collect()
        }
        DType::I64 => {
            let v: Vec<i64> = flat.to_vec1().map_err(|e| e.to_string())?;
            v.iter().flat_map(|x| x.to_le_bytes()).collect()
        }
        other => {
            return Err(format!(
                "dtype {other:?}: only float32 and int64 are written"
            ))
        }
    };
    let dims = t.dims();
    let mut stride = vec![1usize; dims.len()];
    for i in (0..dims.len().saturating_sub(1)).rev() {
        stride[i] = stride[i + 1] * dims[i + 1];
    }
    Ok((bytes, stride))
}

/// The bytes of a `.pth` holding `sd`, with the archive folder `archive`.
pub fn state_dict_bytes(archive: &str, sd: &StateDict, path: &Path) -> Result<Vec<u8>, PthError> {
    let write_err = |name: &str, reason: String| PthError::Write {
        path: path.to_path_buf(),
        name: name.to_string(),
        reason,
    };
    let mut storages: Vec<Vec<u8>> = Vec::new();
    let mut p = PickleWriter::new();
    p.global("collections", "OrderedDict");
    p.tuple(0);
    p.reduce();
    for batch in sd.entries.chunks(BATCH) {
        p.mark();
        for (name, value) in batch {
            p.string(name);
            match value {
                PthValue::Int(v) => p.int(*v),
                PthValue::Bool(b) => p.bool(*b),
                PthValue::Tensor(t) => {
                    let class = storage_class(t.dtype()).ok_or_else(|| {
                        write_err(
                            name,
                            format!("dtype {:?}: only float32 and int64 are written", t.dtype()),
                        )
                    })?;
                    let (bytes, stride) = storage_bytes(t).map_err(|e| write_err(name, e))?;
                    let key = storages.len().to_string();
                    p.global("torch._utils", "_rebuild_tensor_v2");
                    p.mark();
                    p.mark();
                    p.string("storage");
                    p.global("torch", class);
                    p.string(&key);
                    p.string("cpu");
                    p.int(t.elem_count() as i64);
                    p.tuple(5);
                    p.persistent_id();
                    p.int(0);
                    p.int_tuple(t.dims());
                    p.int_tuple(&stride);
                    p.bool(false);
                    p.global("collections", "OrderedDict");
                    p.tuple(0);
                    p.reduce();
                    p.tuple(6);
                    p.reduce();
                    storages.push(bytes);
                }
            }
        }
        p.set_items();
    }
    let pickle = p.finish();

    let zip_err = |e: zip::result::ZipError| write_err("(archive)", e.to_string());
    let io_err = |e: std::io::Error| write_err("(archive)", e.to_string());
    let opts = SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .with_alignment(ALIGNMENT)
        .large_file(false);
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let entry = |zip: &mut zip::ZipWriter<Cursor<Vec<u8>>>, name: &str, data: &[u8]| {
        let opts = if data.len() >= u32::MAX as usize {
            opts.large_file(true)
        } else {
            opts
        };
        zip.start_file(format!("{archive}/{name}"), opts)
            .map_err(zip_err)?;
        zip.write_all(data).map_err(io_err)
    };
    entry(&mut zip, "data.pkl", &pickle)?;
    entry(&mut zip, "byteorder", b"little")?;
    for (key, bytes) in storages.iter().enumerate() {
        entry(&mut zip, &format!("data/{key}"), bytes)?;
    }
    entry(&mut zip, "version", b"3\n")?;
    Ok(zip.finish().map_err(zip_err)?.into_inner())
}

/// Writes `sd` to `path` as `torch.save` would (the archive folder is the file's stem), through a temporary
/// file beside it so that a reader never sees half a file.
pub fn write_state_dict(path: &Path, sd: &StateDict) -> Result<(), PthError> {
    let archive = path
        .file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| {
            !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        })
        .unwrap_or("archive");
    let bytes = state_dict_bytes(archive, sd, path)?;
    let io = |source| PthError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp_name = path.as_os_str().to_owned();
    tmp_name.push(".partial");
    let tmp = std::path::PathBuf::from(tmp_name);
    std::fs::write(&tmp, &bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}
