//! The synthetic recording rig: a KITTI-like stereo pair and velodyne on a car that drives
//! along the road, and the calibration files it implies.

use crate::data::calib::RigCalibration;

use super::shapes::V3;

/// Height of camera 0 above the road, metres.
pub const CAMERA_HEIGHT: f64 = 1.65;
/// Recording date used for every synthetic drive folder.
pub const DATE: &str = "2011_09_26";

/// Geometry of the rig (fixed for a dataset).
///
/// Like KITTI, camera 0 is the rectified reference (1.65 m above the road); the colour cameras
/// sit at x = −0.06 m (camera 2, left) and x = +0.48 m (camera 3, right), a 0.54 m baseline.
/// The intrinsics follow Monodepth2's normalised KITTI K: fx = 0.58·W, fy = 1.92·H,
/// cx = 0.5·W, cy = 0.5·H (0-based pixel centres). The velodyne is mounted 0.08 m above and
/// 0.27 m behind camera 0 with a small fixed rotation, as in KITTI's `calib_velo_to_cam.txt`.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Positions of cameras 0..3 along the rectified x axis.
    pub cam_x: [f64; 4],
    /// Velodyne → camera 0 rotation (row-major; columns are the velodyne axes in camera 0).
    pub velo_r: [[f64; 3]; 3],
    /// Velodyne origin in camera 0 coordinates.
    pub velo_t: [f64; 3],
}

fn rot_x(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_y(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rot_z(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

pub fn mat3_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

pub fn mat3_apply(m: &[[f64; 3]; 3], v: V3) -> V3 {
    V3::new(
        m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
        m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
        m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
    )
}

pub fn mat3_apply_transposed(m: &[[f64; 3]; 3], v: V3) -> V3 {
    V3::new(
        m[0][0] * v.x + m[1][0] * v.y + m[2][0] * v.z,
        m[0][1] * v.x + m[1][1] * v.y + m[2][1] * v.z,
        m[0][2] * v.x + m[1][2] * v.y + m[2][2] * v.z,
    )
}

impl Rig {
    /// The KITTI-like rig for `width × height` images.
    pub fn kitti_like(width: usize, height: usize) -> Self {
        // Velodyne axes (x forward, y left, z up) in camera coordinates (x right, y down,
        // z forward), then a small mounting rotation about the velodyne's own axes.
        let axes = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]];
        let deg = std::f64::consts::PI / 180.0;
        let mount = mat3_mul(
            &rot_z(0.4 * deg),
            &mat3_mul(&rot_y(-0.3 * deg), &rot_x(0.2 * deg)),
        );
        Self {
            width,
            height,
            fx: 0.58 * width as f64,
            fy: 1.92 * height as f64,
            cx: 0.5 * width as f64,
            cy: 0.5 * height as f64,
            cam_x: [0.0, 0.54, -0.06, 0.48],
            velo_r: mat3_mul(&axes, &mount),
            velo_t: [0.0, -0.08, -0.27],
        }
    }

    /// The rig's calibration in the form written to `calib_*.txt`.
    pub fn calibration(&self) -> RigCalibration {
        RigCalibration {
            image_size: (self.width, self.height),
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            cam_x: self.cam_x,
            velo_r: self.velo_r,
            velo_t: self.velo_t,
        }
    }

    /// The stereo baseline between cameras 2 and 3.
    pub fn baseline(&self) -> f64 {
        self.cam_x[3] - self.cam_x[2]
    }

    /// Direction (camera frame, z = 1) of the ray through the centre of pixel (u, v).
    pub fn pixel_ray(&self, u: f64, v: f64) -> V3 {
        V3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// A velodyne-frame vector in camera 0 coordinates (rotation only).
    pub fn velo_dir_to_cam(&self, v: V3) -> V3 {
        mat3_apply(&self.velo_r, v)
    }

    /// A camera 0 point in velodyne coordinates.
    pub fn cam_point_to_velo(&self, p: V3) -> V3 {
        let t = V3::new(self.velo_t[0], self.velo_t[1], self.velo_t[2]);
        mat3_apply_transposed(&self.velo_r, p - t)
    }

    /// The velodyne origin in camera 0 coordinates.
    pub fn velo_origin(&self) -> V3 {
        V3::new(self.velo_t[0], self.velo_t[1], self.velo_t[2])
    }
}

/// Where camera 0 is at one frame: world position and yaw (positive turns right, towards +X).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub position: V3,
    pub yaw: f64,
}

impl Pose {
    /// A camera-frame direction in world coordinates.
    pub fn rotate(&self, v: V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        V3::new(c * v.x + s * v.z, v.y, -s * v.x + c * v.z)
    }

    /// A world direction in camera coordinates.
    pub fn unrotate(&self, v: V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        V3::new(c * v.x - s * v.z, v.y, s * v.x + c * v.z)
    }

    /// A camera 0 point in world coordinates.
    pub fn to_world(&self, p: V3) -> V3 {
        self.position + self.rotate(p)
    }
}

/// How the rig moves through a drive: forward at `speed` metres per frame, weaving gently
/// around its lane centre, with the heading following the weave (so yaw stays within a few
/// degrees).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trajectory {
    pub speed: f64,
    pub lane_x: f64,
    pub sway_amp: f64,
    pub sway_period: f64,
    pub sway_phase: f64,
}

impl Trajectory {
    pub fn pose(&self, frame: usize) -> Pose {
        let z = self.speed * frame as f64;
        let w = 2.0 * std::f64::consts::PI / self.sway_period;
        let x = self.lane_x + self.sway_amp * (w * z + self.sway_phase).sin();
        let slope = self.sway_amp * w * (w * z + self.sway_phase).cos();
        Pose {
            position: V3::new(x, -CAMERA_HEIGHT, z),
            yaw: slope.atan(),
        }
    }
}
