//! `[eval]`: how a job's validation and test lists are scored. `kitti` (the default) is KITTI's Eigen
//! protocol: the ground truth is the velodyne scan projected at the dataset's native resolution, scored
//! inside the Garg crop where 1e-3 < gt < 80 m, metric for branches with a metric scale and median-scaled for
//! a scale-free one. `dense` scores the synthetic data's dense rendered depth instead, everywhere it is > 0
//! (no crop, no cap on the ground truth): the pixels above the LiDAR's top beam and the sky count there.

use serde::{Deserialize, Serialize};

use super::{DataSource, SpecError};

/// Which ground truth and mask the evaluation uses.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum EvalProtocol {
    /// Velodyne ground truth at native resolution, Garg crop, 1e-3 < gt < 80 m (KITTI's Eigen protocol).
    Kitti,
    /// The synthetic dense depth, every pixel with gt > 0 (synthetic data only).
    Dense,
}

/// The evaluation's settings.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSpec {
    pub protocol: EvalProtocol,
}

impl Default for EvalSpec {
    fn default() -> Self {
        EvalSpec {
            protocol: EvalProtocol::Kitti,
        }
    }
}

impl EvalSpec {
    /// `dense` needs the synthetic data's dense depth.
    pub fn validate(&self, source: DataSource) -> Result<(), SpecError> {
        if self.protocol == EvalProtocol::Dense && source != DataSource::Synthetic {
            return Err(SpecError::new(
                "eval.protocol",
                "\"dense\" scores the synthetic data's rendered depth; KITTI has none (use \"kitti\")",
            ));
        }
        Ok(())
    }
}
