//! The networks of a branch, built in one place for training and for inference from a checkpoint, so the
//! parameter set (and with it a checkpoint's tensors) cannot differ between the two.

use candle_nn::VarBuilder;

use super::Role;
use crate::model::{DepthNet, DepthNetConfig, PoseNet};
use crate::spec::{Branch, JobSpec, UnsupMode};

/// The depth network of `branch` and, when its loss warps the previous and next frames, the pose network,
/// created in that order under `vb`.
pub fn build_networks(
    spec: &JobSpec,
    branch: Branch,
    vb: VarBuilder,
) -> candle_core::Result<(DepthNet, Option<PoseNet>)> {
    let m = &spec.model;
    let cfg = DepthNetConfig {
        encoder_width: m.encoder_width,
        decoder_width: m.decoder_width,
        num_scales: m.scales,
    };
    let net = DepthNet::new(&cfg, vb.clone())?;
    let needs_pose =
        Role::of(spec.kind, branch).uses_photometric() && spec.loss.unsup_mode != UnsupMode::S;
    let pose = if needs_pose {
        Some(PoseNet::new(m.encoder_width, m.decoder_width, vb)?)
    } else {
        None
    };
    Ok((net, pose))
}
