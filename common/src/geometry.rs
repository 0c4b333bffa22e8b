//! Camera geometry of the photometric loss: disparity to depth, intrinsics, back-projection, projection,
//! the axis-angle map and the rig's stereo transform. Matches Monodepth2's `layers.py`,
//! with coordinates in pixels (u = column, v = row) so that the sampler samples at the projected pixel.

use candle_core::{DType, Device, Result, Tensor, D};

/// ε inside the norm of the axis-angle vector: √(Σv² + ε) keeps the gradient finite at zero rotation.
pub const AXIS_ANGLE_EPS: f64 = 1e-10;

/// Monodepth2's disp_to_depth: scaled = 1/max + (1/min − 1/max)·disp, depth = 1/scaled.
pub fn disp_to_depth(disp: &Tensor, min_depth: f64, max_depth: f64) -> Result<(Tensor, Tensor)> {
    let min_disp = 1.0 / max_depth;
    let max_disp = 1.0 / min_depth;
    let scaled = ((disp * (max_disp - min_disp))? + min_disp)?;
    let depth = scaled.recip()?;
    Ok((scaled, depth))
}

/// The same on plain values (evaluation, prediction).
pub fn disp_to_depth_value(disp: f32, min_depth: f64, max_depth: f64) -> f32 {
    let min_disp = 1.0 / max_depth;
    let max_disp = 1.0 / min_depth;
    (1.0 / (min_disp + (max_disp - min_disp) * disp as f64)) as f32
}

/// Inverse of a 4×4 intrinsics matrix [[fx,0,cx,0],[0,fy,cy,0],[0,0,1,0],[0,0,0,1]] (closed form).
pub fn invert_intrinsics(k: &[[f32; 4]; 4]) -> [[f32; 4]; 4] {
    let (fx, fy, cx, cy) = (k[0][0], k[1][1], k[0][2], k[1][2]);
    [
        [1.0 / fx, 0.0, -cx / fx, 0.0],
        [0.0, 1.0 / fy, -cy / fy, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// Intrinsics scaled from one image size to another (Monodepth2 scales the normalised K by the size).
pub fn scale_intrinsics(k: &[[f32; 4]; 4], sx: f32, sy: f32) -> [[f32; 4]; 4] {
    let mut out = *k;
    for v in &mut out[0] {
        *v *= sx;
    }
    for v in &mut out[1] {
        *v *= sy;
    }
    out
}

/// A batch of 4×4 matrices as a [B, 4, 4] tensor.
pub fn mats_to_tensor(mats: &[[[f32; 4]; 4]], dtype: DType, device: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = mats
        .iter()
        .flat_map(|m| m.iter().flat_map(|r| r.iter().copied()))
        .collect();
    Tensor::from_vec(flat, (mats.len(), 4, 4), device)?.to_dtype(dtype)
}

/// The rig's transform from the target camera to the other one: T[0,3] = side_sign·flip_sign·baseline with
/// side_sign = −1 for the left camera and flip_sign = −1 for a flipped sample (Monodepth2's stereo_T, with the
/// real baseline in metres).
pub fn stereo_transform(baseline: f32, is_left: bool, flipped: bool) -> [[f32; 4]; 4] {
    let side = if is_left { -1.0 } else { 1.0 };
    let flip = if flipped { -1.0 } else { 1.0 };
    let mut t = identity4();
    t[0][3] = side * flip * baseline;
    t
}

pub fn identity4() -> [[f32; 4]; 4] {
    let mut t = [[0.0; 4]; 4];
    for (i, row) in t.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    t
}

/// Rodrigues' formula on a batch of axis-angle vectors [B, 3] → [B, 4, 4] (Monodepth2's rot_from_axisangle,
/// with angle = √(Σv² + ε)).
pub fn rot_from_axisangle(vec: &Tensor) -> Result<Tensor> {
    let b = vec.dim(0)?;
    let angle = (vec.sqr()?.sum_keepdim(1)? + AXIS_ANGLE_EPS)?.sqrt()?; // [B,1]
    let axis = vec.broadcast_div(&(&angle + 1e-7)?)?;
    let ca = angle.cos()?;
    let sa = angle.sin()?;
    let c = (1.0 - &ca)?;
    let x = axis.narrow(1, 0, 1)?;
    let y = axis.narrow(1, 1, 1)?;
    let z = axis.narrow(1, 2, 1)?;
    let xs = (&x * &sa)?;
    let ys = (&y * &sa)?;
    let zs = (&z * &sa)?;
    let xc = (&x * &c)?;
    let yc = (&y * &c)?;
    let zc = (&z * &c)?;
    let xyc = (&x * &yc)?;
    let yzc = (&y * &zc)?;
    let zxc = (&z * &xc)?;
    let zero = Tensor::zeros((b, 1), vec.dtype(), vec.device())?;
    let one = Tensor::ones((b, 1), vec.dtype(), vec.device())?;
    let r00 = ((&x * &xc)? + &ca)?;
    let r01 = (&xyc - &zs)?;
    let r02 = (&zxc + &ys)?;
    let r10 = (&xyc + &zs)?;
    let r11 = ((&y * &yc)? + &ca)?;
    let r12 = (&yzc - &xs)?;
    let r20 = (&zxc - &ys)?;
    let r21 = (&yzc + &xs)?;
    let r22 = ((&z * &zc)? + &ca)?;
    let entries = [
        &r00, &r01, &r02, &zero, &r10, &r11, &r12, &zero, &r20, &r21, &r22, &zero, &zero, &zero,
        &zero, &one,
    ];
    Tensor::cat(&entries, 1)?.reshape((b, 4, 4))
}

/// Identity 4×4 with the translation [B, 3] in the last column.
pub fn translation_matrix(t: &Tensor) -> Result<Tensor> {
    let b = t.dim(0)?;
    let eye = Tensor::eye(4, t.dtype(), t.device())?
        .unsqueeze(0)?
        .broadcast_as((b, 4, 4))?;
    // Place t in rows 0..3 of column 3 by padding: [B,3] → [B,3,1] → [B,4,4] with zeros elsewhere.
    let col = t
        .unsqueeze(2)?
        .pad_with_zeros(1, 0, 1)?
        .pad_with_zeros(2, 3, 0)?;
    eye + col
}

/// Monodepth2's transformation_from_parameters: M = T·R, or with `invert` M = Rᵀ·T(−t).
pub fn transformation_from_parameters(
    axisangle: &Tensor,
    translation: &Tensor,
    invert: bool,
) -> Result<Tensor> {
    let r = rot_from_axisangle(axisangle)?;
    if invert {
        let rt = r.transpose(1, 2)?.contiguous()?;
        let t = translation_matrix(&translation.neg()?)?;
        rt.matmul(&t)
    } else {
        let t = translation_matrix(translation)?;
        t.matmul(&r)
    }
}

/// The homogeneous pixel grid [3, H·W]: rows u (column index), v (row index), 1; row-major over the image.
pub fn pixel_grid(h: usize, w: usize, dtype: DType, device: &Device) -> Result<Tensor> {
    let mut data = Vec::with_capacity(3 * h * w);
    data.extend((0..h * w).map(|i| (i % w) as f32));
    data.extend((0..h * w).map(|i| (i / w) as f32));
    data.extend(std::iter::repeat_n(1.0f32, h * w));
    Tensor::from_vec(data, (3, h * w), device)?.to_dtype(dtype)
}

/// Back-project a depth map [B, 1, H, W] with K⁻¹ [B, 4, 4] to homogeneous camera points [B, 4, H·W].
pub fn backproject(depth: &Tensor, inv_k: &Tensor, grid: &Tensor) -> Result<Tensor> {
    let (b, _, h, w) = depth.dims4()?;
    let rays = inv_k
        .narrow(1, 0, 3)?
        .narrow(2, 0, 3)?
        .contiguous()?
        .broadcast_matmul(grid)?; // [B,3,HW]
    let cam = rays.broadcast_mul(&depth.reshape((b, 1, h * w))?)?;
    let ones = Tensor::ones((b, 1, h * w), depth.dtype(), depth.device())?;
    Tensor::cat(&[&cam, &ones], 1)
}

/// Project camera points [B, 4, N] through T then K, to pixel coordinates [B, H, W, 2] (u, v).
pub fn project(points: &Tensor, k: &Tensor, t: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let b = points.dim(0)?;
    let p = k.matmul(t)?.narrow(1, 0, 3)?.contiguous()?; // [B,3,4]
    let cam = p.matmul(points)?; // [B,3,N]
    let z = (cam.narrow(1, 2, 1)? + 1e-7)?;
    let pix = cam.narrow(1, 0, 2)?.broadcast_div(&z)?; // [B,2,N]
    pix.reshape((b, 2, h, w))?
        .permute((0, 2, 3, 1))?
        .contiguous()
}

/// Mean over H and W of a [B, 1, H, W] tensor, kept as [B, 1, 1, 1].
pub fn spatial_mean(x: &Tensor) -> Result<Tensor> {
    x.mean_keepdim(D::Minus1)?.mean_keepdim(D::Minus2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;

    fn t(v: Vec<f64>, s: (usize, usize)) -> Tensor {
        Tensor::from_vec(v, s, &Device::Cpu).unwrap()
    }

    #[test]
    fn zero_rotation_is_identity_and_has_finite_gradient() {
        let aa = Tensor::zeros((2, 3), DType::F64, &Device::Cpu).unwrap();
        let r: Vec<Vec<Vec<f64>>> = rot_from_axisangle(&aa).unwrap().to_vec3().unwrap();
        for m in &r {
            for (i, row) in m.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-9);
                }
            }
        }
        let var = candle_core::Var::from_tensor(&aa).unwrap();
        let loss = rot_from_axisangle(var.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap();
        let g = loss.backward().unwrap();
        let gv: Vec<Vec<f64>> = g.get(var.as_tensor()).unwrap().to_vec2().unwrap();
        assert!(gv.iter().flatten().all(|v| v.is_finite()));
    }

    #[test]
    fn rotation_about_z_by_90_degrees() {
        let aa = t(vec![0.0, 0.0, std::f64::consts::FRAC_PI_2], (1, 3));
        let r: Vec<Vec<Vec<f64>>> = rot_from_axisangle(&aa).unwrap().to_vec3().unwrap();
        // Rz(90°) = [[0,-1,0],[1,0,0],[0,0,1]]
        let want = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (r[0][i][j] - want[i][j]).abs() < 1e-6,
                    "{i}{j}: {}",
                    r[0][i][j]
                );
            }
        }
    }

    #[test]
    fn axis_angle_gradient_matches_finite_differences() {
        let aa = t(vec![0.1, -0.2, 0.05, 0.3, 0.02, -0.1], (2, 3));
        let tr = t(vec![0.3, 0.1, -0.5, 1.0, 0.0, 0.2], (2, 3));
        for invert in [false, true] {
            let rep = check_gradient(
                |xs| transformation_from_parameters(&xs[0], &xs[1], invert),
                &[aa.clone(), tr.clone()],
                1e-6,
                1e-5,
            )
            .unwrap();
            assert!(rep.passed(), "invert={invert}: {rep}");
        }
        // At zero rotation the map is nonlinear on the scale of √ε = 1e-5, so the difference step must be
        // far smaller than that.
        let zero = t(vec![0.0; 3], (1, 3));
        let tr0 = t(vec![0.3, 0.1, -0.5], (1, 3));
        let rep = check_gradient(
            |xs| transformation_from_parameters(&xs[0], &tr0, false),
            &[zero],
            1e-10,
            1e-4,
        )
        .unwrap();
        assert!(rep.passed(), "zero rotation: {rep}");
    }

    #[test]
    fn inverted_transform_undoes_the_forward_one() {
        let aa = t(vec![0.1, -0.2, 0.05], (1, 3));
        let tr = t(vec![0.3, 0.1, -0.5], (1, 3));
        let m = transformation_from_parameters(&aa, &tr, false).unwrap();
        let mi = transformation_from_parameters(&aa, &tr, true).unwrap();
        let p: Vec<Vec<Vec<f64>>> = m.matmul(&mi).unwrap().to_vec3().unwrap();
        for (i, row) in p[0].iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                // √(Σv² + ε) and the 1e-7 of Monodepth2 leave R orthogonal to about 1e-6.
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn backproject_then_project_with_identity_returns_the_grid() {
        let dev = Device::Cpu;
        let (h, w) = (4, 6);
        let k = [
            [5.0, 0.0, 3.0, 0.0],
            [0.0, 4.0, 2.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let kt = mats_to_tensor(&[k], DType::F32, &dev).unwrap();
        let ki = mats_to_tensor(&[invert_intrinsics(&k)], DType::F32, &dev).unwrap();
        let eye = mats_to_tensor(&[identity4()], DType::F32, &dev).unwrap();
        let grid = pixel_grid(h, w, DType::F32, &dev).unwrap();
        let depth = Tensor::full(7.5f32, (1, 1, h, w), &dev).unwrap();
        let pts = backproject(&depth, &ki, &grid).unwrap();
        let pix: Vec<Vec<Vec<f32>>> = project(&pts, &kt, &eye, h, w)
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec3()
            .unwrap();
        for (r, row) in pix.iter().enumerate() {
            for (c, p) in row.iter().enumerate() {
                assert!((p[0] - c as f32).abs() < 1e-4);
                assert!((p[1] - r as f32).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn stereo_sign_follows_side_and_flip() {
        assert_eq!(stereo_transform(0.54, true, false)[0][3], -0.54);
        assert_eq!(stereo_transform(0.54, false, false)[0][3], 0.54);
        assert_eq!(stereo_transform(0.54, true, true)[0][3], 0.54);
    }

    #[test]
    fn disp_to_depth_range() {
        let d = Tensor::new(&[0.0f32, 1.0], &Device::Cpu).unwrap();
        let (_, depth) = disp_to_depth(&d, 0.1, 100.0).unwrap();
        let v: Vec<f32> = depth.to_vec1().unwrap();
        assert!((v[0] - 100.0).abs() < 1e-3 && (v[1] - 0.1).abs() < 1e-6);
        assert!((disp_to_depth_value(1.0, 0.1, 100.0) - 0.1).abs() < 1e-6);
    }
}
