//! Initialising a job's depth networks from a Monodepth2 model folder (`model.init_monodepth2 = "DIR"`):
//! `encoder.pth` into the encoder and `depth.pth` into the disparity decoder of the branch's `DepthNet`; the
//! log σ decoder keeps its fresh initialisation (Monodepth2 has none). When the branch has a pose network and
//! the folder holds `pose_encoder.pth` and `pose.pth` too, they initialise it; otherwise it starts fresh.
//!
//! Entries are matched by Monodepth2's names ([`layout`]); `fc.*`, `num_batches_tracked` and the plain values
//! (`height`, `width`, `use_stereo`) are ignored. A missing tensor, a tensor of another shape, or a tensor the
//! layout does not have is refused by name, and nothing is changed when anything is refused.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use candle_core::{Tensor, Var};

use super::error::{name_list, Monodepth2Error};
use super::layout::{self, Entry, Source};
use crate::init::SeededVarMap;
use crate::torch_pth::read_state_dict;

/// What [`load_monodepth2`] set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Imported {
    /// Variables set from the files.
    pub tensors: usize,
    /// Whether the pose network was initialised too.
    pub pose: bool,
}

/// Reads `dir/file` and pairs each of its tensors with our variable, checking names and shapes.
fn plan(
    vars: &BTreeMap<String, Var>,
    dir: &Path,
    file: &str,
    entries: &[Entry],
) -> Result<Vec<(Var, Tensor)>, Monodepth2Error> {
    let path = dir.join(file);
    if !path.is_file() {
        return Err(Monodepth2Error::MissingFile {
            dir: dir.to_path_buf(),
            file: file.to_string(),
        });
    }
    let sd = read_state_dict(&path)?;
    let known: HashSet<&str> = entries.iter().map(|e| e.name.as_str()).collect();
    let unexpected: Vec<String> = sd
        .tensors()
        .map(|(n, _)| n)
        .filter(|n| !known.contains(n))
        .map(str::to_string)
        .collect();
    if !unexpected.is_empty() {
        return Err(Monodepth2Error::UnexpectedTensors {
            count: unexpected.len(),
            names: name_list(&unexpected),
            path,
        });
    }
    let missing: Vec<String> = entries
        .iter()
        .filter(|e| matches!(e.source, Source::Var(_)) && sd.tensor(&e.name).is_none())
        .map(|e| e.name.clone())
        .collect();
    if !missing.is_empty() {
        return Err(Monodepth2Error::MissingTensors {
            count: missing.len(),
            names: name_list(&missing),
            path,
        });
    }
    let mut out = Vec::new();
    for e in entries {
        let Source::Var(ours) = &e.source else {
            continue;
        };
        let t = sd.tensor(&e.name).expect("checked above");
        if t.dims() != e.shape.as_slice() {
            return Err(Monodepth2Error::Shape {
                path,
                name: e.name.clone(),
                found: t.dims().to_vec(),
                expected: e.shape.clone(),
            });
        }
        if !t.dtype().is_float() {
            return Err(Monodepth2Error::Dtype {
                path,
                name: e.name.clone(),
                dtype: t.dtype(),
            });
        }
        let var = vars
            .get(ours)
            .filter(|v| v.dims() == e.shape.as_slice())
            .ok_or_else(|| Monodepth2Error::NoVariable {
                path: path.clone(),
                name: ours.clone(),
                expected: e.shape.clone(),
            })?;
        let value = t.to_dtype(var.dtype())?.to_device(var.device())?;
        out.push((var.clone(), value));
    }
    Ok(out)
}

/// Loads the Monodepth2 model folder `dir` into the variables of a branch's networks (see the module
/// documentation); `with_pose` says whether the branch has a pose network.
pub fn load_monodepth2(
    vars: &SeededVarMap,
    dir: &Path,
    with_pose: bool,
) -> Result<Imported, Monodepth2Error> {
    let all: BTreeMap<String, Var> = vars
        .varmap()
        .data()
        .lock()
        .expect("var map lock poisoned")
        .iter()
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    let mut sets = plan(&all, dir, "encoder.pth", &layout::encoder("encoder", 1))?;
    sets.extend(plan(
        &all,
        dir,
        "depth.pth",
        &layout::depth_decoder("depth"),
    )?);
    let pose_files = ["pose_encoder.pth", "pose.pth"].map(|f| dir.join(f).is_file());
    let pose = with_pose && pose_files.iter().any(|&p| p);
    if pose {
        sets.extend(plan(
            &all,
            dir,
            "pose_encoder.pth",
            &layout::encoder("pose_encoder", 2),
        )?);
        sets.extend(plan(&all, dir, "pose.pth", &layout::pose_decoder())?);
    }
    let tensors = sets.len();
    for (var, value) in sets {
        var.set(&value)?;
    }
    tracing::info!(dir = %dir.display(), tensors, pose, "initialised from Monodepth2 model files");
    Ok(Imported { tensors, pose })
}
