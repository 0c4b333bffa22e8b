//! NumPy `.npy` and `.npz` files for plain little-endian `float32` and `uint8` arrays.
//!
//! Format (NumPy's `format.py`, version 1.0): the magic `\x93NUMPY`, the version bytes `1 0`, a
//! little-endian `u16` header length, then an ASCII Python dict literal
//! `{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }` padded with spaces and ending in
//! `\n` so that the data starts at a multiple of 64 bytes, then the raw C-order data.
//! Versions 2.0 and 3.0 (a `u32` header length) are read as well.
//!
//! Object arrays (`descr` `'|O'`, a pickle after the header) are read by [`value_from_npy_bytes`] and
//! [`read_npz_member`] when their elements are `float32` arrays, the layout numpy writes for a list of maps of
//! different sizes (see [`object_array`]).
//!
//! An `.npz` is a zip archive whose members are `<name>.npy`; [`write_npz`] deflates them like
//! `np.savez_compressed`. Written archives are byte-for-byte reproducible: every member carries
//! the zip epoch (1980-01-01 00:00) as its timestamp and fixed permissions.
//!
//! Errors name the file, never quote more of it than a short sanitised excerpt (a dtype, a member name),
//! and sizes taken from a file are checked before anything is allocated for them.

use std::collections::BTreeMap;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

pub mod object_array;

pub use object_array::ObjectArray;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Longest name (dtype, archive member) an error quotes.
const NAME_CHARS: usize = 32;
/// Most archive members a missing-member error lists.
const LISTED_MEMBERS: usize = 8;
/// The most bytes reserved up front for a member, whatever size its zip header claims.
const MAX_RESERVE: u64 = 64 << 20;

fn quote(name: &str) -> String {
    crate::data::excerpt::excerpt(name, NAME_CHARS)
}

/// What can go wrong reading or writing `.npy` / `.npz` data.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{what}: not a .npy array ({reason})")]
    Format { what: String, reason: String },
    #[error("{what}: dtype {descr:?} is not supported (only '<f4' and '|u1'); re-save the array as float32 or uint8")]
    UnsupportedDtype { what: String, descr: String },
    #[error("{what}: Fortran-ordered arrays are not supported; re-save with np.ascontiguousarray")]
    FortranOrder { what: String },
    #[error("{path}: zip archive error: {source}")]
    Zip {
        path: PathBuf,
        #[source]
        source: zip::result::ZipError,
    },
    #[error("{what}: not an object array of float32 maps as numpy writes it: {reason}")]
    ObjectArray { what: String, reason: String },
    #[error("{path}: the archive has no member {name:?} (it has: {found})")]
    MissingMember {
        path: PathBuf,
        name: String,
        found: String,
    },
    #[error("array {name:?}: shape {shape:?} holds {expected} values but {actual} were given")]
    ShapeMismatch {
        name: String,
        shape: Vec<usize>,
        expected: usize,
        actual: usize,
    },
}

/// The element data of an array, in C (row-major) order.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

impl NpyData {
    pub fn len(&self) -> usize {
        match self {
            NpyData::F32(v) => v.len(),
            NpyData::U8(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn descr(&self) -> &'static str {
        match self {
            NpyData::F32(_) => "<f4",
            NpyData::U8(_) => "|u1",
        }
    }
}

/// An n-dimensional array: its shape and its data.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: NpyData,
}

impl NpyArray {
    /// Builds an array, checking that the shape holds exactly `data.len()` values.
    pub fn new(name: &str, shape: Vec<usize>, data: NpyData) -> Result<Self, NpyError> {
        let expected: usize = shape.iter().product();
        if expected != data.len() {
            return Err(NpyError::ShapeMismatch {
                name: name.to_string(),
                shape,
                expected,
                actual: data.len(),
            });
        }
        Ok(Self { shape, data })
    }

    /// The data as `f32`, if the array is `float32`.
    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            NpyData::F32(v) => Some(v),
            NpyData::U8(_) => None,
        }
    }

    /// The data as `u8`, if the array is `uint8`.
    pub fn as_u8(&self) -> Option<&[u8]> {
        match &self.data {
            NpyData::U8(v) => Some(v),
            NpyData::F32(_) => None,
        }
    }
}

/// The header dict as written: `shape` as a Python tuple (a one-element tuple keeps its comma).
fn header_dict(array: &NpyArray) -> String {
    let shape = match array.shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", array.shape[0]),
        _ => format!(
            "({})",
            array
                .shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
        array.data.descr(),
        shape
    )
}

/// Serialises one array in `.npy` format (version 1.0).
pub fn to_npy_bytes(array: &NpyArray) -> Vec<u8> {
    let dict = header_dict(array);
    // magic(6) + version(2) + header length(2) + dict + padding + '\n' ≡ 0 (mod 64)
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1;
    let padding = (64 - unpadded % 64) % 64;
    let header_len = dict.len() + padding + 1;
    let mut out = Vec::with_capacity(unpadded + padding + array.data.len() * 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    // The dict of a plain array is far below u16::MAX bytes.
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', padding));
    out.push(b'\n');
    match &array.data {
        NpyData::F32(v) => {
            for x in v {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        NpyData::U8(v) => out.extend_from_slice(v),
    }
    out
}

/// The parsed header of a `.npy` file, kept general so that other dtypes can be added.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyHeader {
    pub descr: String,
    pub fortran_order: bool,
    pub shape: Vec<usize>,
    /// Byte offset of the data from the start of the `.npy` bytes.
    pub data_offset: usize,
}

fn format_err(what: &str, reason: impl Into<String>) -> NpyError {
    NpyError::Format {
        what: what.to_string(),
        reason: reason.into(),
    }
}

/// Reads the header of `.npy` bytes; `what` names the source in errors.
pub fn parse_header(bytes: &[u8], what: &str) -> Result<NpyHeader, NpyError> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(format_err(what, "missing the \\x93NUMPY magic"));
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(format_err(what, "truncated header"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(format_err(what, format!("unknown format version {v}"))),
    };
    let end = start + header_len;
    if bytes.len() < end {
        return Err(format_err(what, "truncated header"));
    }
    let text = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| format_err(what, "header is not text"))?;
    let descr = dict_value(text, "descr")
        .and_then(|v| {
            let v = v.trim();
            v.strip_prefix('\'')
                .and_then(|s| s.split('\'').next())
                .map(str::to_string)
        })
        .ok_or_else(|| format_err(what, "header has no 'descr'"))?;
    let fortran_order = match dict_value(text, "fortran_order").map(str::trim) {
        Some(v) if v.starts_with("True") => true,
        Some(v) if v.starts_with("False") => false,
        _ => return Err(format_err(what, "header has no 'fortran_order'")),
    };
    let shape_text = dict_value(text, "shape")
        .and_then(|v| {
            let v = v.trim_start();
            let open = v.strip_prefix('(')?;
            open.split(')').next()
        })
        .ok_or_else(|| format_err(what, "header has no 'shape'"))?;
    let mut shape = Vec::new();
    for part in shape_text.split(',') {
        let part = part.trim();
        if part.is_empty() {
            continue;
        }
        let dim = part.trim_end_matches('L').parse::<usize>().map_err(|_| {
            format_err(
                what,
                format!("shape entry {} is not a size", shape.len() + 1),
            )
        })?;
        shape.push(dim);
    }
    Ok(NpyHeader {
        descr,
        fortran_order,
        shape,
        data_offset: end,
    })
}

/// The text after `'key':` in a Python dict literal.
fn dict_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    let pattern_single = format!("'{key}':");
    let pattern_double = format!("\"{key}\":");
    let pos = text
        .find(&pattern_single)
        .map(|p| p + pattern_single.len())
        .or_else(|| text.find(&pattern_double).map(|p| p + pattern_double.len()))?;
    Some(&text[pos..])
}

/// Parses `.npy` bytes holding a `float32` or `uint8` array; `what` names the source in errors.
pub fn from_npy_bytes(bytes: &[u8], what: &str) -> Result<NpyArray, NpyError> {
    let header = parse_header(bytes, what)?;
    if header.fortran_order {
        return Err(NpyError::FortranOrder {
            what: what.to_string(),
        });
    }
    let count = header
        .shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| format_err(what, "the shape holds more values than memory can"))?;
    let body = &bytes[header.data_offset..];
    let data = match header.descr.as_str() {
        "<f4" => {
            let need = count
                .checked_mul(4)
                .ok_or_else(|| format_err(what, "the shape holds more values than memory can"))?;
            if body.len() < need {
                return Err(format_err(
                    what,
                    format!("expected {need} data bytes, found {}", body.len()),
                ));
            }
            NpyData::F32(
                body[..need]
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            )
        }
        "|u1" | "<u1" => {
            if body.len() < count {
                return Err(format_err(
                    what,
                    format!("expected {count} data bytes, found {}", body.len()),
                ));
            }
            NpyData::U8(body[..count].to_vec())
        }
        other => {
            return Err(NpyError::UnsupportedDtype {
                what: what.to_string(),
                descr: quote(other),
            })
        }
    };
    Ok(NpyArray {
        shape: header.shape,
        data,
    })
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> NpyError + '_ {
    move |source| NpyError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes one array to a `.npy` file.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<(), NpyError> {
    std::fs::write(path, to_npy_bytes(array)).map_err(io_err(path))
}

/// Reads a `.npy` file holding a `float32` or `uint8` array.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    from_npy_bytes(&bytes, &path.display().to_string())
}

/// Writes named arrays into a deflated `.npz` archive (like `np.savez_compressed`), members in
/// the map's (sorted) order. The output is reproducible byte for byte.
pub fn write_npz(path: &Path, arrays: &BTreeMap<String, NpyArray>) -> Result<(), NpyError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    write_npz_to(std::io::BufWriter::new(file), arrays, path)?;
    Ok(())
}

/// Writes the `.npz` archive into any seekable writer; `path` names it in errors.
pub fn write_npz_to<W: Write + Seek>(
    writer: W,
    arrays: &BTreeMap<String, NpyArray>,
    path: &Path,
) -> Result<W, NpyError> {
    let zip_err = |source| NpyError::Zip {
        path: path.to_path_buf(),
        source,
    };
    let mut zip = zip::ZipWriter::new(writer);
    for (name, array) in arrays {
        let bytes = to_npy_bytes(array);
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .last_modified_time(zip::DateTime::default())
            .unix_permissions(0o644)
            .large_file(bytes.len() as u64 >= u32::MAX as u64);
        zip.start_file(format!("{name}.npy"), options)
            .map_err(zip_err)?;
        zip.write_all(&bytes).map_err(io_err(path))?;
    }
    zip.finish().map_err(zip_err)
}

/// Reads every `float32`/`uint8` member of an `.npz` archive, keyed by name without `.npy`.
pub fn read_npz(path: &Path) -> Result<BTreeMap<String, NpyArray>, NpyError> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    read_npz_from(std::io::BufReader::new(file), path)
}

/// Reads an `.npz` archive from any seekable reader; `path` names it in errors.
pub fn read_npz_from<R: Read + Seek>(
    reader: R,
    path: &Path,
) -> Result<BTreeMap<String, NpyArray>, NpyError> {
    let zip_err = |source| NpyError::Zip {
        path: path.to_path_buf(),
        source,
    };
    let mut archive = zip::ZipArchive::new(reader).map_err(zip_err)?;
    let mut out = BTreeMap::new();
    for i in 0..archive.len() {
        let mut member = archive.by_index(i).map_err(zip_err)?;
        let member_name = member.name().map_err(zip_err)?.to_string();
        let mut bytes = Vec::with_capacity(member.size().min(MAX_RESERVE) as usize);
        member.read_to_end(&mut bytes).map_err(io_err(path))?;
        let what = format!("{}:{}", path.display(), quote(&member_name));
        let array = from_npy_bytes(&bytes, &what)?;
        let key = member_name
            .strip_suffix(".npy")
            .unwrap_or(&member_name)
            .to_string();
        out.insert(key, array);
    }
    Ok(out)
}

/// A `.npy` array as `np.load(..., allow_pickle=True)` gives it, for the layouts this project reads.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyValue {
    /// A plain `float32` or `uint8` array.
    Array(NpyArray),
    /// An object array whose elements are `float32` arrays.
    Objects(ObjectArray),
}

/// Parses `.npy` bytes holding a plain array or an object array of `float32` arrays.
pub fn value_from_npy_bytes(bytes: &[u8], what: &str) -> Result<NpyValue, NpyError> {
    let header = parse_header(bytes, what)?;
    if header.descr != "|O" {
        return from_npy_bytes(bytes, what).map(NpyValue::Array);
    }
    if header.fortran_order && header.shape.len() > 1 {
        return Err(NpyError::FortranOrder {
            what: what.to_string(),
        });
    }
    object_array::parse_object_array(&bytes[header.data_offset..], &header.shape, what)
        .map(NpyValue::Objects)
}

/// Reads one member (`name`, without `.npy`) of an `.npz` archive, plain or object array.
pub fn read_npz_member(path: &Path, name: &str) -> Result<NpyValue, NpyError> {
    let zip_err = |source| NpyError::Zip {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let mut archive = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(zip_err)?;
    let member_name = format!("{name}.npy");
    let index = match archive.index_for_name(&member_name) {
        Some(i) => i,
        None => {
            // Only the archive's arrays, sanitised and few: the archive may not be an .npz at all.
            let arrays: Vec<String> = archive
                .file_names()
                .filter_map(Result::ok)
                .filter_map(|n| n.strip_suffix(".npy").map(quote))
                .collect();
            let mut found = arrays
                .iter()
                .take(LISTED_MEMBERS)
                .cloned()
                .collect::<Vec<_>>()
                .join(", ");
            if arrays.len() > LISTED_MEMBERS {
                found.push_str(&format!(" and {} more", arrays.len() - LISTED_MEMBERS));
            }
            if arrays.is_empty() {
                found = format!("no .npy member among {}", archive.len());
            }
            return Err(NpyError::MissingMember {
                path: path.to_path_buf(),
                name: name.to_string(),
                found,
            });
        }
    };
    let mut member = archive.by_index(index).map_err(zip_err)?;
    let mut bytes = Vec::with_capacity(member.size().min(MAX_RESERVE) as usize);
    member.read_to_end(&mut bytes).map_err(io_err(path))?;
    value_from_npy_bytes(&bytes, &format!("{}:{member_name}", path.display()))
}
