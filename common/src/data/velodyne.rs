//! Velodyne scans: the `.bin` format and their projection into a camera as sparse depth.
//!
//! A `.bin` file is a flat little-endian `float32` array of rows `(x, y, z, reflectance)`, x
//! forward, y left, z up, in metres.
//!
//! [`project_to_depth`] reproduces Monodepth2's `generate_depth_map` (kitti_utils.py) exactly at
//! the native size `S_rect_02`: keep points with velodyne `x ≥ 0`; project with
//! `P_velo2im = P_rect_0cam · R_rect_00 · velo2cam` in f64; divide by the third coordinate;
//! `u = round(u) − 1`, `v = round(v) − 1` with round-half-to-even; keep `0 ≤ u < W`,
//! `0 ≤ v < H`; write the depth of each point in order (the last one wins); then for each group
//! of points sharing Monodepth2's `sub2ind = v·(W − 1) + u − 1` (true duplicates, plus the
//! spurious pairs at a row wrap) write the group's minimum depth at the pixel of its first
//! point; finally set negative depths to 0.
//!
//! At another target size the projected coordinates are first mapped to that size with the
//! same pixel-area alignment the image resize uses (`x' = (x − 0.5)·s + 0.5` in KITTI's 1-based
//! coordinates) and then rounded the same way, so every point lands on one pixel of the target
//! grid. This is how one scan covers a larger fraction of a smaller image.

use std::collections::HashMap;
use std::path::Path;

use super::bounded_read::{read_bounded, MAX_VELODYNE_BYTES};
use super::calib::Calibration;
use super::error::DataError;
use super::image::DepthMap;

/// One velodyne return: x, y, z (metres, x forward, y left, z up) and reflectance.
pub type VeloPoint = [f32; 4];

/// Decodes `.bin` bytes; `path` names the file in errors.
pub fn parse_bin(bytes: &[u8], path: &Path) -> Result<Vec<VeloPoint>, DataError> {
    if !bytes.len().is_multiple_of(16) {
        return Err(DataError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "a velodyne scan must hold 16-byte (x, y, z, reflectance) float32 rows, but has {} bytes",
                bytes.len()
            ),
        });
    }
    let mut out = Vec::with_capacity(bytes.len() / 16);
    for row in bytes.chunks_exact(16) {
        let f = |i: usize| f32::from_le_bytes([row[i], row[i + 1], row[i + 2], row[i + 3]]);
        out.push([f(0), f(4), f(8), f(12)]);
    }
    Ok(out)
}

/// Reads a velodyne `.bin` scan (at most [`MAX_VELODYNE_BYTES`]).
pub fn read_bin(path: &Path) -> Result<Vec<VeloPoint>, DataError> {
    let bytes = read_bounded(path, MAX_VELODYNE_BYTES, "a split line (velodyne)")?;
    parse_bin(&bytes, path)
}

/// Encodes points as `.bin` bytes.
pub fn bin_bytes(points: &[VeloPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes points as a velodyne `.bin` file.
pub fn write_bin(path: &Path, points: &[VeloPoint]) -> Result<(), DataError> {
    std::fs::write(path, bin_bytes(points)).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Projects a scan into colour camera `cam` (2 or 3) as a `target` (width, height) depth map,
/// with Monodepth2's semantics (see the module docs). `vel_depth` stores the velodyne x instead
/// of the camera depth, as Monodepth2's `export_gt_depth.py` does for the eigen split.
pub fn project_to_depth(
    points: &[VeloPoint],
    calib: &Calibration,
    cam: usize,
    target: (usize, usize),
    vel_depth: bool,
) -> DepthMap {
    let (w, h) = target;
    let native = calib.image_size;
    let rescale = native != target;
    let sx = w as f64 / native.0 as f64;
    let sy = h as f64 / native.1 as f64;
    let p = calib.velo_to_image(cam);

    // (column, row, depth) of the points that land in the image, in file order.
    let mut hits: Vec<(usize, usize, f64)> = Vec::new();
    for pt in points {
        if pt[0].is_nan() || pt[0] < 0.0 {
            continue;
        }
        let x = [pt[0] as f64, pt[1] as f64, pt[2] as f64, 1.0];
        let proj = |r: usize| p[r][0] * x[0] + p[r][1] * x[1] + p[r][2] * x[2] + p[r][3] * x[3];
        let z = proj(2);
        let mut u = proj(0) / z;
        let mut v = proj(1) / z;
        if rescale {
            u = (u - 0.5) * sx + 0.5;
            v = (v - 0.5) * sy + 0.5;
        }
        let u = u.round_ties_even() - 1.0;
        let v = v.round_ties_even() - 1.0;
        if !(u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64) {
            continue;
        }
        let depth = if vel_depth { x[0] } else { z };
        hits.push((u as usize, v as usize, depth));
    }

    let mut depth = vec![0.0f64; w * h];
    for &(u, v, d) in &hits {
        depth[v * w + u] = d;
    }
    // Monodepth2's duplicate handling, keyed by its sub2ind formula.
    let mut groups: HashMap<i64, (usize, usize, f64)> = HashMap::new();
    let mut counts: HashMap<i64, usize> = HashMap::new();
    for &(u, v, d) in &hits {
        let key = v as i64 * (w as i64 - 1) + u as i64 - 1;
        *counts.entry(key).or_insert(0) += 1;
        groups
            .entry(key)
            .and_modify(|g| g.2 = g.2.min(d))
            .or_insert((u, v, d));
    }
    for (key, (u, v, min_d)) in groups {
        if counts[&key] > 1 {
            depth[v * w + u] = min_d;
        }
    }
    DepthMap {
        h,
        w,
        data: depth
            .into_iter()
            .map(|d| if d < 0.0 { 0.0 } else { d as f32 })
            .collect(),
    }
}
