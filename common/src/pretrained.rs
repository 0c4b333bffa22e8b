//! Importing torchvision's ImageNet ResNet18 weights into an encoder (`model.pretrained` in the job spec).
//!
//! The file is a torchvision state dict, either converted to `.safetensors` or as torch saved it (`.pth`, the
//! zip layout of `torch.save` since PyTorch 1.6 or the legacy format before it; see [`crate::torch_pth`]). Its names are torchvision's (`conv1.weight`, `bn1.running_var`,
//! `layer2.0.downsample.0.weight`, ...), which are the names of our [`ResnetEncoder`](crate::model::ResnetEncoder)
//! under its prefix (`encoder.` for the depth network, `pose_encoder.` for the pose network). The classifier
//! (`fc.*`) and BatchNorm's `num_batches_tracked` counters are ignored; every other tensor of the file must have a
//! variable of the same shape, and every variable under the prefix must be in the file.
//!
//! A multi-frame encoder (Monodepth2's pose encoder on two stacked frames) has a `conv1` with `3·n` input
//! channels: it gets the file's 3-channel weights tiled `n` times along the input channels and divided by `n`,
//! as Monodepth2 does, so that `n` identical frames give the features of one.
//!
//! Shapes are checked against the network, so a width-multiplied encoder loads a state dict of its own width
//! (the tests use a tiny one) and refuses torchvision's full-width file with a message that says why.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::init::SeededVarMap;

/// How many offending names an error lists before it says "and N more".
const NAMES_SHOWN: usize = 8;

/// What can go wrong loading pretrained encoder weights.
#[derive(Debug, thiserror::Error)]
pub enum PretrainedError {
    #[error(
        "pretrained weights {path}: unknown file type; use a torchvision state dict saved as .pth \
         (torch.save) or converted to .safetensors"
    )]
    UnknownFormat { path: PathBuf },
    #[error("pretrained weights {path} could not be read: {reason}")]
    Read { path: PathBuf, reason: String },
    #[error(
        "pretrained weights {path} hold no tensors; expected a torchvision ResNet18 state dict \
         (model.state_dict(), not the whole model)"
    )]
    Empty { path: PathBuf },
    #[error("the network has no variables under \"{prefix}.\"; build the encoder before loading weights into it")]
    NoVariables { prefix: String },
    #[error(
        "pretrained weights {path} lack {count} tensor(s) the {prefix} needs: {names}; \
         the file must be a torchvision ResNet18 state dict with torchvision's parameter names"
    )]
    Missing {
        path: PathBuf,
        prefix: String,
        count: usize,
        names: String,
    },
    #[error(
        "pretrained weights {path} have {count} tensor(s) a ResNet18 encoder lacks: {names}; \
         is it the state dict of another architecture?"
    )]
    Unexpected {
        path: PathBuf,
        count: usize,
        names: String,
    },
    #[error(transparent)]
    Shape(Box<ShapeMismatch>),
    #[error("pretrained weights {path}: {name} has dtype {dtype:?}; only floating-point weights can be loaded")]
    Dtype {
        path: PathBuf,
        name: String,
        dtype: DType,
    },
    #[error("pretrained weights {path}: {name}: {source}")]
    Tensor {
        path: PathBuf,
        name: String,
        #[source]
        source: Box<candle_core::Error>,
    },
}

/// A tensor of the file whose shape is not the network's (boxed in [`PretrainedError::Shape`]: it is the
/// largest variant).
#[derive(Debug, thiserror::Error)]
#[error(
    "pretrained weights {path}: {name} has shape {file:?} but the network's {prefix}.{name} is {network:?}{hint}"
)]
pub struct ShapeMismatch {
    pub path: PathBuf,
    pub prefix: String,
    pub name: String,
    pub file: Vec<usize>,
    pub network: Vec<usize>,
    pub hint: &'static str,
}

/// Which of the file's tensors are not weights of the encoder.
fn ignored(name: &str) -> bool {
    name.starts_with("fc.")
        || name.ends_with(".num_batches_tracked")
        || name == "num_batches_tracked"
}

fn list(names: &[String]) -> String {
    let mut s = names
        .iter()
        .take(NAMES_SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > NAMES_SHOWN {
        s.push_str(&format!(" and {} more", names.len() - NAMES_SHOWN));
    }
    s
}

/// Reads every tensor of a `.safetensors` or `.pth` state dict onto the CPU.
pub fn read_state_dict(path: &Path) -> Result<HashMap<String, Tensor>, PretrainedError> {
    let read_err = |e: candle_core::Error| PretrainedError::Read {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    if !path.is_file() {
        return Err(PretrainedError::Read {
            path: path.to_path_buf(),
            reason: "no such file".into(),
        });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let tensors: HashMap<String, Tensor> = match ext.as_deref() {
        Some("safetensors") => {
            candle_core::safetensors::load(path, &Device::Cpu).map_err(read_err)?
        }
        Some("pth") | Some("pt") => crate::torch_pth::read_state_dict(path)
            .map_err(|e| PretrainedError::Read {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?
            .tensors()
            .map(|(n, t)| (n.to_string(), t.clone()))
            .collect(),
        _ => {
            return Err(PretrainedError::UnknownFormat {
                path: path.to_path_buf(),
            })
        }
    };
    if tensors.is_empty() {
        return Err(PretrainedError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(tensors)
}

/// Loads torchvision ResNet18 weights from `path` into the variables `"{prefix}.*"` of `vars` (`prefix` is
/// `"encoder"` or `"pose_encoder"`); `input_frames` is the number of stacked frames the encoder takes (1 for
/// depth, 2 for pose). Returns the number of variables set. Nothing is changed when an error is returned.
pub fn load_pretrained_encoder(
    vars: &SeededVarMap,
    prefix: &str,
    path: &Path,
    input_frames: usize,
) -> Result<usize, PretrainedError> {
    let file = read_state_dict(path)?;
    let data = vars.varmap().data().lock().expect("var map lock poisoned");
    let dotted = format!("{prefix}.");
    let targets: BTreeMap<&str, &candle_core::Var> = data
        .iter()
        .filter_map(|(n, v)| n.strip_prefix(&dotted).map(|short| (short, v)))
        .collect();
    if targets.is_empty() {
        return Err(PretrainedError::NoVariables {
            prefix: prefix.to_string(),
        });
    }

    let missing: Vec<String> = targets
        .keys()
        .filter(|n| !file.contains_key(**n))
        .map(|n| n.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(PretrainedError::Missing {
            path: path.to_path_buf(),
            prefix: prefix.to_string(),
            count: missing.len(),
            names: list(&missing),
        });
    }
    let unexpected: Vec<String> = file
        .keys()
        .filter(|n| !ignored(n) && !targets.contains_key(n.as_str()))
        .cloned()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    if !unexpected.is_empty() {
        return Err(PretrainedError::Unexpected {
            path: path.to_path_buf(),
            count: unexpected.len(),
            names: list(&unexpected),
        });
    }

    // Convert and check everything first, then set: an error leaves the network as it was.
    let mut ready: Vec<(&str, &candle_core::Var, Tensor)> = Vec::with_capacity(targets.len());
    for (&name, &var) in &targets {
        let t = &file[name];
        let tensor_err = |source| PretrainedError::Tensor {
            path: path.to_path_buf(),
            name: name.to_string(),
            source: Box::new(source),
        };
        if !t.dtype().is_float() {
            return Err(PretrainedError::Dtype {
                path: path.to_path_buf(),
                name: name.to_string(),
                dtype: t.dtype(),
            });
        }
        let net_dims = var.dims().to_vec();
        let file_dims = t.dims().to_vec();
        let value = if name == "conv1.weight"
            && input_frames > 1
            && file_dims.len() == 4
            && file_dims[1] == 3
            && net_dims.len() == 4
            && net_dims[1] == 3 * input_frames
            && (file_dims[0], file_dims[2], file_dims[3]) == (net_dims[0], net_dims[2], net_dims[3])
        {
            let t = t.to_dtype(DType::F64).map_err(tensor_err)?;
            let copies = vec![&t; input_frames];
            (Tensor::cat(&copies, 1).map_err(tensor_err)? / input_frames as f64)
                .map_err(tensor_err)?
        } else if file_dims != net_dims {
            let hint = if name == "conv1.weight" && net_dims.get(1) != file_dims.get(1) {
                "; conv1's input channels differ: check input_frames (1 for depth, 2 for pose)"
            } else {
                "; torchvision's weights fit only an encoder of width 1 (model.encoder_width = 1.0)"
            };
            return Err(PretrainedError::Shape(Box::new(ShapeMismatch {
                path: path.to_path_buf(),
                prefix: prefix.to_string(),
                name: name.to_string(),
                file: file_dims,
                network: net_dims,
                hint,
            })));
        } else {
            t.clone()
        };
        let value = value
            .to_dtype(var.dtype())
            .and_then(|v| v.to_device(var.device()))
            .map_err(tensor_err)?;
        ready.push((name, var, value));
    }
    let count = ready.len();
    for (name, var, value) in ready {
        var.set(&value).map_err(|source| PretrainedError::Tensor {
            path: path.to_path_buf(),
            name: name.to_string(),
            source: Box::new(source),
        })?;
    }
    tracing::info!(path = %path.display(), prefix, tensors = count, "loaded pretrained encoder weights");
    Ok(count)
}
