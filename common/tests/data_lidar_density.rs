//! The simulated HDL-64E scan at KITTI's 1242×375: a few per cent of the pixels, nothing above
//! the top beam, nothing on the sky.

use mdd_common::data::calib::Calibration;
use mdd_common::data::synthetic::render::render_view;
use mdd_common::data::synthetic::shapes::V3;
use mdd_common::data::velodyne::project_to_depth;
use mdd_common::data::SyntheticConfig;
use std::path::Path;

#[test]
fn lidar_density_and_coverage_at_kitti_resolution() {
    let cfg = SyntheticConfig {
        drives: 1,
        frames_per_drive: 5,
        width: 1242,
        height: 375,
        seed: 11,
        ..SyntheticConfig::default()
    };
    let rig = cfg.rig();
    let scanner = cfg.scanner();
    let scene = cfg.drive_scene(0);
    let frame = 2;
    let state = scene.at_frame(frame);
    let pose = scene.trajectory.pose(frame);
    let view = render_view(&state, &rig, &pose, 2, scene.exposure(frame));
    let scan = scanner.scan(&state, &rig, &pose, 1, false);
    let calib: Calibration = rig
        .calibration()
        .parsed(Path::new("synthetic/2011_09_26"))
        .expect("calibration");
    let sparse = project_to_depth(&scan, &calib, 2, (1242, 375), false);

    let density = sparse.density();
    assert!(
        (0.02..=0.08).contains(&density),
        "LiDAR density {density:.4} at 1242x375 is outside 2-8 %"
    );

    // Nothing on the sky, and every return lies within the beams' elevation range as seen
    // from the velodyne (back-projected with its depth).
    let k = calib.intrinsics(2);
    let top = scanner.top_elevation_deg();
    let mut min_row = usize::MAX;
    for v in 0..sparse.h {
        for u in 0..sparse.w {
            let z = f64::from(sparse.at(v, u));
            if z <= 0.0 {
                continue;
            }
            min_row = min_row.min(v);
            assert!(view.depth.at(v, u) > 0.0, "return at ({u}, {v}) on the sky");
            let p_cam0 = V3::new(
                (u as f64 - k[0][2]) / k[0][0] * z + rig.cam_x[2],
                (v as f64 - k[1][2]) / k[1][1] * z,
                z,
            );
            let p = rig.cam_point_to_velo(p_cam0);
            let el = p.z.atan2((p.x * p.x + p.y * p.y).sqrt()).to_degrees();
            assert!(
                el <= top + 0.3,
                "return at ({u}, {v}) is {el:.2}° up, above the top beam"
            );
        }
    }
    // The top beam (+2°) lands a little above the horizon row (cy = 187.5): nothing in the
    // upper part of the image.
    assert!(
        min_row as f64 > 0.3 * 375.0,
        "returns reach row {min_row}, above the top beam's region"
    );

    // Projected at a lower resolution, the same scan covers a larger fraction.
    let small = project_to_depth(&scan, &calib, 2, (640, 192), false);
    assert!(
        small.density() > 2.0 * density,
        "density at 640x192 {:.4} vs {density:.4}",
        small.density()
    );
}
