//! Which loss a branch minimises, and the frames that loss needs: the one place the sup/unsup/combined
//! difference is decided from the job kind and the branch.

use crate::data::FrameId;
use crate::spec::{Branch, JobKind, JobSpec, UnsupMode};

/// Which loss a branch minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// L_S,u (+ λ_S·L_S,d).
    Sup,
    /// L_U,u + λ_smooth·L_smooth (+ λ_U·L_U,d).
    Unsup,
    /// The naive one-network baseline L_S + λ·L_U + λ_smooth·L_smooth.
    Combined,
}

impl Role {
    pub fn of(kind: JobKind, branch: Branch) -> Role {
        match (kind, branch) {
            (JobKind::Combined, _) => Role::Combined,
            (_, Branch::Sup) => Role::Sup,
            (_, Branch::Unsup) => Role::Unsup,
        }
    }
    /// Whether the loss reconstructs the target frame from other views.
    pub fn uses_photometric(self) -> bool {
        matches!(self, Role::Unsup | Role::Combined)
    }
    /// Whether the loss reads the sparse LiDAR depth.
    pub fn uses_lidar(self) -> bool {
        matches!(self, Role::Sup | Role::Combined)
    }
}

/// The frames a branch needs for each sample.
pub fn frames_for(spec: &JobSpec, branch: Branch) -> Vec<FrameId> {
    if !Role::of(spec.kind, branch).uses_photometric() {
        return vec![FrameId::Cur];
    }
    match spec.loss.unsup_mode {
        UnsupMode::M => vec![FrameId::Cur, FrameId::Prev, FrameId::Next],
        UnsupMode::S => vec![FrameId::Cur, FrameId::Stereo],
        UnsupMode::MS => vec![FrameId::Cur, FrameId::Prev, FrameId::Next, FrameId::Stereo],
    }
}
