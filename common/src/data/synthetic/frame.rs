//! Everything the generator produces for one frame of a drive.

use crate::data::image::DepthMap;
use crate::data::seed::{derive_seed, tags};
use crate::data::velodyne::VeloPoint;

use super::lidar::Scanner;
use super::render::{render_view, ViewRender};
use super::rig::Rig;
use super::scene::DriveScene;
use super::shapes::V3;

/// The two colour views (camera 2 = left, camera 3 = right), their annotated-depth maps, and
/// the velodyne scan of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameData {
    pub views: [ViewRender; 2],
    pub annotated: [DepthMap; 2],
    pub scan: Vec<VeloPoint>,
}

/// Renders frame `frame` of drive `drive` (of a dataset with `seed`). `front_only` casts only
/// the LiDAR columns that can land in front of the velodyne (see [`Scanner::scan`]).
pub fn render_frame(
    scene: &DriveScene,
    rig: &Rig,
    scanner: &Scanner,
    seed: u64,
    drive: usize,
    frame: usize,
    front_only: bool,
) -> FrameData {
    let state = scene.at_frame(frame);
    let pose = scene.trajectory.pose(frame);
    let exposure = scene.exposure(frame);
    let left = render_view(&state, rig, &pose, 2, exposure);
    let right = render_view(&state, rig, &pose, 3, exposure);
    let noise_seed = derive_seed(&[tags::LIDAR, seed, drive as u64, frame as u64]);
    let scan = scanner.scan(&state, rig, &pose, noise_seed, front_only);
    let annotated = [
        annotated_from_dense(&left.depth, rig, 2, scanner),
        annotated_from_dense(&right.depth, rig, 3, scanner),
    ];
    FrameData {
        views: [left, right],
        annotated,
        scan,
    }
}

/// The synthetic stand-in for the depth benchmark's annotated maps (11 accumulated scans in
/// KITTI): the dense depth wherever the LiDAR could have measured it — in front of the
/// velodyne, within its range, and between its bottom and top beams (with half a beam gap of
/// margin) as seen from the velodyne. Sky and everything above the top beam stay 0.
pub fn annotated_from_dense(
    dense: &DepthMap,
    rig: &Rig,
    cam: usize,
    scanner: &Scanner,
) -> DepthMap {
    let top = (scanner.top_elevation_deg() + 0.17).to_radians();
    let bottom = (scanner.bottom_elevation_deg() - 0.25).to_radians();
    let mut out = DepthMap::zeros(dense.h, dense.w);
    for v in 0..dense.h {
        for u in 0..dense.w {
            let z = f64::from(dense.at(v, u));
            if z <= 0.0 {
                continue;
            }
            let ray = rig.pixel_ray(u as f64, v as f64);
            let p_cam0 = V3::new(ray.x * z + rig.cam_x[cam], ray.y * z, z);
            let p = rig.cam_point_to_velo(p_cam0);
            let range = p.norm();
            let el = p.z.atan2((p.x * p.x + p.y * p.y).sqrt());
            if p.x > 0.0 && range <= scanner.max_range && el <= top && el >= bottom {
                out.data[v * dense.w + u] = dense.at(v, u);
            }
        }
    }
    out
}
