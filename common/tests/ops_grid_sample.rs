//! Bilinear border sampling: finite-difference gradients of the custom op (both inputs, points
//! near and on the borders), agreement with the composite oracle, and known values.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::{check_gradient, GradCheck};
use mdd_common::ops::{sample_bilinear, sample_bilinear_composite, sample_bilinear_custom};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random_image(
    rng: &mut ChaCha8Rng,
    dims: (usize, usize, usize, usize),
) -> candle_core::Result<Tensor> {
    let n = dims.0 * dims.1 * dims.2 * dims.3;
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu)
}

/// Coordinates spread over `[-1.5, W+0.5] × [-1.5, H+0.5]` (some clamped), kept at least `margin`
/// away from integers and from the borders 0 and n-1, where the function has kinks.
fn random_coords(
    rng: &mut ChaCha8Rng,
    b: usize,
    ho: usize,
    wo: usize,
    h: usize,
    w: usize,
    margin: f64,
) -> candle_core::Result<Tensor> {
    let mut v = Vec::with_capacity(b * ho * wo * 2);
    for _ in 0..b * ho * wo {
        for n in [w, h] {
            let x = loop {
                let x: f64 = rng.gen_range(-1.5..n as f64 + 0.5);
                if (x - x.round()).abs() > margin {
                    break x;
                }
            };
            v.push(x);
        }
    }
    Tensor::from_vec(v, (b, ho, wo, 2), &Device::Cpu)
}

#[test]
fn custom_op_gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let img = random_image(&mut rng, (2, 3, 5, 6))?;
    let pix = random_coords(&mut rng, 2, 4, 5, 5, 6, 0.01)?;
    let report = check_gradient(
        |x| sample_bilinear_custom(&x[0], &x[1]),
        &[img, pix],
        1e-6,
        1e-7,
    )?;
    report.ensure()?;
    assert!(report.inputs.iter().all(|r| r.checked > 0));
    Ok(())
}

#[test]
fn composite_gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let img = random_image(&mut rng, (2, 2, 4, 5))?;
    let pix = random_coords(&mut rng, 2, 3, 3, 4, 5, 0.01)?;
    check_gradient(
        |x| sample_bilinear_composite(&x[0], &x[1]),
        &[img, pix],
        1e-6,
        1e-7,
    )?
    .ensure()?;
    Ok(())
}

/// Points just inside and just outside every border, and corners, with a 1-channel image.
#[test]
fn gradients_near_borders_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (h, w) = (4usize, 5usize);
    let img = random_image(&mut rng, (1, 2, h, w))?;
    let (hm, wm) = ((h - 1) as f64, (w - 1) as f64);
    let d = 1e-3;
    let points: Vec<[f64; 2]> = vec![
        [d, 1.5],
        [-d, 1.5],
        [wm - d, 2.3],
        [wm + d, 2.3],
        [2.2, d],
        [2.2, -d],
        [1.7, hm - d],
        [1.7, hm + d],
        [-3.0, -2.0],
        [wm + 4.0, hm + 0.5],
        [d, hm - d],
        [wm - d, d],
    ];
    let flat: Vec<f64> = points.iter().flatten().copied().collect();
    let pix = Tensor::from_vec(flat, (1, 3, 4, 2), &Device::Cpu)?;
    // eps below the 1e-3 distance to the border, so no difference crosses a kink.
    let report = check_gradient(
        |x| sample_bilinear_custom(&x[0], &x[1]),
        &[img, pix],
        1e-5,
        1e-7,
    )?;
    report.ensure()?;
    // Outside the border the coordinate gradient is exactly zero.
    let coord = &report.inputs[1];
    assert_eq!(coord.checked, 24);
    Ok(())
}

#[test]
fn clamped_coordinates_get_zero_gradient_and_border_values() -> TestResult {
    let img = Tensor::arange(0.0f64, 12.0, &Device::Cpu)?.reshape((1, 1, 3, 4))?;
    // (u, v): left of the image, below it, beyond the far corner.
    let pix = Var::from_tensor(&Tensor::from_vec(
        vec![-2.0, 1.0, 1.5, 7.0, 9.0, 9.0],
        (1, 1, 3, 2),
        &Device::Cpu,
    )?)?;
    let out = sample_bilinear(&img, pix.as_tensor())?;
    // Row 1, column 0 → 4; row 2, column 1.5 → 9.5; pixel (3, 2) → 11.
    assert_eq!(out.flatten_all()?.to_vec1::<f64>()?, vec![4.0, 9.5, 11.0]);
    let grads = out.sum_all()?.backward()?;
    let g = grads.get(pix.as_tensor()).ok_or("no coordinate gradient")?;
    // u = -2 clamped (0), v = 1 inside: d/dv = 8 - 4 = 4 (one-sided at row 1 → 2).
    // u = 1.5 inside: d/du = 1; v = 7 clamped (0).
    // both clamped: 0, 0.
    assert_eq!(
        g.flatten_all()?.to_vec1::<f64>()?,
        vec![0.0, 4.0, 1.0, 0.0, 0.0, 0.0]
    );
    Ok(())
}

/// On the border exactly, the coordinate gradient is the one-sided derivative from inside.
#[test]
fn gradient_exactly_on_the_border_is_the_inner_one_sided_derivative() -> TestResult {
    let img = Tensor::from_vec(
        vec![1.0f64, 2.0, 4.0, 8.0, 16.0],
        (1, 1, 1, 5),
        &Device::Cpu,
    )?;
    for (u, expected) in [(0.0, 1.0), (4.0, 8.0), (2.0, 4.0)] {
        let pix = Var::from_tensor(&Tensor::from_vec(vec![u, 0.0], (1, 1, 1, 2), &Device::Cpu)?)?;
        let custom = sample_bilinear_custom(&img, pix.as_tensor())?;
        let composite = sample_bilinear_composite(&img, pix.as_tensor())?;
        for out in [custom, composite] {
            let g = out.sum_all()?.backward()?;
            let g = g
                .get(pix.as_tensor())
                .ok_or("no gradient")?
                .flatten_all()?
                .to_vec1::<f64>()?;
            // d/du at u: right-hand slope for interior integers and 0, left-hand at W-1;
            // a 1-row image has no v dependence.
            assert_eq!(g, vec![expected, 0.0], "u = {u}");
        }
    }
    Ok(())
}

#[test]
fn identity_grid_returns_the_image() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (b, c, h, w) = (2, 3, 7, 9);
    let img = random_image(&mut rng, (b, c, h, w))?.to_dtype(DType::F32)?;
    let mut v = Vec::new();
    for _ in 0..b {
        for y in 0..h {
            for x in 0..w {
                v.extend([x as f32, y as f32]);
            }
        }
    }
    let pix = Tensor::from_vec(v, (b, h, w, 2), &Device::Cpu)?;
    for out in [
        sample_bilinear(&img, &pix)?,
        sample_bilinear_composite(&img, &pix)?,
    ] {
        let diff = (out - &img)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert_eq!(diff, 0.0);
    }
    Ok(())
}

#[test]
fn half_pixel_shift_averages_neighbours() -> TestResult {
    let img = Tensor::from_vec(vec![0.0f32, 2.0, 4.0, 6.0], (1, 1, 2, 2), &Device::Cpu)?;
    let pix = Tensor::from_vec(
        vec![0.5f32, 0.5, 0.25, 0.0, 1.0, 0.75],
        (1, 1, 3, 2),
        &Device::Cpu,
    )?;
    let out = sample_bilinear(&img, &pix)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    // centre: mean 3; (0.25, 0): 0.5; (1, 0.75): 2 + 0.75·4 = 5.
    assert_eq!(out, vec![3.0, 0.5, 5.0]);
    Ok(())
}

/// Custom op vs composite on random inputs, f32 and f64, in value and in both gradients, with
/// integer and border coordinates included (both implement the same conventions there).
#[test]
fn custom_op_agrees_with_composite() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for dtype in [DType::F64, DType::F32] {
        let (b, c, h, w, ho, wo) = (3, 2, 9, 13, 6, 11);
        let img = random_image(&mut rng, (b, c, h, w))?.to_dtype(dtype)?;
        let mut pix = random_coords(&mut rng, b, ho, wo, h, w, 0.0)?.to_dtype(dtype)?;
        // Make a slice of the coordinates integers and exact borders.
        pix = pix.slice_assign(
            &[0..1, 0..1, 0..4, 0..2],
            &Tensor::from_vec(
                vec![0.0, 0.0, 12.0, 8.0, 3.0, 8.0, 12.0, 4.0],
                (1, 1, 4, 2),
                &Device::Cpu,
            )?
            .to_dtype(dtype)?,
        )?;
        let img_var = Var::from_tensor(&img)?;
        let pix_var = Var::from_tensor(&pix)?;
        let weights = random_image(&mut rng, (b, c, ho, wo))?.to_dtype(dtype)?;
        let mut results = Vec::new();
        let paths: [fn(&Tensor, &Tensor) -> candle_core::Result<Tensor>; 2] =
            [sample_bilinear_custom, sample_bilinear_composite];
        for f in paths {
            let out = f(img_var.as_tensor(), pix_var.as_tensor())?;
            let grads = (&out * &weights)?.sum_all()?.backward()?;
            let gi = grads
                .get(img_var.as_tensor())
                .ok_or("no image gradient")?
                .clone();
            let gp = grads
                .get(pix_var.as_tensor())
                .ok_or("no coordinate gradient")?
                .clone();
            results.push([out, gi, gp]);
        }
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-4 };
        for (name, (a, b)) in ["value", "image grad", "coord grad"]
            .iter()
            .zip(results[0].iter().zip(results[1].iter()))
        {
            let diff = (a - b)?
                .abs()?
                .max_all()?
                .to_dtype(DType::F64)?
                .to_scalar::<f64>()?;
            assert!(
                diff < tol,
                "{dtype:?} {name}: custom vs composite differ by {diff}"
            );
        }
    }
    Ok(())
}

/// When only the coordinates need a gradient (the usual warp: a fixed source image), the image
/// gradient is skipped and the coordinate gradient is unchanged.
#[test]
fn constant_image_gets_no_gradient() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let img = random_image(&mut rng, (1, 3, 6, 7))?;
    let pix = Var::from_tensor(&random_coords(&mut rng, 1, 4, 4, 6, 7, 0.01)?)?;
    let out = sample_bilinear(&img, pix.as_tensor())?;
    let grads = out.sum_all()?.backward()?;
    assert!(grads.get(&img).is_none());
    assert!(grads.get(pix.as_tensor()).is_some());
    Ok(())
}

#[test]
fn output_grid_of_another_size_and_single_pixel_axes() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // A 1-row image and a 1-column one: the missing axis has no effect and no gradient.
    for (h, w) in [(1usize, 6usize), (5, 1)] {
        let img = random_image(&mut rng, (2, 2, h, w))?;
        let pix = random_coords(&mut rng, 2, 3, 2, h, w, 0.01)?;
        GradCheck::new(1e-6, 1e-7)
            .run(
                |x| sample_bilinear_custom(&x[0], &x[1]),
                &[img.clone(), pix.clone()],
            )?
            .ensure()?;
        let a = sample_bilinear_custom(&img, &pix)?;
        let b = sample_bilinear_composite(&img, &pix)?;
        assert_eq!(a.dims(), &[2, 2, 3, 2]);
        let diff = (a - b)?.abs()?.max_all()?.to_scalar::<f64>()?;
        assert!(diff < 1e-12, "{h}x{w}: {diff}");
    }
    Ok(())
}

#[test]
fn bad_shapes_are_rejected_with_a_message() -> TestResult {
    let img = Tensor::zeros((2, 3, 4, 5), DType::F32, &Device::Cpu)?;
    let wrong_batch = Tensor::zeros((1, 4, 5, 2), DType::F32, &Device::Cpu)?;
    let err = sample_bilinear(&img, &wrong_batch)
        .err()
        .ok_or("accepted a wrong batch")?;
    assert!(err.to_string().contains("pixel coordinates"), "{err}");
    let wrong_dtype = Tensor::zeros((2, 4, 5, 2), DType::F64, &Device::Cpu)?;
    let err = sample_bilinear(&img, &wrong_dtype)
        .err()
        .ok_or("accepted mixed dtypes")?;
    assert!(err.to_string().contains("F64"), "{err}");
    let three_d = Tensor::zeros((3, 4, 5), DType::F32, &Device::Cpu)?;
    assert!(sample_bilinear(&three_d, &wrong_dtype).is_err());
    Ok(())
}

#[test]
fn nan_coordinates_give_nan_samples_without_panicking() -> TestResult {
    let img = Tensor::ones((1, 1, 3, 3), DType::F32, &Device::Cpu)?;
    let pix = Tensor::from_vec(vec![f32::NAN, 1.0], (1, 1, 1, 2), &Device::Cpu)?;
    let out = sample_bilinear(&img, &pix)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    assert!(out[0].is_nan());
    Ok(())
}
