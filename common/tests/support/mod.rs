//! What several test files of the common crate share.

use mdd_common::train::BranchTrainer;
use std::collections::BTreeMap;

/// Every tensor of a trainer's checkpoint (weights, BatchNorm statistics, Adam moments), by name, as
/// raw bytes: two trainers in the same state give equal maps.
pub fn checkpoint_tensors(t: &BranchTrainer) -> BTreeMap<String, Vec<u8>> {
    let bytes = t.save_checkpoint().expect("save checkpoint");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("a checkpoint is safetensors");
    st.tensors()
        .into_iter()
        .map(|(name, v)| (name, v.data().to_vec()))
        .collect()
}
