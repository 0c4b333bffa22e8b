//! The storages of a `.pth` file: the dtype each storage class stands for, and a tensor rebuilt from a
//! storage's little-endian bytes with the offset, size and stride `_rebuild_tensor_v2` was called with, every
//! size checked against the bytes that are really there.

use candle_core::pickle::Object;
use candle_core::{DType, Device, Tensor};

/// The dtype of a `torch.*Storage` class, and its element size in bytes.
pub(super) fn storage_dtype(class_name: &str) -> Option<DType> {
    Some(match class_name {
        "FloatStorage" => DType::F32,
        "DoubleStorage" => DType::F64,
        "HalfStorage" => DType::F16,
        "BFloat16Storage" => DType::BF16,
        "LongStorage" => DType::I64,
        "ByteStorage" => DType::U8,
        _ => return None,
    })
}

/// The storage class name a dtype is written as.
pub(super) fn storage_class(dtype: DType) -> Option<&'static str> {
    Some(match dtype {
        DType::F32 => "FloatStorage",
        DType::I64 => "LongStorage",
        _ => return None,
    })
}

/// What `_rebuild_tensor_v2(storage, offset, size, stride, ...)` was called with.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct TensorRef {
    /// The storage's key (its file in the zip layout, its place in the legacy stream).
    pub key: String,
    pub dtype: DType,
    /// Elements the storage holds, as its persistent id says.
    pub storage_numel: u64,
    /// Offset of the tensor's first element in the storage, in elements.
    pub offset: u64,
    pub size: Vec<usize>,
    pub stride: Vec<usize>,
}

/// Largest offset, size or stride taken from a file (2^40 elements: far beyond any state dict).
const MAX_INDEX: i64 = 1 << 40;

fn index(o: &Object) -> Option<u64> {
    match o {
        Object::Int(v) if *v >= 0 => Some(*v as u64),
        Object::Long(v) if (0..=MAX_INDEX).contains(v) => Some(*v as u64),
        _ => None,
    }
    .filter(|v| *v <= MAX_INDEX as u64)
}

fn index_tuple(o: &Object) -> Option<Vec<usize>> {
    match o {
        Object::Tuple(items) => items
            .iter()
            .map(|v| index(v).and_then(|v| usize::try_from(v).ok()))
            .collect(),
        _ => None,
    }
}

/// Why an entry that looks like a tensor cannot be rebuilt.
#[derive(Debug, PartialEq)]
pub(super) enum RefError {
    /// Not a `_rebuild_tensor_v2` call at all (another kind of value): not an error, the entry is skipped.
    NotTensor,
    /// A tensor of a kind this reader does not handle.
    Unsupported(String),
    /// A tensor whose arguments are malformed.
    Malformed(&'static str),
}

/// The arguments of the `_rebuild_tensor_v2` call `value` stands for (also inside `_rebuild_parameter`).
pub(super) fn tensor_ref(value: &Object) -> Result<TensorRef, RefError> {
    let Object::Reduce { callable, args } = value else {
        return Err(RefError::NotTensor);
    };
    let (module, class) = match callable.as_ref() {
        Object::Class {
            module_name,
            class_name,
        } => (module_name.as_str(), class_name.as_str()),
        _ => return Err(RefError::NotTensor),
    };
    if module == "torch._utils" && class == "_rebuild_parameter" {
        // _rebuild_parameter(data, requires_grad, backward_hooks): data is the tensor.
        return match args.as_ref() {
            Object::Tuple(items) if !items.is_empty() => tensor_ref(&items[0]),
            _ => Err(RefError::Malformed("a parameter without its tensor")),
        };
    }
    if module != "torch._utils" || class != "_rebuild_tensor_v2" {
        return Err(RefError::NotTensor);
    }
    let Object::Tuple(items) = args.as_ref() else {
        return Err(RefError::Malformed("tensor arguments are not a tuple"));
    };
    if items.len() < 4 {
        return Err(RefError::Malformed("too few tensor arguments"));
    }
    let Object::PersistentLoad(pid) = &items[0] else {
        return Err(RefError::Malformed(
            "the tensor's storage is not a persistent id",
        ));
    };
    let Object::Tuple(pid) = pid.as_ref() else {
        return Err(RefError::Malformed("the storage id is not a tuple"));
    };
    // ('storage', torch.<Kind>Storage, key, location, numel[, view_metadata])
    if pid.len() < 5 || pid[0] != Object::Unicode("storage".into()) {
        return Err(RefError::Malformed(
            "the storage id is not ('storage', class, key, location, numel)",
        ));
    }
    if pid.len() > 5 && pid[5] != Object::None {
        return Err(RefError::Unsupported(
            "a storage view (a tensor sharing part of another's storage, legacy format)".into(),
        ));
    }
    let class_name = match &pid[1] {
        Object::Class {
            module_name,
            class_name,
        } if module_name == "torch" => class_name.as_str(),
        _ => {
            return Err(RefError::Malformed(
                "the storage class is not a torch class",
            ))
        }
    };
    let dtype = storage_dtype(class_name).ok_or_else(|| {
        RefError::Unsupported(format!(
            "storage type torch.{}",
            &class_name[..class_name.len().min(40)]
        ))
    })?;
    let key = match &pid[2] {
        Object::Unicode(k) if !k.is_empty() && k.len() <= 64 => k.clone(),
        _ => return Err(RefError::Malformed("the storage key is not a short string")),
    };
    let storage_numel =
        index(&pid[4]).ok_or(RefError::Malformed("the storage size is not a count"))?;
    let offset =
        index(&items[1]).ok_or(RefError::Malformed("the storage offset is not a count"))?;
    let size =
        index_tuple(&items[2]).ok_or(RefError::Malformed("the size is not a tuple of counts"))?;
    let stride =
        index_tuple(&items[3]).ok_or(RefError::Malformed("the stride is not a tuple of counts"))?;
    if size.len() != stride.len() {
        return Err(RefError::Malformed(
            "size and stride have different lengths",
        ));
    }
    Ok(TensorRef {
        key,
        dtype,
        storage_numel,
        offset,
        size,
        stride,
    })
}

/// The row-major strides of `size`.
fn contiguous_strides(size: &[usize]) -> Vec<usize> {
    let mut strides = vec![1usize; size.len()];
    for i in (0..size.len().saturating_sub(1)).rev() {
        strides[i] = strides[i + 1].saturating_mul(size[i + 1]);
    }
    strides
}

/// The tensor `r` describes, from its storage's bytes (`bytes.len()` must cover the storage's declared size).
pub(super) fn rebuild(r: &TensorRef, bytes: &[u8]) -> Result<Tensor, String> {
    let elem = r.dtype.size_in_bytes() as u64;
    let declared = r
        .storage_numel
        .checked_mul(elem)
        .ok_or("the storage size overflows")?;
    if declared > bytes.len() as u64 {
        return Err(format!(
            "the storage holds {} bytes but its id declares {declared}",
            bytes.len()
        ));
    }
    let numel = r
        .size
        .iter()
        .try_fold(1u64, |acc, &d| acc.checked_mul(d as u64))
        .ok_or("the tensor size overflows")?;
    let singleton_ok = r
        .size
        .iter()
        .zip(&r.stride)
        .zip(contiguous_strides(&r.size))
        .all(|((&d, &s), c)| d <= 1 || s == c);
    if !singleton_ok {
        return Err("non-contiguous tensors are not supported".into());
    }
    let end = r
        .offset
        .checked_add(numel)
        .ok_or("the tensor's extent overflows")?;
    if end > r.storage_numel {
        return Err(format!(
            "the tensor needs elements {}..{end} of a storage of {}",
            r.offset, r.storage_numel
        ));
    }
    let start = (r.offset * elem) as usize;
    let stop = (end * elem) as usize;
    Tensor::from_raw_buffer(&bytes[start..stop], r.dtype, &r.size, &Device::Cpu)
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strides_are_row_major() {
        assert_eq!(contiguous_strides(&[2, 3, 4]), vec![12, 4, 1]);
        assert_eq!(contiguous_strides(&[]), Vec::<usize>::new());
    }

    #[test]
    fn a_tensor_past_its_storage_is_refused() {
        let r = TensorRef {
            key: "0".into(),
            dtype: DType::F32,
            storage_numel: 4,
            offset: 2,
            size: vec![3],
            stride: vec![1],
        };
        let err = rebuild(&r, &[0u8; 16]).unwrap_err();
        assert!(err.contains("elements 2..5"), "{err}");
        // and a storage shorter than its declared size
        let r = TensorRef { offset: 0, ..r };
        assert!(rebuild(&r, &[0u8; 8]).unwrap_err().contains("declares 16"));
    }
}
