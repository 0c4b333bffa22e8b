//! The unsupervised branch's objective, as Monodepth2 computes it: per scale, warp the source views into the
//! target with the predicted depth, take the per-pixel minimum reprojection error (auto-masked by the
//! unwarped sources' errors), weight it by the branch's own σ (L_U,u), add the edge-aware smoothness and,
//! with a teacher, λ_U·L_U,d. The combined baseline uses the same warps with the plain error and LiDAR L1.

use std::collections::BTreeMap;

use candle_core::Tensor;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::batch::Batch;
use super::{BranchTrainer, Role, TrainError};
use crate::data::FrameId;
use crate::geometry::{backproject, project, transformation_from_parameters};
use crate::losses::{
    distillation, edge_aware_smoothness, min_reprojection, photometric_error, supervised_l1,
    uncertainty_weighted,
};
use crate::ops::{resize_bilinear, sample_bilinear};
use crate::spec::UnsupMode;

/// Smallest per-pixel photometric error used in L_U,u (σ_U* = e/μ_U stays ≥ 3e-3).
const PE_FLOOR: f64 = 1e-4;

impl BranchTrainer {
    /// L_U,u + λ_smooth·L_smooth (+ λ_U·L_U,d), or for the combined role L_S + λ·L_U + λ_smooth·L_smooth,
    /// over the scales' network disparities `disp` and full-resolution (depth, log σ) `full`; each term
    /// goes into `terms` by name.
    pub(super) fn unsup_loss(
        &self,
        step: u64,
        batch: &Batch,
        disp: &[Tensor],
        full: &[(Tensor, Tensor)],
        teacher: Option<&(Tensor, Tensor)>,
        terms: &mut BTreeMap<String, Tensor>,
    ) -> Result<Tensor, TrainError> {
        let l = &self.spec.loss;
        let target = &batch.color[&FrameId::Cur];
        let sources = self.source_transforms(batch)?;
        let identity = if l.automask {
            self.identity_errors(step, batch, &sources)?
        } else {
            Vec::new()
        };
        let gt = if self.role == Role::Combined {
            Some(
                batch
                    .sparse
                    .as_ref()
                    .ok_or_else(|| TrainError::Batch("combined loss needs sparse depth".into()))?,
            )
        } else {
            None
        };
        let n = full.len() as f64;
        let mut photo = Vec::new();
        let mut smooth = Vec::new();
        let mut l1 = Vec::new();
        let mut dist = Vec::new();
        for (s, ((depth, log_sigma), disp_s)) in full.iter().zip(disp).enumerate() {
            let to_optimise = self.reprojection_error(batch, depth, &sources, &identity)?;
            if s == 0 {
                // Diagnostic (no gradient): the mean min-reprojection error at full resolution.
                terms.insert("pe".into(), to_optimise.detach().mean_all()?);
            }
            photo.push(match self.role {
                Role::Combined => to_optimise.mean_all()?,
                _ => uncertainty_weighted(&to_optimise, log_sigma, l.mu_u)?,
            });
            smooth.push(smoothness(s, disp_s, target)?);
            if let Some(gt) = gt {
                l1.push(supervised_l1(depth, gt)?);
            }
            if let Some((td, ts)) = teacher {
                dist.push(distillation(depth, td, ts, self.distill_params())?);
            }
        }
        let mean = |v: &[Tensor]| -> Result<Tensor, TrainError> {
            Ok((Tensor::stack(v, 0)?.sum_all()? / n)?)
        };
        let photo = mean(&photo)?;
        let smooth = mean(&smooth)?;
        terms.insert("L_smooth".into(), smooth.clone());
        let smooth_w = (smooth * l.lambda_smooth)?;
        if self.role == Role::Combined {
            let ls = mean(&l1)?;
            terms.insert("L_S".into(), ls.clone());
            terms.insert("L_U".into(), photo.clone());
            return Ok(((ls + (photo * l.combined_lambda)?)? + smooth_w)?);
        }
        terms.insert("L_U,u".into(), photo.clone());
        let mut total = (photo + smooth_w)?;
        if !dist.is_empty() {
            let d = mean(&dist)?;
            terms.insert("L_U,d".into(), d.clone());
            total = (total + (d * l.lambda_u)?)?;
        }
        Ok(total)
    }

    /// The source views and their transforms from the target camera: the previous and next frames with
    /// the pose network's estimates, then the stereo frame with the rig's transform.
    fn source_transforms(&self, batch: &Batch) -> Result<Vec<(FrameId, Tensor)>, TrainError> {
        let mut sources: Vec<(FrameId, Tensor)> = Vec::new();
        if let Some(pose) = &self.pose {
            for f in [FrameId::Prev, FrameId::Next] {
                let (a, b) = if f == FrameId::Prev {
                    (
                        &batch.color_aug[&FrameId::Prev],
                        &batch.color_aug[&FrameId::Cur],
                    )
                } else {
                    (
                        &batch.color_aug[&FrameId::Cur],
                        &batch.color_aug[&FrameId::Next],
                    )
                };
                let (aa, t) = pose.forward_t(a, b, true)?;
                sources.push((
                    f,
                    transformation_from_parameters(&aa, &t, f == FrameId::Prev)?,
                ));
            }
        }
        if matches!(self.spec.loss.unsup_mode, UnsupMode::S | UnsupMode::MS) {
            sources.push((FrameId::Stereo, batch.stereo_t.clone()));
        }
        Ok(sources)
    }

    /// Identity (unwarped) errors for auto-masking, with Monodepth2's 1e-5 noise to break ties (seeded by
    /// the step).
    fn identity_errors(
        &self,
        step: u64,
        batch: &Batch,
        sources: &[(FrameId, Tensor)],
    ) -> Result<Vec<Tensor>, TrainError> {
        let target = &batch.color[&FrameId::Cur];
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.spec.seed ^ (step << 8) ^ (self.branch.index() as u64 + 17),
        );
        let mut identity = Vec::with_capacity(sources.len());
        for (f, _) in sources {
            let pe = photometric_error(&batch.color[f], target, self.spec.loss.alpha)?;
            let n = pe.elem_count();
            let noise: Vec<f32> = (0..n)
                .map(|_| {
                    let z: f32 = StandardNormal.sample(&mut rng);
                    1e-5 * z
                })
                .collect();
            let noise = Tensor::from_vec(noise, pe.shape(), &self.device)?;
            identity.push((pe + noise)?);
        }
        Ok(identity)
    }

    /// The per-pixel minimum over the identity errors and the errors of every source warped into the target
    /// with `depth`, floored at [`PE_FLOOR`].
    fn reprojection_error(
        &self,
        batch: &Batch,
        depth: &Tensor,
        sources: &[(FrameId, Tensor)],
        identity: &[Tensor],
    ) -> Result<Tensor, TrainError> {
        let target = &batch.color[&FrameId::Cur];
        let points = backproject(depth, &batch.inv_k, &self.grid)?;
        let mut errors = identity.to_vec();
        for (f, t) in sources {
            let pix = project(&points, &batch.k, t, batch.h, batch.w)?;
            let warped = sample_bilinear(&batch.color[f], &pix)?;
            errors.push(photometric_error(&warped, target, self.spec.loss.alpha)?);
        }
        // The 1e-5 tie-breaking noise can make the minimum slightly negative, and an error of exactly 0
        // would let log σ fall without bound under e/σ + μ log σ: floor the error before weighting by σ.
        Ok(min_reprojection(&errors)?.clamp(PE_FLOOR, f64::INFINITY)?)
    }
}

/// The edge-aware smoothness of scale `s`'s disparity against the target resized to it, scaled by 1/2^s.
fn smoothness(s: usize, disp_s: &Tensor, target: &Tensor) -> Result<Tensor, TrainError> {
    let (_, _, hs, ws) = disp_s.dims4()?;
    let img_s = if s == 0 {
        target.clone()
    } else {
        resize_bilinear(target, hs, ws)?
    };
    Ok((edge_aware_smoothness(disp_s, &img_s)? / 2f64.powi(s as i32))?)
}
