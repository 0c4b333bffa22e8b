//! One training step of a branch and what it reports: forward, the exchange with the other branch, the
//! branch's objective, and the Adam update unless the loss is not finite.

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::{DType, Tensor};

use super::sup::lidar_signal;
use super::{BranchTrainer, Role, TrainError};
use crate::data::{FrameId, Sample};
use crate::geometry::disp_to_depth;
use crate::ops::resize_bilinear;
use crate::peer::{Peer, Prediction};
use crate::spec::JobKind;
use crate::viz::thumbnail_png;

/// What one step did.
#[derive(Clone, Debug)]
pub struct StepReport {
    pub step: u64,
    /// Every loss term by name: `L_S,u`, `L_S,u'`, `filter`, `L_S,d`, `L_U,u`, `L_U,d`, `L_smooth`,
    /// `L_S`, `L_U` (combined), `total`, and diagnostics without gradient: `abs_err` (mean |D − D_GT| over
    /// labelled pixels, metres), `pe` (mean min-reprojection error) and, with distillation,
    /// `distill_ess` (the effective sample size of its weights over the pixel count) and `distill_nosignal`
    /// (the share of its weight where the teacher had no depth signal).
    pub losses: BTreeMap<String, f64>,
    pub lr: f64,
    pub step_ms: f64,
    pub exchange_ms: f64,
    /// The loss was not finite: no update was made.
    pub non_finite: bool,
    /// A small PNG of the first sample's input (on metrics steps).
    pub thumbnail_png: Option<Vec<u8>>,
    /// This branch's prediction for the first sample (on metrics steps), for the dashboard.
    pub preview: Option<Prediction>,
}

impl BranchTrainer {
    /// One training step on `samples` (the batch of `step`); with a peer, predictions are swapped and the
    /// distillation term is added.
    pub fn step(
        &mut self,
        step: u64,
        samples: Vec<Sample>,
        peer: Option<&mut dyn Peer>,
    ) -> Result<StepReport, TrainError> {
        let t0 = Instant::now();
        let report_now = step.is_multiple_of(self.spec.schedule.metrics_every);
        let thumbnail_png = if report_now {
            samples.first().map(thumbnail).transpose()?
        } else {
            None
        };
        let batch = self.prepare(step, samples)?;
        let out = self.net.forward_t(&batch.color_aug[&FrameId::Cur], true)?;
        let (min_d, max_d) = (self.spec.model.min_depth, self.spec.model.max_depth);
        // Full-resolution depth and log σ at every scale.
        let mut full = Vec::with_capacity(out.disp.len());
        for (d, s) in out.disp.iter().zip(&out.log_sigma) {
            let d = up(d, batch.h, batch.w)?;
            let s = up(s, batch.h, batch.w)?;
            full.push((disp_to_depth(&d, min_d, max_d)?.1, s));
        }
        // The unsup objective's finest warps come before the exchange: they say where the branch had a
        // depth signal, which its signal mask sends along with its maps.
        let photo = if self.role.uses_photometric() {
            Some(self.photometric(step, &batch, &full[0].0)?)
        } else {
            None
        };
        let mutual = peer.is_some() && self.spec.kind == JobKind::Mutual;
        let signal = match (&photo, &batch.sparse) {
            (Some(p), _) => p.signal.clone(),
            (None, Some(sparse)) if mutual => lidar_signal(sparse)?,
            _ => Vec::new(),
        };
        let ours = self.prediction(step, &batch, &full[0].0, &full[0].1, &signal)?;
        let preview = if report_now {
            Some(first_of(&ours))
        } else {
            None
        };
        let mut exchange_ms = 0.0;
        let teacher = match peer {
            Some(peer) if self.spec.kind == JobKind::Mutual => {
                let t = Instant::now();
                let theirs = peer.exchange(&ours)?;
                exchange_ms = t.elapsed().as_secs_f64() * 1e3;
                Some(self.teacher_tensors(&batch, &theirs)?)
            }
            _ => None,
        };
        let teacher = if self.spec.loss.distill {
            teacher
        } else {
            None
        };

        let mut terms: BTreeMap<String, Tensor> = BTreeMap::new();
        let total = match (self.role, photo) {
            (Role::Sup, _) => self.sup_loss(step, &batch, &full, teacher.as_ref(), &mut terms)?,
            (Role::Unsup, Some(photo)) => self.unsup_loss(
                step,
                &batch,
                &out.disp,
                &full,
                photo,
                teacher.as_ref(),
                &mut terms,
            )?,
            (Role::Combined, Some(photo)) => {
                self.unsup_loss(step, &batch, &out.disp, &full, photo, None, &mut terms)?
            }
            (_, None) => {
                return Err(TrainError::Batch(
                    "the photometric terms were not computed".into(),
                ))
            }
        };
        terms.insert("total".into(), total.clone());
        let mut losses = BTreeMap::new();
        for (k, v) in &terms {
            losses.insert(k.clone(), v.to_dtype(DType::F64)?.to_scalar::<f64>()?);
        }
        let lr = self.spec.lr_at(step);
        let non_finite = losses.values().any(|v| !v.is_finite());
        if non_finite {
            self.bad_steps += 1;
            let desc = losses
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(", ");
            tracing::warn!(step, branch = %self.branch, losses = %desc, "non-finite loss: step refused, no update");
            let limit = self.spec.schedule.max_bad_steps;
            if self.bad_steps > limit {
                return Err(TrainError::NonFinite {
                    count: self.bad_steps,
                    limit,
                    step,
                    terms: desc,
                });
            }
        } else {
            let grads = total.backward()?;
            self.adam.step(&grads, lr)?;
        }
        self.next_step = step + 1;
        Ok(StepReport {
            step,
            losses,
            lr,
            step_ms: t0.elapsed().as_secs_f64() * 1e3,
            exchange_ms,
            non_finite,
            thumbnail_png,
            preview,
        })
    }
}

/// The input thumbnail of a metrics step: the sample's current frame.
fn thumbnail(s: &Sample) -> Result<Vec<u8>, TrainError> {
    let img = s
        .frames
        .get(&FrameId::Cur)
        .ok_or_else(|| TrainError::Batch(format!("sample {} has no current frame", s.id)))?;
    Ok(thumbnail_png(img)?)
}

/// `x` bilinearly resized to h×w (itself when it is that size already).
fn up(x: &Tensor, h: usize, w: usize) -> candle_core::Result<Tensor> {
    let (_, _, xh, xw) = x.dims4()?;
    if (xh, xw) == (h, w) {
        Ok(x.clone())
    } else {
        resize_bilinear(x, h, w)
    }
}

/// The first sample of a batch's prediction.
fn first_of(p: &Prediction) -> Prediction {
    let n = p.height * p.width;
    Prediction {
        step: p.step,
        sample_ids: p.sample_ids[..1].to_vec(),
        batch: 1,
        height: p.height,
        width: p.width,
        depth: p.depth[..n].to_vec(),
        log_sigma: p.log_sigma[..n].to_vec(),
        signal: Vec::new(),
    }
}
