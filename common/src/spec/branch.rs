//! `[sup]` and `[unsup]`: the settings one branch has for itself, today its augmentation. The augmentation's
//! parameters are the data module's own type ([`AugmentSpec`]), re-exported here so a spec names it.

use serde::{Deserialize, Serialize};

pub use crate::data::AugmentSpec;

use super::{Branch, SpecError};

/// One branch's settings. The job's default `[sup]` differs from this type's default: it turns the
/// instance-aware noise on (see [`super::JobSpec`]'s `Default`), also when a `[sup.augment]` table sets
/// other keys only.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BranchSpec {
    /// Flip, colour jitter and instance-aware noise of this branch's network input.
    pub augment: AugmentSpec,
}

impl BranchSpec {
    /// The augmentation's ranges and probabilities; the error names `sup.augment` or `unsup.augment` and the
    /// message the key.
    pub fn validate(&self, branch: Branch) -> Result<(), SpecError> {
        self.augment
            .validate()
            .map_err(|m| SpecError::new(format!("{branch}.augment"), m))
    }
}
