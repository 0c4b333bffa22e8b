//! The trainer's checkpoint state: weights, BatchNorm statistics, Adam moments, step and seeds written and
//! restored, and the copy of a checkpoint's weights into a network's variables that inference shares.

use std::collections::BTreeMap;

use candle_core::{Tensor, Var};

use super::{BranchTrainer, TrainError};
use crate::checkpoint::{self, Checkpoint, CheckpointError};
use crate::init::SeededVarMap;

impl BranchTrainer {
    /// Serialise weights, BatchNorm statistics, Adam moments, step and seeds.
    pub fn save_checkpoint(&self) -> Result<Vec<u8>, TrainError> {
        let mut tensors: Vec<(String, Tensor)> = Vec::new();
        let data = self
            .vars
            .varmap()
            .data()
            .lock()
            .expect("var map lock poisoned");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for n in names {
            tensors.push((format!("model/{n}"), data[n].as_tensor().clone()));
        }
        drop(data);
        for (n, m, v) in self.adam.state() {
            tensors.push((format!("adam.m/{n}"), m.clone()));
            tensors.push((format!("adam.v/{n}"), v.clone()));
        }
        let mut meta = BTreeMap::new();
        meta.insert("branch".to_string(), self.branch.as_str().to_string());
        meta.insert("kind".to_string(), self.spec.kind.as_str().to_string());
        meta.insert("next_step".to_string(), self.next_step.to_string());
        meta.insert("adam_t".to_string(), self.adam.steps_taken().to_string());
        meta.insert("bad_steps".to_string(), self.bad_steps.to_string());
        meta.insert("seed".to_string(), self.spec.seed.to_string());
        meta.insert("spec".to_string(), self.spec.to_toml());
        Ok(checkpoint::encode(&tensors, &meta)?)
    }

    /// Restore everything [`save_checkpoint`](Self::save_checkpoint) wrote; the network shapes must agree.
    pub fn load_checkpoint(&mut self, bytes: &[u8]) -> Result<(), TrainError> {
        let ck = checkpoint::decode(bytes)?;
        let branch = ck.meta("branch")?;
        if branch != self.branch.as_str() {
            return Err(CheckpointError::Mismatch(format!(
                "checkpoint is of the {branch} branch, this is {}",
                self.branch
            ))
            .into());
        }
        load_model_vars(&self.vars, &ck)?;
        let m = ck.group("adam.m/");
        let v = ck.group("adam.v/");
        let dev = self.device.clone();
        self.adam
            .restore(ck.meta_u64("adam_t")?, |n| {
                Some((
                    m.get(n)?.to_device(&dev).ok()?,
                    v.get(n)?.to_device(&dev).ok()?,
                ))
            })
            .map_err(|e| CheckpointError::Mismatch(e.to_string()))?;
        self.next_step = ck.meta_u64("next_step")?;
        self.bad_steps = ck.meta_u64("bad_steps").unwrap_or(0) as u32;
        Ok(())
    }
}

/// Copy a checkpoint's `model/` tensors into the variables (every variable must be present, same shape).
pub fn load_model_vars(vars: &SeededVarMap, ck: &Checkpoint) -> Result<(), TrainError> {
    let model = ck.group("model/");
    let data = vars.varmap().data().lock().expect("var map lock poisoned");
    for (name, var) in data.iter() {
        let t = model
            .get(name.as_str())
            .ok_or_else(|| CheckpointError::Mismatch(format!("parameter {name} is missing")))?;
        if t.shape() != var.shape() {
            return Err(CheckpointError::Mismatch(format!(
                "parameter {name}: checkpoint {:?}, network {:?}",
                t.shape(),
                var.shape()
            ))
            .into());
        }
        var.set(&t.to_device(var.device())?.to_dtype(var.dtype())?)?;
    }
    if let Some(extra) = model.keys().find(|k| !data.contains_key(**k)) {
        return Err(CheckpointError::Mismatch(format!(
            "checkpoint has parameter {extra} that the network lacks"
        ))
        .into());
    }
    Ok(())
}

/// All variables except BatchNorm running statistics (updated by the forward pass, not by Adam).
pub(super) fn trainable(vars: &SeededVarMap) -> Vec<(String, Var)> {
    let data = vars.varmap().data().lock().expect("var map lock poisoned");
    data.iter()
        .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect()
}
