//! The branch trainer: one training step of a branch, given a batch of samples and (for mutual jobs) the
//! peer that swaps predictions with the other branch. The sup/unsup/combined difference lives in which
//! loss the branch computes ([`Role`]), not in flags through one function.

use std::collections::BTreeMap;
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::checkpoint::{self, CheckpointError};
use crate::data::{augment, DataError, Dataset, FrameId, Image, Sample, Side};
use crate::evaluate::evaluate_model;
use crate::geometry::{
    backproject, disp_to_depth, invert_intrinsics, mats_to_tensor, pixel_grid, project,
    stereo_transform, transformation_from_parameters,
};
use crate::init::SeededVarMap;
use crate::losses::{
    distillation, edge_aware_smoothness, min_reprojection, photometric_error, supervised_l1,
    supervised_nll, uncertainty_weighted, DistillParams,
};
use crate::metrics::{DepthMetrics, EvalOptions, EvalSplit};
use crate::model::{DepthNet, DepthNetConfig, PoseNet};
use crate::ops::resize_bilinear;
use crate::ops::sample_bilinear;
use crate::optim::Adam;
use crate::peer::{Peer, PeerError, Prediction};
use crate::pretrained::load_pretrained_encoder;
use crate::spec::{Branch, JobKind, JobSpec, UnsupMode};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("bad batch: {0}")]
    Batch(String),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error("exchange with the other branch failed: {0}")]
    Peer(#[from] PeerError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{count} steps had a non-finite loss (limit {limit}); last at step {step}: {terms}")]
    NonFinite {
        count: u32,
        limit: u32,
        step: u64,
        terms: String,
    },
    #[error("evaluation: {0}")]
    Eval(#[from] crate::evaluate::EvalError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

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
    fn uses_photometric(self) -> bool {
        matches!(self, Role::Unsup | Role::Combined)
    }
    fn uses_lidar(self) -> bool {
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

/// What one step did.
#[derive(Clone, Debug)]
pub struct StepReport {
    pub step: u64,
    /// Every loss term by name: `L_S,u`, `L_S,u'`, `filter`, `L_S,d`, `L_U,u`, `L_U,d`, `L_smooth`,
    /// `L_S`, `L_U` (combined), `total`, and two diagnostics without gradient: `abs_err` (mean |D − D_GT| over
    /// labelled pixels, metres) and `pe` (mean min-reprojection error).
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

/// A batch as tensors.
struct Batch {
    ids: Vec<String>,
    flipped: Vec<bool>,
    /// Un-augmented frames (losses), in the augmented view's orientation.
    color: BTreeMap<FrameId, Tensor>,
    /// Augmented frames (network inputs).
    color_aug: BTreeMap<FrameId, Tensor>,
    k: Tensor,
    inv_k: Tensor,
    stereo_t: Tensor,
    sparse: Option<Tensor>,
    b: usize,
    h: usize,
    w: usize,
}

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

const DTYPE: DType = DType::F32;

/// Smallest per-pixel photometric error used in L_U,u (σ_U* = e/μ_U stays ≥ 3e-3).
pub const PE_FLOOR: f64 = 1e-4;

impl BranchTrainer {
    pub fn new(spec: &JobSpec, branch: Branch, device: &Device) -> Result<Self, TrainError> {
        let role = Role::of(spec.kind, branch);
        let vars = SeededVarMap::new(
            spec.seed
                .wrapping_mul(31)
                .wrapping_add(branch.index() as u64),
        );
        let vb = vars.var_builder(DTYPE, device);
        let cfg = DepthNetConfig {
            encoder_width: spec.model.encoder_width,
            decoder_width: spec.model.decoder_width,
            num_scales: spec.model.scales,
        };
        let net = DepthNet::new(&cfg, vb.clone())?;
        let needs_pose = role.uses_photometric() && spec.loss.unsup_mode != UnsupMode::S;
        let pose = if needs_pose {
            Some(PoseNet::new(
                spec.model.encoder_width,
                spec.model.decoder_width,
                vb.clone(),
            )?)
        } else {
            None
        };
        if let Some(path) = &spec.model.pretrained {
            let n = load_pretrained_encoder(&vars, "encoder", path, 1)
                .map_err(|e| TrainError::Batch(format!("model.pretrained: {e}")))?;
            tracing::info!(tensors = n, path = %path.display(), "loaded pretrained depth encoder");
            if pose.is_some() {
                load_pretrained_encoder(&vars, "pose_encoder", path, 2).map_err(|e| {
                    TrainError::Batch(format!("model.pretrained (pose encoder): {e}"))
                })?;
            }
        }
        let params = trainable(&vars);
        let s = &spec.schedule;
        let adam = Adam::new(params, s.beta1, s.beta2, s.eps)?;
        let (h, w) = (spec.dataset.height, spec.dataset.width);
        let grid = pixel_grid(h, w, DTYPE, device)?;
        Ok(BranchTrainer {
            spec: spec.clone(),
            branch,
            role,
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

    /// One training step on `samples` (the batch of `step`); with a peer, predictions are swapped and the
    /// distillation term is added.
    pub fn step(
        &mut self,
        step: u64,
        samples: Vec<Sample>,
        peer: Option<&mut dyn Peer>,
    ) -> Result<StepReport, TrainError> {
        let t0 = Instant::now();
        let report_now = step % self.spec.schedule.metrics_every == 0;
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
        let ours = self.prediction(step, &batch, &full[0].0, &full[0].1)?;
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
        let total = match self.role {
            Role::Sup => self.sup_loss(&batch, &full, teacher.as_ref(), &mut terms)?,
            Role::Unsup => {
                self.unsup_loss(step, &batch, &out.disp, &full, teacher.as_ref(), &mut terms)?
            }
            Role::Combined => self.unsup_loss(step, &batch, &out.disp, &full, None, &mut terms)?,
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

    fn sup_loss(
        &self,
        batch: &Batch,
        full: &[(Tensor, Tensor)],
        teacher: Option<&(Tensor, Tensor)>,
        terms: &mut BTreeMap<String, Tensor>,
    ) -> Result<Tensor, TrainError> {
        let l = &self.spec.loss;
        let distill = DistillParams {
            variant: l.distill_variant,
            tau: l.tau,
        };
        let gt = batch
            .sparse
            .as_ref()
            .ok_or_else(|| TrainError::Batch("the sup branch needs sparse depth".into()))?;
        let filter_m = if l.unprojected_filtering {
            Some(l.filter_m)
        } else {
            None
        };
        let n = full.len() as f64;
        let mut lik = Vec::new();
        let mut filt = Vec::new();
        let mut dist = Vec::new();
        for (depth, log_sigma) in full {
            let t = supervised_nll(depth, log_sigma, gt, l.mu_s, filter_m)?;
            lik.push(t.likelihood.clone());
            if let Some(f) = t.filtering {
                filt.push(f);
            }
            if let Some((td, ts)) = teacher {
                dist.push(distillation(depth, td, ts, distill)?);
            }
        }
        // Diagnostic (no gradient): mean |D − D_GT| over labelled pixels at full resolution, in metres.
        terms.insert("abs_err".into(), supervised_l1(&full[0].0.detach(), gt)?);
        let lik = (Tensor::stack(&lik, 0)?.sum_all()? / n)?;
        terms.insert("L_S,u'".into(), lik.clone());
        let mut lsu = lik;
        if !filt.is_empty() {
            let f = (Tensor::stack(&filt, 0)?.sum_all()? / n)?;
            terms.insert("filter".into(), f.clone());
            lsu = (lsu + f)?;
        }
        terms.insert("L_S,u".into(), lsu.clone());
        if dist.is_empty() {
            return Ok(lsu);
        }
        let d = (Tensor::stack(&dist, 0)?.sum_all()? / n)?;
        terms.insert("L_S,d".into(), d.clone());
        Ok((lsu + (d * l.lambda_s)?)?)
    }

    fn unsup_loss(
        &self,
        step: u64,
        batch: &Batch,
        disp: &[Tensor],
        full: &[(Tensor, Tensor)],
        teacher: Option<&(Tensor, Tensor)>,
        terms: &mut BTreeMap<String, Tensor>,
    ) -> Result<Tensor, TrainError> {
        let l = &self.spec.loss;
        let distill = DistillParams {
            variant: l.distill_variant,
            tau: l.tau,
        };
        let target = &batch.color[&FrameId::Cur];
        // Source views and their transforms from the target camera.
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
        if matches!(l.unsup_mode, UnsupMode::S | UnsupMode::MS) {
            sources.push((FrameId::Stereo, batch.stereo_t.clone()));
        }
        // Identity errors for auto-masking, with Monodepth2's 1e-5 noise to break ties (seeded by the step).
        let mut identity = Vec::new();
        if l.automask {
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.spec.seed ^ (step << 8) ^ (self.branch.index() as u64 + 17),
            );
            for (f, _) in &sources {
                let pe = photometric_error(&batch.color[f], target, l.alpha)?;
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
        }
        let n = full.len() as f64;
        let mut photo = Vec::new();
        let mut smooth = Vec::new();
        let mut l1 = Vec::new();
        let mut dist = Vec::new();
        for (s, ((depth, log_sigma), disp_s)) in full.iter().zip(disp).enumerate() {
            let points = backproject(depth, &batch.inv_k, &self.grid)?;
            let mut errors = identity.clone();
            for (f, t) in &sources {
                let pix = project(&points, &batch.k, t, batch.h, batch.w)?;
                let warped = sample_bilinear(&batch.color[f], &pix)?;
                errors.push(photometric_error(&warped, target, l.alpha)?);
            }
            // The 1e-5 tie-breaking noise can make the minimum slightly negative, and an error of exactly 0
            // would let log σ fall without bound under e/σ + μ log σ: floor the error before weighting by σ.
            let to_optimise = min_reprojection(&errors)?.clamp(PE_FLOOR, f64::INFINITY)?;
            if s == 0 {
                // Diagnostic (no gradient): the mean min-reprojection error at full resolution.
                terms.insert("pe".into(), to_optimise.detach().mean_all()?);
            }
            photo.push(match self.role {
                Role::Combined => to_optimise.mean_all()?,
                _ => uncertainty_weighted(&to_optimise, log_sigma, l.mu_u)?,
            });
            let (_, _, hs, ws) = disp_s.dims4()?;
            let img_s = if s == 0 {
                target.clone()
            } else {
                resize_bilinear(target, hs, ws)?
            };
            smooth.push((edge_aware_smoothness(disp_s, &img_s)? / 2f64.powi(s as i32))?);
            if self.role == Role::Combined {
                let gt = batch
                    .sparse
                    .as_ref()
                    .ok_or_else(|| TrainError::Batch("combined loss needs sparse depth".into()))?;
                l1.push(supervised_l1(depth, gt)?);
            }
            if let Some((td, ts)) = teacher {
                dist.push(distillation(depth, td, ts, distill)?);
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

    /// Augment and stack the samples of one step.
    fn prepare(&self, step: u64, samples: Vec<Sample>) -> Result<Batch, TrainError> {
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
            for f in &frames {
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

    /// Our detached full-resolution predictions in the canonical orientation.
    fn prediction(
        &self,
        step: u64,
        batch: &Batch,
        depth: &Tensor,
        log_sigma: &Tensor,
    ) -> Result<Prediction, TrainError> {
        let mut d: Vec<f32> = depth.detach().flatten_all()?.to_vec1()?;
        let mut s: Vec<f32> = log_sigma.detach().flatten_all()?.to_vec1()?;
        flip_maps(&mut d, &batch.flipped, batch.h, batch.w);
        flip_maps(&mut s, &batch.flipped, batch.h, batch.w);
        Ok(Prediction {
            step,
            sample_ids: batch.ids.clone(),
            batch: batch.b,
            height: batch.h,
            width: batch.w,
            depth: d,
            log_sigma: s,
        })
    }

    /// The peer's canonical maps in our (possibly flipped) view, as constants.
    fn teacher_tensors(
        &self,
        batch: &Batch,
        p: &Prediction,
    ) -> Result<(Tensor, Tensor), TrainError> {
        let mut d = p.depth.clone();
        let mut s = p.log_sigma.clone();
        flip_maps(&mut d, &batch.flipped, batch.h, batch.w);
        flip_maps(&mut s, &batch.flipped, batch.h, batch.w);
        let shape = (batch.b, 1, batch.h, batch.w);
        Ok((
            Tensor::from_vec(d, shape, &self.device)?,
            Tensor::from_vec(s, shape, &self.device)?,
        ))
    }

    /// Predict full-resolution depth (metres) and log σ for one image of the training size, in eval mode.
    pub fn predict(&self, img: &Image) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        predict_with(&self.net, img, &self.spec, &self.device)
    }

    /// Evaluate this branch (eval mode, no augmentation) on up to `limit` samples of `data` (0 = all).
    pub fn evaluate(&self, data: &dyn Dataset, limit: usize) -> Result<EvalReport, TrainError> {
        evaluate_net(
            &self.net,
            &self.spec,
            self.branch,
            &self.device,
            data,
            limit,
        )
    }

    /// Serialise weights, BatchNorm statistics, Adam moments, step and seeds.
    pub fn save_checkpoint(&self) -> Result<Vec<u8>, TrainError> {
        let mut tensors: Vec<(String, Tensor)> = Vec::new();
        let data = self
            .vars
            .varmap()
            .data()
            .lock()
            .expect("var map lock poisoned");
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        for n in names {
            tensors.push((format!("model/{n}"), data[n].as_tensor().clone()));
        }
        drop(data);
        for (n, m, v) in self.adam.state() {
            tensors.push((format!("adam.m/{n}"), m.clone()));
            tensors.push((format!("adam.v/{n}"), v.clone()));
        }
        let mut meta = BTreeMap::new();
        meta.insert("branch".to_string(), self.branch.as_str().to_string());
        meta.insert("kind".to_string(), self.spec.kind.as_str().to_string());
        meta.insert("next_step".to_string(), self.next_step.to_string());
        meta.insert("adam_t".to_string(), self.adam.steps_taken().to_string());
        meta.insert("bad_steps".to_string(), self.bad_steps.to_string());
        meta.insert("seed".to_string(), self.spec.seed.to_string());
        meta.insert("spec".to_string(), self.spec.to_toml());
        Ok(checkpoint::encode(&tensors, &meta)?)
    }

    /// Restore everything [`save_checkpoint`](Self::save_checkpoint) wrote; the network shapes must agree.
    pub fn load_checkpoint(&mut self, bytes: &[u8]) -> Result<(), TrainError> {
        let ck = checkpoint::decode(bytes)?;
        let branch = ck.meta("branch")?;
        if branch != self.branch.as_str() {
            return Err(CheckpointError::Mismatch(format!(
                "checkpoint is of the {branch} branch, this is {}",
                self.branch
            ))
            .into());
        }
        load_model_vars(&self.vars, &ck)?;
        let m = ck.group("adam.m/");
        let v = ck.group("adam.v/");
        let dev = self.device.clone();
        self.adam
            .restore(ck.meta_u64("adam_t")?, |n| {
                Some((
                    m.get(n)?.to_device(&dev).ok()?,
                    v.get(n)?.to_device(&dev).ok()?,
                ))
            })
            .map_err(|e| CheckpointError::Mismatch(e.to_string()))?;
        self.next_step = ck.meta_u64("next_step")?;
        self.bad_steps = ck.meta_u64("bad_steps").unwrap_or(0) as u32;
        Ok(())
    }
}

/// Copy a checkpoint's `model/` tensors into the variables (every variable must be present, same shape).
pub fn load_model_vars(vars: &SeededVarMap, ck: &checkpoint::Checkpoint) -> Result<(), TrainError> {
    let model = ck.group("model/");
    let data = vars.varmap().data().lock().expect("var map lock poisoned");
    for (name, var) in data.iter() {
        let t = model
            .get(name.as_str())
            .ok_or_else(|| CheckpointError::Mismatch(format!("parameter {name} is missing")))?;
        if t.shape() != var.shape() {
            return Err(CheckpointError::Mismatch(format!(
                "parameter {name}: checkpoint {:?}, network {:?}",
                t.shape(),
                var.shape()
            ))
            .into());
        }
        var.set(&t.to_device(var.device())?.to_dtype(var.dtype())?)?;
    }
    if let Some(extra) = model.keys().find(|k| !data.contains_key(**k)) {
        return Err(CheckpointError::Mismatch(format!(
            "checkpoint has parameter {extra} that the network lacks"
        ))
        .into());
    }
    Ok(())
}

/// A depth network rebuilt from a checkpoint alone (eval, predict, export).
pub struct LoadedModel {
    pub spec: JobSpec,
    pub branch: Branch,
    pub net: DepthNet,
    pub device: Device,
    pub next_step: u64,
}

impl LoadedModel {
    pub fn from_checkpoint(bytes: &[u8], device: &Device) -> Result<LoadedModel, TrainError> {
        let ck = checkpoint::decode(bytes)?;
        let spec = JobSpec::from_toml(ck.meta("spec")?)
            .map_err(|e| CheckpointError::Corrupt(format!("embedded job spec: {e}")))?;
        let branch: Branch = ck
            .meta("branch")?
            .parse()
            .map_err(CheckpointError::Corrupt)?;
        let vars = SeededVarMap::new(0);
        let vb = vars.var_builder(DTYPE, device);
        let cfg = DepthNetConfig {
            encoder_width: spec.model.encoder_width,
            decoder_width: spec.model.decoder_width,
            num_scales: spec.model.scales,
        };
        let net = DepthNet::new(&cfg, vb.clone())?;
        if Role::of(spec.kind, branch).uses_photometric() && spec.loss.unsup_mode != UnsupMode::S {
            PoseNet::new(spec.model.encoder_width, spec.model.decoder_width, vb)?;
        }
        load_model_vars(&vars, &ck)?;
        Ok(LoadedModel {
            next_step: ck.meta_u64("next_step")?,
            spec,
            branch,
            net,
            device: device.clone(),
        })
    }

    pub fn predict(&self, img: &Image) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        predict_with(&self.net, img, &self.spec, &self.device)
    }
}

/// Eval-mode forward of one image at the network's size: (depth in metres, log σ), each h×w.
pub fn predict_with(
    net: &DepthNet,
    img: &Image,
    spec: &JobSpec,
    dev: &Device,
) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
    if img.c != 3 || img.h % 32 != 0 || img.w % 32 != 0 {
        return Err(TrainError::Batch(format!(
            "image {}x{}x{}: need 3 channels and sides divisible by 32",
            img.c, img.h, img.w
        )));
    }
    let x = Tensor::from_vec(img.data.clone(), (1, 3, img.h, img.w), dev)?;
    let out = net.forward_t(&x, false)?;
    let (_, depth) = disp_to_depth(&out.disp[0], spec.model.min_depth, spec.model.max_depth)?;
    Ok((
        depth.flatten_all()?.to_vec1()?,
        out.log_sigma[0].flatten_all()?.to_vec1()?,
    ))
}

/// The mean depth metrics and uncertainty AUSE/AURG (abs_rel) of a branch over a list.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct EvalReport {
    pub metrics: DepthMetrics,
    pub ause: Option<f64>,
    pub aurg: Option<f64>,
    pub images: usize,
    /// Whether per-image median scaling was applied (mono-only models have no metric scale).
    pub median_scaling: bool,
}

/// How a branch's depth is evaluated: metric (no scaling) unless it was trained on monocular video alone
/// without LiDAR, which leaves its scale free (Monodepth2's median scaling then applies).
pub fn eval_options_for(spec: &JobSpec, branch: Branch) -> EvalOptions {
    let split = match spec.dataset.source {
        crate::spec::DataSource::Synthetic => EvalSplit::Other,
        crate::spec::DataSource::Kitti => EvalSplit::Eigen,
    };
    let role = Role::of(spec.kind, branch);
    let scale_free =
        role == Role::Unsup && spec.loss.unsup_mode == UnsupMode::M && spec.kind != JobKind::Mutual;
    if scale_free {
        EvalOptions::mono(split)
    } else {
        EvalOptions::metric(split)
    }
}

/// The trainer's validation and test evaluation: [`evaluate_model`] with the branch's protocol
/// ([`eval_options_for`]), without post-processing.
pub fn evaluate_net(
    net: &DepthNet,
    spec: &JobSpec,
    branch: Branch,
    dev: &Device,
    data: &dyn Dataset,
    limit: usize,
) -> Result<EvalReport, TrainError> {
    let opts = eval_options_for(spec, branch);
    let summary = evaluate_model(net, spec, dev, data, limit, &opts, false)?;
    Ok(EvalReport {
        metrics: summary.depth,
        ause: Some(summary.uncertainty.abs_rel.ause),
        aurg: Some(summary.uncertainty.abs_rel.aurg),
        images: summary.images,
        median_scaling: opts.median_scaling,
    })
}

/// All variables except BatchNorm running statistics (updated by the forward pass, not by Adam).
fn trainable(vars: &SeededVarMap) -> Vec<(String, Var)> {
    let data = vars.varmap().data().lock().expect("var map lock poisoned");
    data.iter()
        .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect()
}

fn up(x: &Tensor, h: usize, w: usize) -> candle_core::Result<Tensor> {
    let (_, _, xh, xw) = x.dims4()?;
    if (xh, xw) == (h, w) {
        Ok(x.clone())
    } else {
        resize_bilinear(x, h, w)
    }
}

/// Mirror the maps of flipped samples in place (batch of h×w maps).
fn flip_maps(v: &mut [f32], flipped: &[bool], h: usize, w: usize) {
    for (i, &f) in flipped.iter().enumerate() {
        if f {
            for row in v[i * h * w..(i + 1) * h * w].chunks_mut(w) {
                row.reverse();
            }
        }
    }
}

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
    }
}

/// A PNG of a sample's current frame at half size at most 320 wide.
fn thumbnail(s: &Sample) -> Result<Vec<u8>, TrainError> {
    let img = s
        .frames
        .get(&FrameId::Cur)
        .ok_or_else(|| TrainError::Batch(format!("sample {} has no current frame", s.id)))?;
    let step = (img.w / 320).max(2);
    let (tw, th) = (img.w / step, img.h / step);
    let mut rgb = image::RgbImage::new(tw as u32, th as u32);
    let plane = img.h * img.w;
    for y in 0..th {
        for x in 0..tw {
            let i = y * step * img.w + x * step;
            let px = |c: usize| (img.data[c * plane + i].clamp(0.0, 1.0) * 255.0).round() as u8;
            rgb.put_pixel(x as u32, y as u32, image::Rgb([px(0), px(1), px(2)]));
        }
    }
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(rgb)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(|e| TrainError::Batch(format!("thumbnail: {e}")))?;
    Ok(out)
}
