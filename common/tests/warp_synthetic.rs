//! Warping one view of a synthetic stereo pair to the other with the true depth gives a far lower
//! photometric error than with a wrong depth; the identity pose returns the image.

use candle_core::{DType, Device, Tensor};
use mdd_common::data::{
    DataConfig, Dataset, FrameId, GtSource, Side, Split, SyntheticConfig, SyntheticDataset,
};
use mdd_common::geometry::{
    backproject, identity4, invert_intrinsics, mats_to_tensor, pixel_grid, project,
    stereo_transform,
};
use mdd_common::losses::photometric_error;
use mdd_common::ops::sample_bilinear;

fn warp_error(
    depth: &[f32],
    sample: &mdd_common::data::Sample,
    source: FrameId,
    t: [[f32; 4]; 4],
) -> f32 {
    let dev = Device::Cpu;
    let cur = &sample.frames[&FrameId::Cur];
    let (h, w) = (cur.h, cur.w);
    let d = Tensor::from_vec(depth.to_vec(), (1, 1, h, w), &dev).unwrap();
    let k = mats_to_tensor(&[sample.k], DType::F32, &dev).unwrap();
    let ki = mats_to_tensor(&[invert_intrinsics(&sample.k)], DType::F32, &dev).unwrap();
    let tt = mats_to_tensor(&[t], DType::F32, &dev).unwrap();
    let grid = pixel_grid(h, w, DType::F32, &dev).unwrap();
    let pix = project(&backproject(&d, &ki, &grid).unwrap(), &k, &tt, h, w).unwrap();
    let src = &sample.frames[&source];
    let src = Tensor::from_vec(src.data.clone(), (1, 3, h, w), &dev).unwrap();
    let tgt = Tensor::from_vec(cur.data.clone(), (1, 3, h, w), &dev).unwrap();
    let warped = sample_bilinear(&src, &pix).unwrap();
    // Leave out the left columns that see outside the other camera.
    let pe = photometric_error(&warped, &tgt, 0.85)
        .unwrap()
        .narrow(3, w / 8, w - w / 4)
        .unwrap();
    pe.mean_all().unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn true_depth_warps_better_than_wrong_depth() {
    let cfg = SyntheticConfig {
        drives: 1,
        frames_per_drive: 6,
        width: 160,
        height: 64,
        seed: 5,
        ..SyntheticConfig::default()
    };
    let mut data = DataConfig::new(160, 64);
    data.frames = vec![FrameId::Cur, FrameId::Stereo];
    data.gt_source = GtSource::Dense;
    let ds = SyntheticDataset::new(cfg, Split::Train, data).unwrap();
    let sample = ds.get(0).unwrap();
    let gt = sample.gt_depth.as_ref().unwrap();
    let cur = &sample.frames[&FrameId::Cur];
    assert_eq!(
        (gt.h, gt.w),
        (cur.h, cur.w),
        "synthetic GT is rendered at the training size"
    );
    // Sky has no depth value: it is at infinity, which 1 km approximates for a 0.54 m baseline.
    let depth: Vec<f32> = gt
        .data
        .iter()
        .map(|&d| if d > 0.0 { d } else { 1000.0 })
        .collect();
    let t = stereo_transform(sample.baseline, matches!(sample.side, Side::Left), false);
    let e_true = warp_error(&depth, &sample, FrameId::Stereo, t);
    let far: Vec<f32> = depth.iter().map(|d| d * 2.0).collect();
    let near: Vec<f32> = depth.iter().map(|d| d * 0.5).collect();
    let e_far = warp_error(&far, &sample, FrameId::Stereo, t);
    let e_near = warp_error(&near, &sample, FrameId::Stereo, t);
    eprintln!("pe: true {e_true:.4}, depth x2 {e_far:.4}, depth x0.5 {e_near:.4}");
    assert!(
        e_true < 0.6 * e_far && e_true < 0.6 * e_near,
        "true {e_true}, x2 {e_far}, x0.5 {e_near}"
    );
    // The identity transform samples every pixel at itself.
    let e_id = warp_error(&depth, &sample, FrameId::Cur, identity4());
    assert!(e_id < 1e-4, "identity warp error {e_id}");
}
