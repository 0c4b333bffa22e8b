//! A branch checkpoint as Monodepth2's model folder, the files `trainer.save_model` writes
//! (`torch.save` of each network's `state_dict()`), in the zip layout of [`crate::torch_pth`]:
//!
//! * `encoder.pth`: `ResnetEncoder(18)`'s state dict ([`layout::encoder`]) plus `height` and `width` (the
//!   job's training size, which `test_simple.py` resizes inputs to) and `use_stereo` (whether the branch trained
//!   on stereo pairs). Two entries have no counterpart here: torchvision's `fc` classifier (written as zeros:
//!   the depth network never uses it) and BatchNorm's `num_batches_tracked` (written as the checkpoint's step).
//! * `depth.pth`: `DepthDecoder`'s state dict ([`layout::depth_decoder`]): sigmoid disparity, as Monodepth2's.
//! * `uncertainty.pth`: our log σ decoder in the same layout as `depth.pth` (`decoder.0` … `decoder.13`, so
//!   Monodepth2's `DepthDecoder` class loads it), whose heads give log σ of the depth in metres: read the
//!   dispconv outputs before the sigmoid.
//! * `pose_encoder.pth` and `pose.pth`, when the branch trained a pose network (the unsup branch in `M` or `MS`
//!   mode): the pose encoder on two stacked frames and `PoseDecoder`'s `net.0`–`net.3`.
//!
//! Depth is `disp_to_depth(disp, model.min_depth, model.max_depth)`; with the defaults (0.1, 100) that is what
//! `test_simple.py` and `evaluate_depth.py` compute. The depth is in metres (the unsup branch trains with the
//! rig's real baseline), so Monodepth2's stereo scale factor 5.4 must not be applied on top.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use super::check_architecture;
use super::error::Monodepth2Error;
use super::layout::{self, Entry, Source};
use crate::checkpoint::{self, Checkpoint, CheckpointError};
use crate::spec::{Branch, JobSpec, UnsupMode};
use crate::torch_pth::{write_state_dict, PthValue, StateDict};
use crate::train::Role;

/// The files an export may write, in order (the pose files only for a branch with a pose network).
pub const EXPORT_FILES: [&str; 5] = [
    "encoder.pth",
    "depth.pth",
    "uncertainty.pth",
    "pose_encoder.pth",
    "pose.pth",
];

/// The state dict of `entries`, from the checkpoint's `model/` tensors.
fn state_dict(
    ck: &Checkpoint,
    entries: &[Entry],
    file: &'static str,
    step: i64,
) -> Result<StateDict, Monodepth2Error> {
    let model = ck.group("model/");
    let dev = Device::Cpu;
    let mut sd = StateDict::new();
    for e in entries {
        let value = match &e.source {
            Source::Var(ours) => {
                let t =
                    model
                        .get(ours.as_str())
                        .ok_or_else(|| Monodepth2Error::NotInCheckpoint {
                            file,
                            name: ours.clone(),
                        })?;
                if t.dims() != e.shape.as_slice() {
                    return Err(CheckpointError::Mismatch(format!(
                        "{ours} is {:?}, Monodepth2's {} is {:?}",
                        t.dims(),
                        e.name,
                        e.shape
                    ))
                    .into());
                }
                t.to_dtype(DType::F32)?
            }
            Source::BatchesTracked => Tensor::new(step, &dev)?,
            Source::Classifier => Tensor::zeros(e.shape.as_slice(), DType::F32, &dev)?,
        };
        sd.push(e.name.clone(), PthValue::Tensor(value));
    }
    Ok(sd)
}

/// Whether `branch` of `spec` trained on stereo pairs (Monodepth2's `use_stereo`).
fn uses_stereo(spec: &JobSpec, branch: Branch) -> bool {
    Role::of(spec.kind, branch).uses_photometric()
        && matches!(spec.loss.unsup_mode, UnsupMode::S | UnsupMode::MS)
}

/// Writes the checkpoint `bytes` as Monodepth2's model folder `out_dir` (created if missing; see the module
/// documentation) and returns the files written.
pub fn export_checkpoint(bytes: &[u8], out_dir: &Path) -> Result<Vec<PathBuf>, Monodepth2Error> {
    let ck = checkpoint::decode(bytes)?;
    let spec = JobSpec::from_toml(ck.meta("spec")?)
        .map_err(|e| CheckpointError::Corrupt(format!("embedded job spec: {e}")))?;
    let branch: Branch = ck
        .meta("branch")?
        .parse()
        .map_err(CheckpointError::Corrupt)?;
    check_architecture(&spec.model)
        .map_err(|(field, reason)| Monodepth2Error::Architecture { field, reason })?;
    let step = i64::try_from(ck.meta_u64("next_step")?).unwrap_or(i64::MAX);

    let mut files: Vec<(&'static str, StateDict)> = Vec::new();
    let mut enc = state_dict(&ck, &layout::encoder("encoder", 1), "encoder.pth", step)?;
    enc.push("height", PthValue::Int(spec.dataset.height as i64));
    enc.push("width", PthValue::Int(spec.dataset.width as i64));
    enc.push("use_stereo", PthValue::Bool(uses_stereo(&spec, branch)));
    files.push(("encoder.pth", enc));
    files.push((
        "depth.pth",
        state_dict(&ck, &layout::depth_decoder("depth"), "depth.pth", step)?,
    ));
    files.push((
        "uncertainty.pth",
        state_dict(
            &ck,
            &layout::depth_decoder("sigma"),
            "uncertainty.pth",
            step,
        )?,
    ));
    let has_pose = ck
        .tensors
        .keys()
        .any(|k| k.starts_with("model/pose_encoder."));
    if has_pose {
        files.push((
            "pose_encoder.pth",
            state_dict(
                &ck,
                &layout::encoder("pose_encoder", 2),
                "pose_encoder.pth",
                step,
            )?,
        ));
        files.push((
            "pose.pth",
            state_dict(&ck, &layout::pose_decoder(), "pose.pth", step)?,
        ));
    }

    std::fs::create_dir_all(out_dir).map_err(|source| Monodepth2Error::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut written = Vec::with_capacity(files.len());
    for (name, sd) in &files {
        let path = out_dir.join(name);
        write_state_dict(&path, sd)?;
        written.push(path);
    }
    tracing::info!(dir = %out_dir.display(), files = written.len(), branch = %branch, "exported Monodepth2 model files");
    Ok(written)
}
