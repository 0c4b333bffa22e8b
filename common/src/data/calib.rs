//! KITTI calibration files: parsing (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`), the
//! intrinsics and baseline they imply, and writing them for the synthetic generator.
//!
//! Parsing follows Monodepth2's `read_calib_file`: each line is split at the first `:`; a value
//! that parses as numbers becomes a float array, anything else (e.g. `calib_time`) stays text.
//!
//! Pixel convention. Monodepth2 projects velodyne points with `u = round(x) − 1`, i.e. it reads
//! the coordinates that `P_rect` produces as 1-based (MATLAB) pixel positions: the centre of
//! 0-based column `j` is at `x = j + 1`. Our intrinsics `K` use 0-based pixel centres (the grid
//! Monodepth2's `BackprojectDepth` uses), so `K = P_rect[:3, :3]` with `cx`, `cy` reduced by 1.
//! The synthetic generator writes `P_rect` with the same +1, so that projecting its scans with
//! Monodepth2's semantics lands each point on the pixel whose ray it lies nearest to.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::bounded_read::{read_text_bounded, MAX_CALIB_BYTES};
use super::error::DataError;

/// One parsed calibration file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CalibFile {
    pub numbers: BTreeMap<String, Vec<f64>>,
    pub text: BTreeMap<String, String>,
}

impl CalibFile {
    /// Parses calibration text with Monodepth2's `read_calib_file` rules.
    pub fn parse(content: &str) -> Self {
        let mut out = CalibFile::default();
        for line in content.lines() {
            let Some((key, value)) = line.split_once(':') else {
                continue;
            };
            let key = key.trim().to_string();
            let parsed: Result<Vec<f64>, _> =
                value.split_whitespace().map(str::parse::<f64>).collect();
            match parsed {
                Ok(v) if !v.is_empty() => {
                    out.numbers.insert(key, v);
                }
                _ => {
                    out.text.insert(key, value.trim().to_string());
                }
            }
        }
        out
    }

    /// Reads (at most [`MAX_CALIB_BYTES`]) and parses a calibration file. Errors name keys and numbers,
    /// never the file's text.
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let content = read_text_bounded(
            path,
            MAX_CALIB_BYTES,
            "the calibration of a split line's date",
        )?;
        Ok(Self::parse(&content))
    }

    /// The numbers under `key`, which must hold exactly `n` values.
    pub fn get(&self, key: &str, n: usize, path: &Path) -> Result<&[f64], DataError> {
        let v = self.numbers.get(key).ok_or_else(|| DataError::Calib {
            path: path.to_path_buf(),
            reason: format!("key {key:?} is missing or not numeric"),
        })?;
        if v.len() != n {
            return Err(DataError::Calib {
                path: path.to_path_buf(),
                reason: format!("key {key:?} has {} values, expected {n}", v.len()),
            });
        }
        Ok(v)
    }
}

/// The calibration of one recording date: what loading and projecting need.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// `P_rect_00` … `P_rect_03`, 3×4, row-major (KITTI's 1-based pixel convention).
    pub p_rect: [[[f64; 4]; 3]; 4],
    /// `R_rect_00`.
    pub r_rect_00: [[f64; 3]; 3],
    /// `S_rect_02` as (width, height): the rectified image size.
    pub image_size: (usize, usize),
    /// Velodyne to camera-0 transform, 4×4, from `R` and `T` of `calib_velo_to_cam.txt`.
    pub velo_to_cam: [[f64; 4]; 4],
    /// The file the camera calibration came from (for messages).
    pub source: PathBuf,
}

pub const CAM_TO_CAM_FILE: &str = "calib_cam_to_cam.txt";
pub const VELO_TO_CAM_FILE: &str = "calib_velo_to_cam.txt";

impl Calibration {
    /// Loads `<date_dir>/calib_cam_to_cam.txt` and `<date_dir>/calib_velo_to_cam.txt`.
    pub fn load(date_dir: &Path) -> Result<Self, DataError> {
        let cam_path = date_dir.join(CAM_TO_CAM_FILE);
        let velo_path = date_dir.join(VELO_TO_CAM_FILE);
        let cam = CalibFile::read(&cam_path)?;
        let velo = CalibFile::read(&velo_path)?;
        Self::from_files(&cam, &cam_path, &velo, &velo_path)
    }

    /// Builds the calibration from parsed files; the paths name them in errors.
    pub fn from_files(
        cam: &CalibFile,
        cam_path: &Path,
        velo: &CalibFile,
        velo_path: &Path,
    ) -> Result<Self, DataError> {
        let mut p_rect = [[[0.0; 4]; 3]; 4];
        for (i, p) in p_rect.iter_mut().enumerate() {
            let v = cam.get(&format!("P_rect_0{i}"), 12, cam_path)?;
            for r in 0..3 {
                for c in 0..4 {
                    p[r][c] = v[r * 4 + c];
                }
            }
        }
        let r = cam.get("R_rect_00", 9, cam_path)?;
        let mut r_rect_00 = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r_rect_00[i][j] = r[i * 3 + j];
            }
        }
        let s = cam.get("S_rect_02", 2, cam_path)?;
        let valid_size = |x: f64| x >= 1.0 && x.fract() == 0.0 && x < 1e6;
        if !valid_size(s[0]) || !valid_size(s[1]) {
            return Err(DataError::Calib {
                path: cam_path.to_path_buf(),
                reason: format!("S_rect_02 = {s:?} is not a positive integer size"),
            });
        }
        let image_size = (s[0] as usize, s[1] as usize);
        let rv = velo.get("R", 9, velo_path)?;
        let tv = velo.get("T", 3, velo_path)?;
        let mut velo_to_cam = [[0.0; 4]; 4];
        for i in 0..3 {
            for j in 0..3 {
                velo_to_cam[i][j] = rv[i * 3 + j];
            }
            velo_to_cam[i][3] = tv[i];
        }
        velo_to_cam[3][3] = 1.0;
        let calib = Self {
            p_rect,
            r_rect_00,
            image_size,
            velo_to_cam,
            source: cam_path.to_path_buf(),
        };
        for cam_no in [2, 3] {
            let p = &calib.p_rect[cam_no];
            if !(p[0][0] > 0.0 && p[1][1] > 0.0) {
                return Err(DataError::Calib {
                    path: cam_path.to_path_buf(),
                    reason: format!("P_rect_0{cam_no} has non-positive focal lengths"),
                });
            }
        }
        if calib.baseline().is_nan() || calib.baseline() <= 0.0 {
            return Err(DataError::Calib {
                path: cam_path.to_path_buf(),
                reason: format!(
                    "P_rect_02/P_rect_03 give a non-positive baseline {}",
                    calib.baseline()
                ),
            });
        }
        Ok(calib)
    }

    /// Intrinsics of colour camera `cam` (2 or 3) at the native size, 0-based pixel centres.
    pub fn intrinsics(&self, cam: usize) -> [[f64; 3]; 3] {
        let p = &self.p_rect[cam];
        [
            [p[0][0], p[0][1], p[0][2] - 1.0],
            [p[1][0], p[1][1], p[1][2] - 1.0],
            [0.0, 0.0, 1.0],
        ]
    }

    /// 4×4 intrinsics of camera `cam` scaled to a `w × h` image (see [`scale_intrinsics`]).
    pub fn k_at(&self, cam: usize, w: usize, h: usize) -> [[f32; 4]; 4] {
        scale_intrinsics(&self.intrinsics(cam), self.image_size, (w, h))
    }

    /// The stereo baseline in metres: the horizontal offset between cameras 2 and 3,
    /// `(P_rect_02[0,3] − P_rect_03[0,3]) / fx` (for KITTI about 0.54 m; with camera 2 at the
    /// rectified origin this is `−P_rect_03[0,3] / fx`).
    pub fn baseline(&self) -> f64 {
        (self.p_rect[2][0][3] - self.p_rect[3][0][3]) / self.p_rect[3][0][0]
    }

    /// Monodepth2's `P_velo2im = P_rect_0cam · R_cam2rect · velo2cam` (3×4).
    pub fn velo_to_image(&self, cam: usize) -> [[f64; 4]; 3] {
        let mut r_cam2rect = [[0.0; 4]; 4];
        for (row, r) in r_cam2rect.iter_mut().zip(&self.r_rect_00) {
            row[..3].copy_from_slice(r);
        }
        r_cam2rect[3][3] = 1.0;
        let rect_velo = mat4_mul(&r_cam2rect, &self.velo_to_cam);
        let p = &self.p_rect[cam];
        let mut out = [[0.0; 4]; 3];
        for i in 0..3 {
            for j in 0..4 {
                out[i][j] = (0..4).map(|k| p[i][k] * rect_velo[k][j]).sum();
            }
        }
        out
    }
}

fn mat4_mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            out[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// Scales 0-based-centre intrinsics from a `native` (w, h) image to a `target` one resized with
/// pixel-area alignment: `f' = f·s`, `c' = (c + 0.5)·s − 0.5`, per axis. Returns the 4×4 form.
pub fn scale_intrinsics(
    k: &[[f64; 3]; 3],
    native: (usize, usize),
    target: (usize, usize),
) -> [[f32; 4]; 4] {
    let sx = target.0 as f64 / native.0 as f64;
    let sy = target.1 as f64 / native.1 as f64;
    let mut out = [[0.0f32; 4]; 4];
    out[0][0] = (k[0][0] * sx) as f32;
    out[0][1] = (k[0][1] * sx) as f32;
    out[0][2] = ((k[0][2] + 0.5) * sx - 0.5) as f32;
    out[1][1] = (k[1][1] * sy) as f32;
    out[1][2] = ((k[1][2] + 0.5) * sy - 0.5) as f32;
    out[2][2] = 1.0;
    out[3][3] = 1.0;
    out
}

/// The content of a synthetic rig's calibration, to be written in KITTI's format.
#[derive(Clone, Debug, PartialEq)]
pub struct RigCalibration {
    /// Image size (width, height) of every camera.
    pub image_size: (usize, usize),
    /// Intrinsics with 0-based pixel centres: fx, fy, cx, cy.
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Position of cameras 0..3 along the rectified x axis, metres (camera 0 at 0).
    pub cam_x: [f64; 4],
    /// Velodyne to camera-0 rotation (row-major) and translation.
    pub velo_r: [[f64; 3]; 3],
    pub velo_t: [f64; 3],
}

fn join_numbers(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

impl RigCalibration {
    /// `P_rect_0i` with KITTI's 1-based pixel convention: `K' [I | −c_i]` where `K'` has
    /// cx + 1, cy + 1 and `c_i` is the camera's position (so `P[0,3] = −fx·cam_x`).
    pub fn p_rect(&self, i: usize) -> [f64; 12] {
        let cx = self.cx + 1.0;
        let cy = self.cy + 1.0;
        [
            self.fx,
            0.0,
            cx,
            -self.fx * self.cam_x[i],
            0.0,
            self.fy,
            cy,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        ]
    }

    /// The text of `calib_cam_to_cam.txt`, with every key KITTI has.
    pub fn cam_to_cam_text(&self) -> String {
        let (w, h) = (self.image_size.0 as f64, self.image_size.1 as f64);
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let mut s = String::new();
        // Writing to a String cannot fail.
        let _ = writeln!(s, "calib_time: 01-Jan-2030 00:00:00");
        let _ = writeln!(s, "corner_dist: {:e}", 9.95e-2);
        for i in 0..4 {
            let k = [
                self.fx,
                0.0,
                self.cx + 1.0,
                0.0,
                self.fy,
                self.cy + 1.0,
                0.0,
                0.0,
                1.0,
            ];
            let _ = writeln!(s, "S_0{i}: {}", join_numbers(&[w, h]));
            let _ = writeln!(s, "K_0{i}: {}", join_numbers(&k));
            let _ = writeln!(s, "D_0{i}: {}", join_numbers(&[0.0; 5]));
            let _ = writeln!(s, "R_0{i}: {}", join_numbers(&identity));
            let _ = writeln!(s, "T_0{i}: {}", join_numbers(&[-self.cam_x[i], 0.0, 0.0]));
            let _ = writeln!(s, "S_rect_0{i}: {}", join_numbers(&[w, h]));
            let _ = writeln!(s, "R_rect_0{i}: {}", join_numbers(&identity));
            let _ = writeln!(s, "P_rect_0{i}: {}", join_numbers(&self.p_rect(i)));
        }
        s
    }

    /// The text of `calib_velo_to_cam.txt`.
    pub fn velo_to_cam_text(&self) -> String {
        let r: Vec<f64> = self.velo_r.iter().flatten().copied().collect();
        let mut s = String::new();
        let _ = writeln!(s, "calib_time: 01-Jan-2030 00:00:00");
        let _ = writeln!(s, "R: {}", join_numbers(&r));
        let _ = writeln!(s, "T: {}", join_numbers(&self.velo_t));
        let _ = writeln!(s, "delta_f: {}", join_numbers(&[0.0, 0.0]));
        let _ = writeln!(s, "delta_c: {}", join_numbers(&[0.0, 0.0]));
        s
    }

    /// The text of `calib_imu_to_velo.txt` (the synthetic IMU sits at the velodyne).
    pub fn imu_to_velo_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "calib_time: 01-Jan-2030 00:00:00");
        let _ = writeln!(
            s,
            "R: {}",
            join_numbers(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        );
        let _ = writeln!(s, "T: {}", join_numbers(&[0.0, 0.0, 0.0]));
        s
    }

    /// The calibration exactly as a loader reads it back from the written files.
    pub fn parsed(&self, date_dir: &Path) -> Result<Calibration, DataError> {
        let cam_path = date_dir.join(CAM_TO_CAM_FILE);
        let velo_path = date_dir.join(VELO_TO_CAM_FILE);
        Calibration::from_files(
            &CalibFile::parse(&self.cam_to_cam_text()),
            &cam_path,
            &CalibFile::parse(&self.velo_to_cam_text()),
            &velo_path,
        )
    }
}
