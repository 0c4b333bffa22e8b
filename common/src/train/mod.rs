//! The branch trainer: one training step of a branch, given a batch of samples and (for mutual jobs) the
//! peer that swaps predictions with the other branch. The sup/unsup/combined difference lives in which
//! loss the branch computes ([`Role`]), not in flags through one function.
//!
//! This file holds the trainer's state and its construction; [`step`](BranchTrainer::step) and its report,
//! the batch and exchange views, the two objectives and the checkpoint state each have their own file.

mod batch;
mod checkpoint_state;
mod distill;
mod error;
mod exchange_copy;
mod networks;
mod role;
mod step;
mod sup;
mod unsup;

use candle_core::{DType, Device, Tensor};

use crate::data::Dataset;
use crate::evaluate::{evaluate_branch, EvalReport};
use crate::geometry::pixel_grid;
use crate::init::SeededVarMap;
use crate::model::{DepthNet, PoseNet};
use crate::optim::Adam;
use crate::pretrained::load_pretrained_encoder;
use crate::spec::{Branch, JobSpec};

pub use checkpoint_state::load_model_vars;
pub use distill::{ESS_TERM, NOSIGNAL_TERM};
pub use error::TrainError;
pub use exchange_copy::map_to_host;
pub use networks::build_networks;
pub use role::{frames_for, Role};
pub use step::StepReport;

/// The precision the networks train and run in.
pub(crate) const DTYPE: DType = DType::F32;

pub struct BranchTrainer {
    spec: JobSpec,
    branch: Branch,
    role: Role,
    device: Device,
    vars: SeededVarMap,
    net: DepthNet,
    pose: Option<PoseNet>,
    adam: Adam,
    next_step: u64,
    bad_steps: u32,
    grid: Tensor,
}

impl BranchTrainer {
    pub fn new(spec: &JobSpec, branch: Branch, device: &Device) -> Result<Self, TrainError> {
        let vars = SeededVarMap::new(
            spec.seed
                .wrapping_mul(31)
                .wrapping_add(branch.index() as u64),
        );
        let (net, pose) = build_networks(spec, branch, vars.var_builder(DTYPE, device))?;
        if let Some(path) = &spec.model.pretrained {
            let n = load_pretrained_encoder(&vars, "encoder", path, 1).map_err(|source| {
                TrainError::Pretrained {
                    encoder: "depth",
                    source: Box::new(source),
                }
            })?;
            tracing::info!(tensors = n, path = %path.display(), "loaded pretrained depth encoder");
            if pose.is_some() {
                load_pretrained_encoder(&vars, "pose_encoder", path, 2).map_err(|source| {
                    TrainError::Pretrained {
                        encoder: "pose",
                        source: Box::new(source),
                    }
                })?;
            }
        }
        if let Some(dir) = &spec.model.init_monodepth2 {
            crate::monodepth2::load_monodepth2(&vars, dir, pose.is_some())
                .map_err(|e| TrainError::Monodepth2(Box::new(e)))?;
        }
        let s = &spec.schedule;
        let adam = Adam::new(checkpoint_state::trainable(&vars), s.beta1, s.beta2, s.eps)?;
        let grid = pixel_grid(spec.dataset.height, spec.dataset.width, DTYPE, device)?;
        Ok(BranchTrainer {
            spec: spec.clone(),
            branch,
            role: Role::of(spec.kind, branch),
            device: device.clone(),
            vars,
            net,
            pose,
            adam,
            next_step: 0,
            bad_steps: 0,
            grid,
        })
    }

    pub fn branch(&self) -> Branch {
        self.branch
    }
    pub fn role(&self) -> Role {
        self.role
    }
    pub fn next_step(&self) -> u64 {
        self.next_step
    }
    pub fn spec(&self) -> &JobSpec {
        &self.spec
    }
    pub fn net(&self) -> &DepthNet {
        &self.net
    }
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Evaluate this branch (eval mode, no augmentation) on up to `limit` samples of `data` (0 = all).
    pub fn evaluate(&self, data: &dyn Dataset, limit: usize) -> Result<EvalReport, TrainError> {
        let report = evaluate_branch(
            &self.net,
            &self.spec,
            self.branch,
            &self.device,
            data,
            limit,
        )
        .map_err(Box::new)?;
        Ok(report)
    }
}
