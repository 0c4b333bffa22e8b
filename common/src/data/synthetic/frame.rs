//! Everything the generator produces for one frame of a drive: the two camera views (with the
//! configured sensor gain and noise), the velodyne scan, and the annotated depth of each view.

use crate::data::image::DepthMap;
use crate::data::seed::{derive_seed, tags};
use crate::data::velodyne::VeloPoint;

use super::lidar::Scanner;
use super::render::{render_view, ViewRender};
use super::rig::{Pose, Rig};
use super::scene::DriveScene;
use super::sensor::Sensor;
use super::shapes::V3;
use super::SyntheticConfig;

/// The two colour views (camera 2 = left, camera 3 = right), their annotated-depth maps, and
/// the velodyne scan of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameData {
    pub views: [ViewRender; 2],
    pub annotated: [DepthMap; 2],
    pub scan: Vec<VeloPoint>,
}

/// An accumulated point is kept when its depth is within this fraction of the rendered depth at its
/// pixel (the depth benchmark cleans its accumulated scans against stereo the same way): it drops
/// points of other frames that the current view does not see (occluded, or on a car that moved) and
/// keeps those whose only error is where they fall inside their pixel.
pub const ANNOTATED_TOLERANCE: f64 = 0.1;

/// The noise seed of frame `frame`'s scan.
fn scan_seed(seed: u64, drive: usize, frame: usize) -> u64 {
    derive_seed(&[tags::LIDAR, seed, drive as u64, frame as u64])
}

/// Renders frame `frame` of drive `drive` of the dataset `cfg`. `front_only` casts only the
/// LiDAR columns that can land in front of the velodyne (see [`Scanner::scan`]).
pub fn render_frame(
    cfg: &SyntheticConfig,
    scene: &DriveScene,
    rig: &Rig,
    scanner: &Scanner,
    drive: usize,
    frame: usize,
    front_only: bool,
) -> FrameData {
    let seed = cfg.seed;
    let state = scene.at_frame(frame);
    let pose = scene.trajectory.pose(frame);
    let exposure = scene.exposure(frame);
    let mut views = [2, 3].map(|cam| render_view(&state, rig, &pose, cam, exposure));
    for (view, cam) in views.iter_mut().zip([2u64, 3]) {
        let sensor_seed = derive_seed(&[tags::SENSOR, seed, drive as u64, frame as u64, cam]);
        Sensor::for_view(cfg.exposure_jitter, cfg.sensor_noise, sensor_seed).apply(&mut view.rgb);
    }
    let scan = scanner.scan(
        &state,
        rig,
        &pose,
        scan_seed(seed, drive, frame),
        front_only,
    );
    let annotated = if cfg.annotated_window == 0 {
        [
            annotated_from_dense(&views[0].depth, rig, 2, scanner),
            annotated_from_dense(&views[1].depth, rig, 3, scanner),
        ]
    } else {
        let first = frame.saturating_sub(cfg.annotated_window);
        let last = (frame + cfg.annotated_window).min(cfg.frames_per_drive.saturating_sub(1));
        let mut points: Vec<V3> = Vec::new();
        for f in first..=last {
            let p_f = scene.trajectory.pose(f);
            let pts = if f == frame {
                scan.clone()
            } else {
                scanner.scan(
                    &scene.at_frame(f),
                    rig,
                    &p_f,
                    scan_seed(seed, drive, f),
                    true,
                )
            };
            points.extend(pts.iter().map(|p| velo_point_to_cam0(p, rig, &p_f, &pose)));
        }
        [
            accumulated_annotation(&points, &views[0].depth, rig, 2),
            accumulated_annotation(&points, &views[1].depth, rig, 3),
        ]
    };
    FrameData {
        views,
        annotated,
        scan,
    }
}

/// A velodyne point of the scan taken at `from` in camera 0 coordinates of the rig at `to`.
fn velo_point_to_cam0(p: &VeloPoint, rig: &Rig, from: &Pose, to: &Pose) -> V3 {
    let v = V3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let world = from.to_world(rig.velo_origin() + rig.velo_dir_to_cam(v));
    to.unrotate(world - to.position)
}

/// The accumulated points (camera 0 coordinates of this frame) projected into camera `cam` at the
/// dense map's size, nearest point per pixel, kept where they agree with the rendered depth within
/// [`ANNOTATED_TOLERANCE`]; each kept pixel holds its point's depth in 1/256 m steps.
pub fn accumulated_annotation(points: &[V3], dense: &DepthMap, rig: &Rig, cam: usize) -> DepthMap {
    let (w, h) = (dense.w, dense.h);
    let mut nearest = vec![f64::INFINITY; w * h];
    for p in points {
        let x = p.x - rig.cam_x[cam];
        if p.z <= 0.1 {
            continue;
        }
        let u = (rig.fx * x / p.z + rig.cx).round_ties_even();
        let v = (rig.fy * p.y / p.z + rig.cy).round_ties_even();
        if !(u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64) {
            continue;
        }
        let i = v as usize * w + u as usize;
        nearest[i] = nearest[i].min(p.z);
    }
    let mut out = DepthMap::zeros(h, w);
    for (i, &z) in nearest.iter().enumerate() {
        let d = f64::from(dense.data[i]);
        if z.is_finite() && d > 0.0 && (z - d).abs() <= ANNOTATED_TOLERANCE * d {
            out.data[i] = z as f32;
        }
    }
    out.quantized_to_png_steps()
}

/// The synthetic stand-in for the depth benchmark's annotated maps in the limit of many
/// accumulated scans: the dense depth wherever the LiDAR could have measured it — in front of the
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accumulated_points_are_kept_where_they_agree_with_the_render() {
        // A 8×4 rig: fx = 0.58·8 = 4.64, fy = 1.92·4 = 7.68, cx = 4, cy = 2; camera 2 sits at x = −0.06.
        let rig = Rig::kitti_like(8, 4);
        let mut dense = DepthMap::zeros(4, 8);
        dense.data.iter_mut().for_each(|d| *d = 10.0);
        // A point straight ahead of camera 2 lands on pixel (u, v) = (4, 2): x − (−0.06) = 0, y = 0.
        let ahead = |z: f64| V3::new(-0.06, 0.0, z);
        // Pixel (5, 2): x = (5 − 4)·z/4.64 relative to the camera.
        let right = |z: f64| V3::new(-0.06 + z / 4.64, 0.0, z);
        let points = [
            ahead(10.5),             // within 10 % of the render (10 m): kept ...
            ahead(10.25),            // ... and the nearer of two points on one pixel wins
            right(12.0), // 20 % off the render (an occluded point of another frame): dropped
            V3::new(0.0, 0.0, -5.0), // behind the camera: ignored
        ];
        let out = accumulated_annotation(&points, &dense, &rig, 2);
        let mut want = vec![0.0f32; 32];
        want[2 * 8 + 4] = 10.25; // a whole number of 1/256 m steps
        assert_eq!(out.data, want);
    }

    #[test]
    fn the_beam_stride_keeps_every_nth_laser_from_the_top() {
        let all = Scanner::hdl64e(0.17);
        let thin = Scanner::hdl64e(0.17).with_beam_stride(4);
        assert_eq!(thin.elevations_deg.len(), 16);
        assert_eq!(thin.elevations_deg[0], all.elevations_deg[0]);
        assert_eq!(thin.elevations_deg[1], all.elevations_deg[4]);
        assert_eq!(thin.top_elevation_deg(), all.top_elevation_deg());
        assert_eq!(
            Scanner::hdl64e(0.17).with_beam_stride(1).elevations_deg,
            all.elevations_deg
        );
    }
}
