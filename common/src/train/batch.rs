//! A step's batch as tensors (checked, augmented and stacked), and the exchange views: our predictions in
//! the canonical (unflipped) orientation for the peer, the peer's canonical maps in our view.

use std::collections::BTreeMap;

use candle_core::Tensor;

use super::exchange_copy::map_to_host;
use super::{frames_for, BranchTrainer, TrainError, DTYPE};
use crate::data::{augment, FrameId, Sample, Side};
use crate::geometry::{invert_intrinsics, mats_to_tensor, stereo_transform};
use crate::losses::TeacherMaps;
use crate::peer::{pack_signal, Prediction};

/// A batch as tensors.
pub(super) struct Batch {
    pub ids: Vec<String>,
    pub flipped: Vec<bool>,
    /// Un-augmented frames (losses), in the augmented view's orientation.
    pub color: BTreeMap<FrameId, Tensor>,
    /// Augmented frames (network inputs).
    pub color_aug: BTreeMap<FrameId, Tensor>,
    pub k: Tensor,
    pub inv_k: Tensor,
    pub stereo_t: Tensor,
    pub sparse: Option<Tensor>,
    pub b: usize,
    pub h: usize,
    pub w: usize,
}

impl BranchTrainer {
    /// Check, augment and stack the samples of one step.
    pub(super) fn prepare(&self, step: u64, samples: Vec<Sample>) -> Result<Batch, TrainError> {
        let (h, w) = (self.spec.dataset.height, self.spec.dataset.width);
        if samples.is_empty() {
            return Err(TrainError::Batch("empty batch".into()));
        }
        let frames = frames_for(&self.spec, self.branch);
        let aug_spec = &self.spec.branch(self.branch).augment;
        let b = samples.len();
        let mut ids = Vec::with_capacity(b);
        let mut flipped = Vec::with_capacity(b);
        let mut color: BTreeMap<FrameId, Vec<f32>> = BTreeMap::new();
        let mut color_aug: BTreeMap<FrameId, Vec<f32>> = BTreeMap::new();
        let mut ks = Vec::with_capacity(b);
        let mut inv_ks = Vec::with_capacity(b);
        let mut stereo = Vec::with_capacity(b);
        let mut sparse: Vec<f32> = Vec::new();
        for (i, sample) in samples.into_iter().enumerate() {
            self.check_sample(&sample, &frames, h, w)?;
            let a = augment(
                sample,
                aug_spec,
                self.spec.seed,
                self.branch.index(),
                step,
                i,
            );
            let s = &a.sample;
            ids.push(s.id.clone());
            flipped.push(a.flipped);
            for f in &frames {
                color
                    .entry(*f)
                    .or_default()
                    .extend_from_slice(&s.frames[f].data);
                let net = a.net_input.get(f).unwrap_or(&s.frames[f]);
                color_aug
                    .entry(*f)
                    .or_default()
                    .extend_from_slice(&net.data);
            }
            ks.push(s.k);
            inv_ks.push(invert_intrinsics(&s.k));
            stereo.push(stereo_transform(
                s.baseline,
                matches!(s.side, Side::Left),
                a.flipped,
            ));
            if self.role.uses_lidar() {
                if let Some(d) = &s.sparse_depth {
                    sparse.extend_from_slice(&d.data);
                }
            }
        }
        let dev = &self.device;
        let to_t = |v: Vec<f32>| Tensor::from_vec(v, (b, 3, h, w), dev);
        let color = color
            .into_iter()
            .map(|(f, v)| Ok((f, to_t(v)?)))
            .collect::<candle_core::Result<_>>()?;
        let color_aug = color_aug
            .into_iter()
            .map(|(f, v)| Ok((f, to_t(v)?)))
            .collect::<candle_core::Result<_>>()?;
        let sparse = if self.role.uses_lidar() {
            Some(Tensor::from_vec(sparse, (b, 1, h, w), dev)?)
        } else {
            None
        };
        Ok(Batch {
            ids,
            flipped,
            color,
            color_aug,
            k: mats_to_tensor(&ks, DTYPE, dev)?,
            inv_k: mats_to_tensor(&inv_ks, DTYPE, dev)?,
            stereo_t: mats_to_tensor(&stereo, DTYPE, dev)?,
            sparse,
            b,
            h,
            w,
        })
    }

    /// Refuse a sample that lacks a frame or the sparse depth this branch needs, or whose sizes differ from
    /// the job's.
    fn check_sample(
        &self,
        sample: &Sample,
        frames: &[FrameId],
        h: usize,
        w: usize,
    ) -> Result<(), TrainError> {
        for f in frames {
            let img = sample.frames.get(f).ok_or_else(|| {
                TrainError::Batch(format!(
                    "sample {} has no {f:?} frame, which this branch needs",
                    sample.id
                ))
            })?;
            if (img.c, img.h, img.w) != (3, h, w) {
                return Err(TrainError::Batch(format!(
                    "sample {}: frame {f:?} is {}x{}x{}, the job trains at 3x{h}x{w}",
                    sample.id, img.c, img.h, img.w
                )));
            }
            // A NaN pixel would not show in the loss (ReLU maps NaN to 0) but would poison the
            // BatchNorm statistics: refuse it here, naming the sample.
            if let Some(i) = img.data.iter().position(|v| !v.is_finite()) {
                return Err(TrainError::Batch(format!(
                    "sample {}: frame {f:?} has a non-finite pixel value {} at index {i}; check the image file",
                    sample.id, img.data[i]
                )));
            }
        }
        if self.role.uses_lidar() {
            match &sample.sparse_depth {
                Some(d) if (d.h, d.w) == (h, w) => {}
                Some(d) => {
                    return Err(TrainError::Batch(format!(
                        "sample {}: sparse depth is {}x{}, expected {h}x{w}",
                        sample.id, d.h, d.w
                    )))
                }
                None => {
                    return Err(TrainError::Batch(format!(
                        "sample {} has no sparse depth",
                        sample.id
                    )))
                }
            }
        }
        Ok(())
    }

    /// Our detached full-resolution predictions in the canonical orientation, with the signal mask
    /// (`signal`: one flag per pixel in our view; empty for none).
    pub(super) fn prediction(
        &self,
        step: u64,
        batch: &Batch,
        depth: &Tensor,
        log_sigma: &Tensor,
        signal: &[bool],
    ) -> Result<Prediction, TrainError> {
        let mut d = map_to_host(depth)?;
        let mut s = map_to_host(log_sigma)?;
        flip_maps(&mut d, &batch.flipped, batch.h, batch.w);
        flip_maps(&mut s, &batch.flipped, batch.h, batch.w);
        let signal = if signal.is_empty() {
            Vec::new()
        } else {
            let mut bits = signal.to_vec();
            flip_maps(&mut bits, &batch.flipped, batch.h, batch.w);
            pack_signal(&bits)
        };
        Ok(Prediction {
            step,
            sample_ids: batch.ids.clone(),
            batch: batch.b,
            height: batch.h,
            width: batch.w,
            depth: d,
            log_sigma: s,
            signal,
        })
    }

    /// The peer's canonical maps in our (possibly flipped) view, as constants.
    pub(super) fn teacher_tensors(
        &self,
        batch: &Batch,
        p: &Prediction,
    ) -> Result<Teacher, TrainError> {
        let mut d = p.depth.clone();
        let mut s = p.log_sigma.clone();
        flip_maps(&mut d, &batch.flipped, batch.h, batch.w);
        flip_maps(&mut s, &batch.flipped, batch.h, batch.w);
        let shape = (batch.b, 1, batch.h, batch.w);
        let signal = match p.signal_flags() {
            Some(mut bits) => {
                flip_maps(&mut bits, &batch.flipped, batch.h, batch.w);
                let v: Vec<f32> = bits.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
                Some(Tensor::from_vec(v, shape, &self.device)?)
            }
            None => None,
        };
        Ok(Teacher {
            depth: Tensor::from_vec(d, shape, &self.device)?,
            log_sigma: Tensor::from_vec(s, shape, &self.device)?,
            signal,
        })
    }
}

/// The other branch's maps in our view: depth (m), log σ and, when it sent one, its signal mask (1 where it
/// had a depth signal of its own), each [B, 1, H, W].
pub(super) struct Teacher {
    pub depth: Tensor,
    pub log_sigma: Tensor,
    pub signal: Option<Tensor>,
}

impl Teacher {
    pub fn maps(&self) -> TeacherMaps<'_> {
        TeacherMaps {
            depth: &self.depth,
            log_sigma: &self.log_sigma,
            signal: self.signal.as_ref(),
        }
    }
}

/// Mirror the maps of flipped samples in place (batch of h×w maps).
fn flip_maps<T>(v: &mut [T], flipped: &[bool], h: usize, w: usize) {
    for (i, &f) in flipped.iter().enumerate() {
        if f {
            for row in v[i * h * w..(i + 1) * h * w].chunks_mut(w) {
                row.reverse();
            }
        }
    }
}
