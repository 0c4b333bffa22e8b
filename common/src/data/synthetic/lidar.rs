//! A simulated 64-beam spinning LiDAR, modelled on the Velodyne HDL-64E of KITTI.
//!
//! 64 lasers from one origin: an upper block of 32 evenly spaced from +2.0° to −8.33° and a
//! lower block of 32 from −8.83° to −24.8°; one full turn in azimuth steps of
//! `azimuth_step_deg` (0.17° by default, KITTI's 10 Hz setting, about 2,100 columns). A ray
//! returns a point only where it meets geometry within 0.9–120 m (never on the sky), with a
//! 1 cm Gaussian range noise and the surface's albedo as reflectance. Points are in the
//! velodyne frame (x forward, y left, z up), ordered laser by laser from the top, each laser's
//! turn starting behind the car and sweeping clockwise seen from above.

use crate::data::velodyne::VeloPoint;

use super::rig::{Pose, Rig};
use super::scene::FrameScene;
use super::shapes::{Ray, V3};
use super::texture::{albedo, hash3, SurfacePoint};

/// The scanner's beam layout and limits.
#[derive(Clone, Debug, PartialEq)]
pub struct Scanner {
    /// Elevation of each laser in degrees, top first.
    pub elevations_deg: Vec<f64>,
    pub azimuth_step_deg: f64,
    pub min_range: f64,
    pub max_range: f64,
    pub range_noise: f64,
}

impl Scanner {
    /// The HDL-64E-like layout with the given azimuth step.
    pub fn hdl64e(azimuth_step_deg: f64) -> Self {
        let mut elevations_deg = Vec::with_capacity(64);
        for i in 0..32 {
            elevations_deg.push(2.0 + (-8.33 - 2.0) * i as f64 / 31.0);
        }
        for i in 0..32 {
            elevations_deg.push(-8.83 + (-24.8 + 8.83) * i as f64 / 31.0);
        }
        Self {
            elevations_deg,
            azimuth_step_deg,
            min_range: 0.9,
            max_range: 120.0,
            range_noise: 0.01,
        }
    }

    /// The same scanner with every `stride`-th laser kept, from the top (a stride of 0 or 1 keeps all).
    pub fn with_beam_stride(mut self, stride: usize) -> Self {
        if stride > 1 {
            self.elevations_deg = self.elevations_deg.into_iter().step_by(stride).collect();
        }
        self
    }

    pub fn top_elevation_deg(&self) -> f64 {
        self.elevations_deg.iter().copied().fold(f64::MIN, f64::max)
    }

    pub fn bottom_elevation_deg(&self) -> f64 {
        self.elevations_deg.iter().copied().fold(f64::MAX, f64::min)
    }

    /// Azimuth columns per turn.
    pub fn columns(&self) -> usize {
        (360.0 / self.azimuth_step_deg).round().max(1.0) as usize
    }

    /// Scans the scene from the rig at `pose`. With `front_only`, only columns within ±95° of
    /// forward are cast: they are exactly the columns whose points can have velodyne x ≥ 0, so
    /// the result equals the full scan with the rear points removed, in the same order.
    pub fn scan(
        &self,
        scene: &FrameScene<'_>,
        rig: &Rig,
        pose: &Pose,
        noise_seed: u64,
        front_only: bool,
    ) -> Vec<VeloPoint> {
        let origin = pose.to_world(rig.velo_origin());
        let columns = self.columns();
        let step = 360.0 / columns as f64;
        let mut points = Vec::new();
        for (laser, &el_deg) in self.elevations_deg.iter().enumerate() {
            let el = el_deg.to_radians();
            let (sin_el, cos_el) = el.sin_cos();
            for col in 0..columns {
                let az_deg = 180.0 - col as f64 * step;
                if front_only && az_deg.abs() > 95.0 {
                    continue;
                }
                let az = az_deg.to_radians();
                let dv = V3::new(cos_el * az.cos(), cos_el * az.sin(), sin_el);
                let dw = pose.rotate(rig.velo_dir_to_cam(dv));
                let ray = Ray::new(origin, dw);
                let Some(hit) = scene.trace(&ray, self.min_range, self.max_range) else {
                    continue;
                };
                // Box–Muller from two hashed uniforms, so every ray's noise is independent of
                // which other rays were cast.
                let u1 = hash3(laser as i64, col as i64, 1, noise_seed).max(1e-12);
                let u2 = hash3(laser as i64, col as i64, 2, noise_seed);
                let gauss = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                let range = hit.t + self.range_noise * gauss;
                let p = ray.at(hit.t);
                let sp = SurfacePoint {
                    p,
                    local: p - hit.origin,
                    n: hit.normal,
                    fp: 0.05,
                };
                let a = albedo(&hit.material, &sp, scene.drive.texture_seed);
                let reflectance = 0.299 * a[0] + 0.587 * a[1] + 0.114 * a[2];
                points.push([
                    (dv.x * range) as f32,
                    (dv.y * range) as f32,
                    (dv.z * range) as f32,
                    reflectance.clamp(0.0, 1.0),
                ]);
            }
        }
        points
    }
}
