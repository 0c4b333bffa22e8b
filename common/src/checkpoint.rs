//! Branch checkpoints as safetensors: every variable (weights and BatchNorm statistics) under `model/`, the
//! Adam moments under `adam.m/` and `adam.v/`, and the step, optimiser step count, seed, branch and the job
//! spec in the header's metadata, so that a checkpoint alone can rebuild the network (eval, predict, export).

use std::collections::{BTreeMap, HashMap};

use candle_core::{DType, Device, Tensor};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// Written into every checkpoint's metadata as `format`.
pub const FORMAT: &str = "mdd-checkpoint-v1";
/// Refuse headers describing more tensors than this (a corrupt or hostile file).
pub const MAX_TENSORS: usize = 10_000;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a checkpoint of this project: {0}")]
    Format(String),
    #[error("checkpoint is corrupt: {0}")]
    Corrupt(String),
    #[error("checkpoint does not fit this network: {0}")]
    Mismatch(String),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// What a checkpoint holds once decoded (tensors on the CPU in f32).
pub struct Checkpoint {
    pub meta: BTreeMap<String, String>,
    pub tensors: HashMap<String, Tensor>,
}

impl Checkpoint {
    pub fn meta(&self, key: &str) -> Result<&str, CheckpointError> {
        self.meta
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| CheckpointError::Format(format!("metadata key '{key}' is missing")))
    }

    pub fn meta_u64(&self, key: &str) -> Result<u64, CheckpointError> {
        self.meta(key)?
            .parse()
            .map_err(|_| CheckpointError::Corrupt(format!("metadata '{key}' is not a number")))
    }

    /// Tensors under a prefix (`model/`, `adam.m/`, ...), keyed by the rest of the name.
    pub fn group(&self, prefix: &str) -> HashMap<&str, &Tensor> {
        self.tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(prefix).map(|n| (n, v)))
            .collect()
    }
}

/// Serialise named tensors (any float dtype, stored as f32) with metadata.
pub fn encode(
    tensors: &[(String, Tensor)],
    meta: &BTreeMap<String, String>,
) -> Result<Vec<u8>, CheckpointError> {
    let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let v: Vec<f32> = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
        bufs.push((
            name.clone(),
            t.dims().to_vec(),
            bytemuck::cast_slice(&v).to_vec(),
        ));
    }
    let views = bufs
        .iter()
        .map(|(n, s, b)| Ok((n.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| CheckpointError::Format(e.to_string()))?;
    let mut info: HashMap<String, String> =
        meta.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    info.insert("format".into(), FORMAT.into());
    safetensors::tensor::serialize(views, Some(info))
        .map_err(|e| CheckpointError::Format(e.to_string()))
}

/// Parse and check a checkpoint (format tag, dtypes, sizes).
pub fn decode(bytes: &[u8]) -> Result<Checkpoint, CheckpointError> {
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| CheckpointError::Corrupt(format!("unreadable header: {e}")))?;
    let meta: BTreeMap<String, String> = header
        .metadata()
        .as_ref()
        .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
        .unwrap_or_default();
    match meta.get("format") {
        Some(f) if f == FORMAT => {}
        Some(f) => {
            return Err(CheckpointError::Format(format!(
                "format '{f}', expected '{FORMAT}'"
            )))
        }
        None => {
            return Err(CheckpointError::Format(
                "no 'format' metadata (is this a plain safetensors file?)".into(),
            ))
        }
    }
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Corrupt(e.to_string()))?;
    if st.len() > MAX_TENSORS {
        return Err(CheckpointError::Corrupt(format!(
            "{} tensors (at most {MAX_TENSORS})",
            st.len()
        )));
    }
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(CheckpointError::Corrupt(format!(
                "{name}: dtype {:?}, expected F32",
                view.dtype()
            )));
        }
        let data: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
            return Err(CheckpointError::Corrupt(format!(
                "{name}: non-finite value at index {bad}"
            )));
        }
        tensors.insert(name, Tensor::from_vec(data, view.shape(), &Device::Cpu)?);
    }
    Ok(Checkpoint { meta, tensors })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let t = Tensor::new(&[[1.0f32, 2.0], [3.0, 4.0]], &Device::Cpu).unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("step".to_string(), "12".to_string());
        let bytes = encode(&[("model/w".into(), t)], &meta).unwrap();
        let ck = decode(&bytes).unwrap();
        assert_eq!(ck.meta_u64("step").unwrap(), 12);
        let w: Vec<Vec<f32>> = ck.group("model/")["w"].to_vec2().unwrap();
        assert_eq!(w, vec![vec![1.0, 2.0], vec![3.0, 4.0]]);
        assert!(matches!(
            decode(&bytes[..bytes.len() - 3]),
            Err(CheckpointError::Corrupt(_))
        ));
        assert!(decode(b"garbage").is_err());
        let plain = safetensors::tensor::serialize(
            vec![(
                "x".to_string(),
                TensorView::new(Dtype::F32, vec![1], &[0, 0, 0, 0]).unwrap(),
            )],
            None,
        )
        .unwrap();
        assert!(matches!(decode(&plain), Err(CheckpointError::Format(_))));
    }
}
