//! Ray casting one camera view: colour, z-depth and instance mask.

use crate::data::image::{DepthMap, Mask, Rgb8};

use super::rig::{Pose, Rig};
use super::scene::{FrameScene, MAX_DISTANCE};
use super::shapes::{Ray, V3};
use super::texture::{albedo, sky, Material, SurfacePoint};

/// One rendered camera view.
///
/// Each pixel casts one ray through its centre (`(u − cx)/fx, (v − cy)/fy, 1` in the camera
/// frame), so the hit parameter is the z-depth. Shading is Lambertian under a sun plus ambient
/// light, with contact shadows under cars, distance fog that fades into the sky colour by
/// [`MAX_DISTANCE`], and the frame's exposure. Depth is stored in the 1/256 m steps of a KITTI
/// depth PNG (0 for sky), so the in-memory data and the written files agree exactly.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRender {
    pub rgb: Rgb8,
    /// z-depth in metres, quantised to 1/256 m; 0 = sky.
    pub depth: DepthMap,
    pub mask: Mask,
}

const AMBIENT: f64 = 0.58;
const SUN: f64 = 0.55;
/// Distance (m) at which the fog starts.
const FOG_START: f64 = 60.0;

fn smoothstep(a: f64, b: f64, x: f64) -> f64 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Renders camera `cam` (0..3) of the rig at `pose` in `scene`.
pub fn render_view(
    scene: &FrameScene<'_>,
    rig: &Rig,
    pose: &Pose,
    cam: usize,
    exposure: f64,
) -> ViewRender {
    let (w, h) = (rig.width, rig.height);
    let origin = pose.to_world(V3::new(rig.cam_x[cam], 0.0, 0.0));
    let seed = scene.drive.texture_seed;
    let sun = scene.drive.sun;
    let mut rgb = Vec::with_capacity(w * h * 3);
    let mut depth = Vec::with_capacity(w * h);
    let mut mask = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let d = pose.rotate(rig.pixel_ray(u as f64, v as f64));
            let len = d.norm();
            let dir = d * (1.0 / len);
            let ray = Ray::new(origin, d);
            let hit = scene.trace(&ray, 1e-4, MAX_DISTANCE / len);
            let (colour, z, id) = match hit {
                Some(hit) => {
                    let p = ray.at(hit.t);
                    let dist = hit.t * len;
                    let cos = hit.normal.dot(dir).abs().max(0.02);
                    let fp = dist / rig.fx / cos.sqrt();
                    let sp = SurfacePoint {
                        p,
                        local: p - hit.origin,
                        n: hit.normal,
                        fp,
                    };
                    let base = albedo(&hit.material, &sp, seed);
                    let mut light = AMBIENT + SUN * hit.normal.dot(sun).max(0.0);
                    if matches!(hit.material, Material::Road | Material::Grass) {
                        light *= scene.ground_light(p);
                    }
                    let fog = smoothstep(FOG_START, MAX_DISTANCE, dist);
                    let haze = if fog > 0.0 { sky(dir, seed) } else { [0.0; 3] };
                    let c = [0, 1, 2].map(|i| {
                        let lit = f64::from(base[i]) * light;
                        lit + (f64::from(haze[i]) - lit) * fog
                    });
                    (c, hit.t, hit.instance)
                }
                None => (sky(dir, seed).map(f64::from), 0.0, 0),
            };
            for c in colour {
                rgb.push(((c * exposure).clamp(0.0, 1.0) * 255.0).round() as u8);
            }
            depth.push(z as f32);
            mask.push(id);
        }
    }
    let depth = DepthMap { h, w, data: depth }.quantized_to_png_steps();
    ViewRender {
        rgb: Rgb8 { w, h, data: rgb },
        depth,
        mask: Mask { h, w, data: mask },
    }
}
