//! The datasets of a job: train, validation and test lists, opened from the job spec for one branch.

use crate::data::{
    DataConfig, DataError, Dataset, GtSource, KittiDataset, SparseSource, Split, SyntheticConfig,
    SyntheticDataset,
};
use crate::spec::{Branch, DataSource, EvalProtocol, JobSpec, SparseKind};
use crate::train::{frames_for, Role};

pub struct JobData {
    pub train: Box<dyn Dataset>,
    pub val: Box<dyn Dataset>,
    pub test: Box<dyn Dataset>,
}

/// The synthetic generator's settings for a job (the scenes depend on `dataset.data_seed` only, so every
/// job of a sweep trains and tests on the same drives).
pub fn synthetic_config(spec: &JobSpec) -> SyntheticConfig {
    let d = &spec.dataset;
    SyntheticConfig {
        drives: d.drives,
        frames_per_drive: d.frames_per_drive,
        width: d.width * d.native_scale,
        height: d.height * d.native_scale,
        seed: d.data_seed,
        lidar_azimuth_step_deg: d.lidar_azimuth_step,
        test_drives: d.test_drives,
        lidar_beam_stride: d.lidar_beam_stride,
        annotated_window: d.annotated_window,
        sensor_noise: d.sensor_noise,
        exposure_jitter: d.exposure_jitter,
    }
}

/// What the training list delivers to `branch`: its frames, and sparse depth where its loss uses LiDAR.
pub fn train_data_config(spec: &JobSpec, branch: Branch) -> DataConfig {
    let mut c = DataConfig::new(spec.dataset.width, spec.dataset.height);
    c.frames = frames_for(spec, branch);
    c.sparse_source = if Role::of(spec.kind, branch).uses_lidar() {
        match spec.dataset.sparse {
            SparseKind::Velodyne => SparseSource::Velodyne,
            SparseKind::Annotated => SparseSource::Annotated,
        }
    } else {
        SparseSource::None
    };
    c.gt_source = GtSource::None;
    c.image_ext = Some(spec.dataset.ext.clone());
    c
}

/// The evaluation's ground truth: for synthetic data the velodyne scan projected at the native resolution
/// (`eval.protocol = "kitti"`, as KITTI's Eigen split is scored) or the dense rendered depth (`"dense"`); for
/// KITTI whatever the tree has (annotated depth, else the velodyne scans).
pub fn eval_gt_source(spec: &JobSpec) -> GtSource {
    match (spec.dataset.source, spec.eval.protocol) {
        (DataSource::Synthetic, EvalProtocol::Kitti) => GtSource::Velodyne,
        (DataSource::Synthetic, EvalProtocol::Dense) => GtSource::Dense,
        (DataSource::Kitti, _) => GtSource::Auto,
    }
}

/// Evaluation lists: the current frame and the ground truth at its native resolution.
pub fn eval_data_config(spec: &JobSpec) -> DataConfig {
    let mut c = DataConfig::new(spec.dataset.width, spec.dataset.height);
    c.frames = vec![crate::data::FrameId::Cur];
    c.sparse_source = SparseSource::None;
    c.gt_source = eval_gt_source(spec);
    c.image_ext = Some(spec.dataset.ext.clone());
    c
}

pub fn open_job_data(spec: &JobSpec, branch: Branch) -> Result<JobData, DataError> {
    let train_cfg = train_data_config(spec, branch);
    let eval_cfg = eval_data_config(spec);
    match spec.dataset.source {
        DataSource::Synthetic => {
            let cfg = synthetic_config(spec);
            Ok(JobData {
                train: Box::new(SyntheticDataset::new(cfg.clone(), Split::Train, train_cfg)?),
                val: Box::new(SyntheticDataset::new(
                    cfg.clone(),
                    Split::Val,
                    eval_cfg.clone(),
                )?),
                test: Box::new(SyntheticDataset::new(cfg, Split::Test, eval_cfg)?),
            })
        }
        DataSource::Kitti => {
            let d = &spec.dataset;
            let root = d
                .root
                .as_ref()
                .ok_or_else(|| DataError::Config("dataset.root is not set".into()))?;
            let resolve = |p: &std::path::Path| {
                if p.is_absolute() {
                    p.to_path_buf()
                } else {
                    root.join(p)
                }
            };
            let train_split = d
                .train_split
                .as_ref()
                .ok_or_else(|| DataError::Config("dataset.train_split is not set".into()))?;
            let train = KittiDataset::open(root, &resolve(train_split), train_cfg)?;
            let val_split = d.val_split.as_ref().unwrap_or(train_split);
            let test_split = d
                .test_split
                .as_ref()
                .or(d.val_split.as_ref())
                .unwrap_or(train_split);
            Ok(JobData {
                train: Box::new(train),
                val: Box::new(KittiDataset::open(
                    root,
                    &resolve(val_split),
                    eval_cfg.clone(),
                )?),
                test: Box::new(KittiDataset::open(root, &resolve(test_split), eval_cfg)?),
            })
        }
    }
}
