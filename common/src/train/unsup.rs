//! The unsupervised branch's objective, as Monodepth2 computes it: per scale, warp the source views into the
//! target with the predicted depth, take the per-pixel minimum reprojection error (auto-masked by the
//! unwarped sources' errors), weight it by the branch's own σ (L_U,u), add the edge-aware smoothness and,
//! with a teacher, λ_U·L_U,d. The combined baseline uses the same warps with the plain error and LiDAR L1.
//! The finest scale's warps are computed before the exchange ([`Photometric`]): the branch's signal mask,
//! which travels with its maps, says where the warped views rather than the identity won the minimum.

use std::collections::BTreeMap;

use candle_core::Tensor;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::batch::{Batch, Teacher};
use super::{BranchTrainer, Role, TrainError};
use crate::data::FrameId;
use crate::geometry::{backproject, project, transformation_from_parameters};
use crate::losses::{
    edge_aware_smoothness, min_reprojection, photometric_error, supervised_l1, uncertainty_weighted,
};
use crate::ops::{resize_bilinear, sample_bilinear};
use crate::spec::JobKind;
use crate::spec::UnsupMode;

/// Smallest per-pixel photometric error used in L_U,u (σ_U* = e/μ_U stays ≥ 3e-3).
const PE_FLOOR: f64 = 1e-4;

/// The photometric side of the objective up to the finest scale's error: the source views with their
/// transforms, the identity errors (auto-masking), the finest scale's floored min-reprojection error, and
/// the signal mask of a mutual job (one flag per pixel: the warped views' error was below the identity's;
/// every pixel without auto-masking; empty outside mutual jobs).
pub(super) struct Photometric {
    sources: Vec<(FrameId, Tensor)>,
    identity: Vec<Tensor>,
    finest: Tensor,
    pub signal: Vec<bool>,
}

impl BranchTrainer {
    /// The warps of the finest scale's `depth` (full resolution), before the exchange.
    pub(super) fn photometric(
        &self,
        step: u64,
        batch: &Batch,
        depth: &Tensor,
    ) -> Result<Photometric, TrainError> {
        let sources = self.source_transforms(batch)?;
        let identity = if self.spec.loss.automask {
            self.identity_errors(step, batch, &sources)?
        } else {
            Vec::new()
        };
        let warped = self.warped_errors(batch, depth, &sources)?;
        let finest = floored_min(&identity, &warped)?;
        let signal = if self.spec.kind != JobKind::Mutual {
            Vec::new()
        } else if identity.is_empty() {
            vec![true; batch.b * batch.h * batch.w]
        } else {
            let won = min_reprojection(&warped)?
                .detach()
                .lt(&min_reprojection(&identity)?.detach())?;
            won.flatten_all()?
                .to_vec1::<u8>()?
                .into_iter()
                .map(|v| v != 0)
                .collect()
        };
        Ok(Photometric {
            sources,
            identity,
            finest,
            signal,
        })
    }

    /// L_U,u + λ_smooth·L_smooth (+ λ_U·L_U,d), or for the combined role L_S + λ·L_U + λ_smooth·L_smooth,
    /// over the scales' network disparities `disp` and full-resolution (depth, log σ) `full`, with the finest
    /// scale's warps `photo`; each term goes into `terms` by name.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn unsup_loss(
        &self,
        step: u64,
        batch: &Batch,
        disp: &[Tensor],
        full: &[(Tensor, Tensor)],
        photo: Photometric,
        teacher: Option<&Teacher>,
        terms: &mut BTreeMap<String, Tensor>,
    ) -> Result<Tensor, TrainError> {
        let l = &self.spec.loss;
        let target = &batch.color[&FrameId::Cur];
        let Photometric {
            sources,
            identity,
            finest,
            ..
        } = photo;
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
        for (s, ((depth, log_sigma), disp_s)) in full.iter().zip(disp).enumerate() {
            let to_optimise = if s == 0 {
                // Diagnostic (no gradient): the mean min-reprojection error at full resolution.
                terms.insert("pe".into(), finest.detach().mean_all()?);
                finest.clone()
            } else {
                let warped = self.warped_errors(batch, depth, &sources)?;
                floored_min(&identity, &warped)?
            };
            photo.push(match self.role {
                Role::Combined => to_optimise.mean_all()?,
                _ => uncertainty_weighted(&to_optimise, log_sigma, l.mu_u)?,
            });
            smooth.push(smoothness(s, disp_s, target)?);
            if let Some(gt) = gt {
                l1.push(supervised_l1(depth, gt)?);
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
        let total = (photo + smooth_w)?;
        let Some(teacher) = teacher else {
            return Ok(total);
        };
        match self.distill_term(step, full, teacher, "L_U,d", l.lambda_u, terms)? {
            Some(d) => Ok((total + d)?),
            None => Ok(total),
        }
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

    /// The photometric error of every source warped into the target with `depth`.
    fn warped_errors(
        &self,
        batch: &Batch,
        depth: &Tensor,
        sources: &[(FrameId, Tensor)],
    ) -> Result<Vec<Tensor>, TrainError> {
        let target = &batch.color[&FrameId::Cur];
        let points = backproject(depth, &batch.inv_k, &self.grid)?;
        let mut errors = Vec::with_capacity(sources.len());
        for (f, t) in sources {
            let pix = project(&points, &batch.k, t, batch.h, batch.w)?;
            let warped = sample_bilinear(&batch.color[f], &pix)?;
            errors.push(photometric_error(&warped, target, self.spec.loss.alpha)?);
        }
        Ok(errors)
    }
}

/// The per-pixel minimum over the identity errors and the warped errors, floored at [`PE_FLOOR`].
fn floored_min(identity: &[Tensor], warped: &[Tensor]) -> Result<Tensor, TrainError> {
    let errors: Vec<Tensor> = identity.iter().chain(warped).cloned().collect();
    // The 1e-5 tie-breaking noise can make the minimum slightly negative, and an error of exactly 0
    // would let log σ fall without bound under e/σ + μ log σ: floor the error before weighting by σ.
    Ok(min_reprojection(&errors)?.clamp(PE_FLOOR, f64::INFINITY)?)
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
