//! Reading a state dict from a `.pth` file, in either layout `torch.save` has used:
//!
//! * the zip layout (PyTorch ≥ 1.6): `ARCHIVE/data.pkl` holds the pickled dict, whose tensors refer by
//!   persistent id to the storages `ARCHIVE/data/KEY`;
//! * the legacy stream (PyTorch < 1.6, e.g. 0.4.1, which Monodepth2's published models were saved with): five
//!   pickles one after the other (a magic number, the protocol version 1001, system information, the dict,
//!   the list of storage keys), then each storage as an 8-byte little-endian element count and its bytes.
//!
//! The pickles are parsed by candle's reader. Of the dict's values, tensors and plain `int`/`bool` values are
//! kept in the file's order; anything else (`_metadata`, floats, strings) is skipped. A dict that holds no
//! tensor but a `state_dict` or `model` dict (a training checkpoint) is read through that inner dict.

use std::collections::HashMap;
use std::io::{BufRead, Cursor, Read};
use std::path::Path;

use candle_core::pickle::{Object, Stack};
use candle_core::DType;

use super::error::shown;
use super::storage::{rebuild, tensor_ref, RefError, TensorRef};
use super::{PthError, PthValue, StateDict};

/// The largest file read (ResNet18 state dicts are about 45 MB).
const MAX_FILE_BYTES: u64 = 2 << 30;
/// The largest pickle parsed.
const MAX_PICKLE_BYTES: u64 = 64 << 20;
/// The first pickle of the legacy format: protocol 2, LONG1 of 10 bytes holding 0x1950a86a20f9469cfc6c, STOP.
const LEGACY_MAGIC: [u8; 15] = [
    0x80, 0x02, 0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19, b'.',
];
/// The legacy format's protocol version.
const LEGACY_PROTOCOL: i32 = 1001;

/// Reads the state dict of a `.pth` file (see the module documentation).
pub fn read_state_dict(path: &Path) -> Result<StateDict, PthError> {
    let io = |source| PthError::Io {
        path: path.to_path_buf(),
        source,
    };
    if cfg!(target_endian = "big") {
        return Err(PthError::Unsupported {
            path: path.to_path_buf(),
            what: "reading on a big-endian machine".into(),
        });
    }
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > MAX_FILE_BYTES {
        return Err(PthError::TooLarge {
            path: path.to_path_buf(),
            bytes: len,
            limit: MAX_FILE_BYTES,
        });
    }
    let bytes = std::fs::read(path).map_err(io)?;
    if bytes.starts_with(b"PK\x03\x04") {
        read_zip(path, bytes)
    } else if bytes.starts_with(&LEGACY_MAGIC) {
        read_legacy(path, &bytes)
    } else if bytes.starts_with(b"\x80\x02") || bytes.starts_with(b"\x80\x04") {
        Err(not_pth(path, "a pickle without torch.save's magic number"))
    } else {
        Err(not_pth(
            path,
            "neither a zip archive nor a legacy torch file",
        ))
    }
}

fn not_pth(path: &Path, reason: &str) -> PthError {
    PthError::NotPth {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn corrupt(path: &Path, reason: impl Into<String>) -> PthError {
    PthError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// One pickle from `r` (up to its STOP), parsed by candle's reader, and every string key a dict received,
/// in the file's order: candle's reader stores each `SETITEMS` batch's items in reverse, so the caller puts
/// the state dict back in this order ([`in_file_order`]).
fn unpickle(
    path: &Path,
    r: &mut Cursor<&[u8]>,
    what: &str,
) -> Result<(Object, Vec<String>), PthError> {
    let parse_err = || corrupt(path, format!("the {what} pickle cannot be parsed"));
    let mut stack = Stack::empty();
    let mut keys = Vec::new();
    loop {
        let next = r.fill_buf().map_err(|_| parse_err())?.first().copied();
        let items = stack.stack();
        match next {
            // SETITEMS and DICT take the key/value pairs above the last mark.
            Some(b'u') | Some(b'd') => {
                if let Some(mark) = items.iter().rposition(|o| *o == Object::Mark) {
                    keys.extend(items[mark + 1..].iter().step_by(2).filter_map(|k| match k {
                        Object::Unicode(k) => Some(k.clone()),
                        _ => None,
                    }));
                }
            }
            // SETITEM: key and value on top.
            Some(b's') if items.len() >= 2 => {
                if let Object::Unicode(k) = &items[items.len() - 2] {
                    keys.push(k.clone());
                }
            }
            _ => {}
        }
        if stack.read(r).map_err(|_| parse_err())? {
            break;
        }
    }
    let obj = stack
        .finalize()
        .map_err(|_| corrupt(path, format!("the {what} pickle is empty")))?;
    Ok((obj, keys))
}

/// `items` sorted by where their key first appears in `keys` (the file's order).
fn in_file_order(mut items: Vec<(Object, Object)>, keys: &[String]) -> Vec<(Object, Object)> {
    let mut first: HashMap<&str, usize> = HashMap::with_capacity(keys.len());
    for (i, k) in keys.iter().enumerate() {
        first.entry(k.as_str()).or_insert(i);
    }
    items.sort_by_key(|(k, _)| match k {
        Object::Unicode(k) => first.get(k.as_str()).copied().unwrap_or(usize::MAX),
        _ => usize::MAX,
    });
    items
}

/// The dict holding the weights: the top-level one, or a `state_dict`/`model` dict inside it.
fn weights_dict(path: &Path, obj: Object) -> Result<Vec<(Object, Object)>, PthError> {
    let Object::Dict(items) = obj else {
        return Err(corrupt(
            path,
            "the pickled object is not a dict (save model.state_dict(), not the model)",
        ));
    };
    let has_tensor = items
        .iter()
        .any(|(_, v)| !matches!(tensor_ref(v), Err(RefError::NotTensor)));
    if has_tensor {
        return Ok(items);
    }
    for key in ["state_dict", "model"] {
        if let Some((_, Object::Dict(inner))) = items
            .iter()
            .find(|(k, v)| *k == Object::Unicode(key.into()) && matches!(v, Object::Dict(_)))
        {
            return Ok(inner.clone());
        }
    }
    Ok(items)
}

/// The dict's entries in order: tensor references, ints and bools.
enum Entry {
    Tensor(TensorRef),
    Value(PthValue),
}

fn entries(path: &Path, items: Vec<(Object, Object)>) -> Result<Vec<(String, Entry)>, PthError> {
    let mut out = Vec::with_capacity(items.len());
    for (k, v) in items {
        let Object::Unicode(name) = k else { continue };
        let entry = match v {
            Object::Int(i) => Entry::Value(PthValue::Int(i64::from(i))),
            Object::Long(i) => Entry::Value(PthValue::Int(i)),
            Object::Bool(b) => Entry::Value(PthValue::Bool(b)),
            other => match tensor_ref(&other) {
                Ok(r) => Entry::Tensor(r),
                Err(RefError::NotTensor) => continue,
                Err(RefError::Unsupported(what)) => {
                    return Err(PthError::Unsupported {
                        path: path.to_path_buf(),
                        what: format!("{what} (entry {})", shown(&name)),
                    })
                }
                Err(RefError::Malformed(why)) => {
                    return Err(corrupt(path, format!("entry {}: {why}", shown(&name))))
                }
            },
        };
        out.push((name, entry));
    }
    Ok(out)
}

/// Rebuilds every tensor from the storages (`storages[key]` = its bytes) into the state dict.
fn assemble(
    path: &Path,
    items: Vec<(String, Entry)>,
    storages: &HashMap<String, Vec<u8>>,
) -> Result<StateDict, PthError> {
    let mut sd = StateDict::new();
    for (name, entry) in items {
        let value = match entry {
            Entry::Value(v) => v,
            Entry::Tensor(r) => {
                let bytes = storages.get(&r.key).ok_or_else(|| {
                    corrupt(
                        path,
                        format!("entry {}: its storage is missing", shown(&name)),
                    )
                })?;
                let t = rebuild(&r, bytes)
                    .map_err(|why| corrupt(path, format!("entry {}: {why}", shown(&name))))?;
                PthValue::Tensor(t)
            }
        };
        sd.push(name, value);
    }
    Ok(sd)
}

/// The storage keys the entries use, with the dtype each is read as (one dtype per storage).
fn storage_dtypes(
    path: &Path,
    items: &[(String, Entry)],
) -> Result<HashMap<String, DType>, PthError> {
    let mut dtypes: HashMap<String, DType> = HashMap::new();
    for (name, e) in items {
        if let Entry::Tensor(r) = e {
            if let Some(d) = dtypes.insert(r.key.clone(), r.dtype) {
                if d != r.dtype {
                    return Err(corrupt(
                        path,
                        format!("entry {}: its storage is used with two dtypes", shown(name)),
                    ));
                }
            }
        }
    }
    Ok(dtypes)
}

/// The dtype of every storage a tensor anywhere in `obj` refers to (nesting followed to a fixed depth).
fn all_storage_dtypes(obj: &Object, out: &mut HashMap<String, DType>, depth: usize) {
    if depth > 32 {
        return;
    }
    if let Ok(r) = tensor_ref(obj) {
        out.entry(r.key).or_insert(r.dtype);
        return;
    }
    let children: Vec<&Object> = match obj {
        Object::Dict(items) => items.iter().flat_map(|(k, v)| [k, v]).collect(),
        Object::List(items) | Object::Tuple(items) => items.iter().collect(),
        Object::Reduce { callable, args } | Object::Build { callable, args } => {
            vec![callable.as_ref(), args.as_ref()]
        }
        Object::PersistentLoad(inner) => vec![inner.as_ref()],
        _ => Vec::new(),
    };
    for c in children {
        all_storage_dtypes(c, out, depth + 1);
    }
}

fn read_zip(path: &Path, bytes: Vec<u8>) -> Result<StateDict, PthError> {
    let zip_err = |e: zip::result::ZipError| corrupt(path, format!("zip archive: {e}"));
    let mut zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(zip_err)?;
    let pkl_names: Vec<String> = zip
        .file_names()
        .filter_map(|n| n.ok().map(|n| n.into_owned()))
        .filter(|n| n.ends_with("/data.pkl") && n.matches('/').count() == 1)
        .collect();
    let pkl_name = match pkl_names.as_slice() {
        [one] => one.clone(),
        [] => return Err(not_pth(path, "a zip archive without ARCHIVE/data.pkl")),
        _ => return Err(not_pth(path, "a zip archive with several data.pkl")),
    };
    let archive = pkl_name.trim_end_matches("data.pkl").to_string();
    let read_entry = |zip: &mut zip::ZipArchive<Cursor<Vec<u8>>>,
                      name: &str,
                      limit: u64|
     -> Result<Vec<u8>, PthError> {
        let f = zip.by_name(name).map_err(zip_err)?;
        if f.size() > limit {
            return Err(PthError::TooLarge {
                path: path.to_path_buf(),
                bytes: f.size(),
                limit,
            });
        }
        let mut buf = Vec::with_capacity(f.size() as usize);
        f.take(limit)
            .read_to_end(&mut buf)
            .map_err(|e| corrupt(path, format!("{}: {e}", shown(name))))?;
        Ok(buf)
    };
    let pkl = read_entry(&mut zip, &pkl_name, MAX_PICKLE_BYTES)?;
    let (obj, keys) = unpickle(path, &mut Cursor::new(pkl.as_slice()), "state dict")?;
    let items = entries(path, in_file_order(weights_dict(path, obj)?, &keys))?;
    let dtypes = storage_dtypes(path, &items)?;
    let mut storages = HashMap::with_capacity(dtypes.len());
    for key in dtypes.keys() {
        let name = format!("{archive}data/{key}");
        let data = read_entry(&mut zip, &name, MAX_FILE_BYTES)?;
        storages.insert(key.clone(), data);
    }
    assemble(path, items, &storages)
}

fn read_legacy(path: &Path, bytes: &[u8]) -> Result<StateDict, PthError> {
    let mut r = Cursor::new(bytes);
    r.set_position(LEGACY_MAGIC.len() as u64);
    match unpickle(path, &mut r, "protocol version")?.0 {
        Object::Int(LEGACY_PROTOCOL) => {}
        _ => return Err(corrupt(path, "unknown legacy protocol version")),
    }
    let (sys_info, _) = unpickle(path, &mut r, "system information")?;
    let little = match &sys_info {
        Object::Dict(items) => items.iter().any(|(k, v)| {
            *k == Object::Unicode("little_endian".into()) && *v == Object::Bool(true)
        }),
        _ => false,
    };
    if !little {
        return Err(PthError::Unsupported {
            path: path.to_path_buf(),
            what: "a file saved on a big-endian machine".into(),
        });
    }
    let (obj, dict_keys) = unpickle(path, &mut r, "state dict")?;
    // Every storage of the stream, also those of values not kept, to step over their bytes.
    let mut dtypes = HashMap::new();
    all_storage_dtypes(&obj, &mut dtypes, 0);
    let items = entries(path, in_file_order(weights_dict(path, obj)?, &dict_keys))?;
    dtypes.extend(storage_dtypes(path, &items)?);
    let keys = match unpickle(path, &mut r, "storage keys")?.0 {
        Object::List(keys) => keys,
        _ => return Err(corrupt(path, "the storage keys are not a list")),
    };
    let mut storages = HashMap::with_capacity(keys.len());
    for key in keys {
        let Object::Unicode(key) = key else {
            return Err(corrupt(path, "a storage key is not a string"));
        };
        let elem = match dtypes.get(&key) {
            Some(d) => d.size_in_bytes() as u64,
            // A storage no tensor refers to: its element size is unknown, and nothing after it can be found.
            None => {
                return Err(corrupt(path, "a storage that no tensor refers to"));
            }
        };
        let mut count = [0u8; 8];
        r.read_exact(&mut count)
            .map_err(|_| corrupt(path, "the file ends inside a storage header"))?;
        let count = u64::from_le_bytes(count);
        let start = r.position();
        let len = count
            .checked_mul(elem)
            .filter(|n| {
                start
                    .checked_add(*n)
                    .is_some_and(|end| end <= bytes.len() as u64)
            })
            .ok_or_else(|| corrupt(path, "a storage runs past the end of the file"))?;
        let data = bytes[start as usize..(start + len) as usize].to_vec();
        r.set_position(start + len);
        storages.insert(key, data);
    }
    assemble(path, items, &storages)
}
