//! Reflection padding, the 3×3 box filter, bilinear resize, nearest ×2 upsampling and the
//! 3×3/s2 max-pool: known values worked out by hand, direct-loop references, and
//! finite-difference gradients.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::ops::{
    box_filter3x3, max_pool3x3_s2, max_pool3x3_s2_composite, reflect_mean3x3, reflect_pad2d,
    resize_bilinear, upsample_nearest2x,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random(rng: &mut ChaCha8Rng, dims: &[usize]) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu)
}

fn assert_close(got: &Tensor, expected: &[f64], tol: f64) -> TestResult {
    let got = got.flatten_all()?.to_vec1::<f64>()?;
    assert_eq!(
        got.len(),
        expected.len(),
        "got {got:?}, expected {expected:?}"
    );
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        assert!(
            (g - e).abs() <= tol,
            "element {i}: got {g}, expected {e} (all: {got:?})"
        );
    }
    Ok(())
}

// ---------------------------------------------------------------- reflection padding

#[test]
fn reflect_pad_by_one_hand_example() -> TestResult {
    let x = Tensor::from_vec(
        vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        (1, 1, 2, 3),
        &Device::Cpu,
    )?;
    let y = reflect_pad2d(&x, 1)?;
    assert_eq!(y.dims(), &[1, 1, 4, 5]);
    #[rustfmt::skip]
    let expected = [
        5.0, 4.0, 5.0, 6.0, 5.0,
        2.0, 1.0, 2.0, 3.0, 2.0,
        5.0, 4.0, 5.0, 6.0, 5.0,
        2.0, 1.0, 2.0, 3.0, 2.0,
    ];
    assert_close(&y, &expected, 0.0)
}

#[test]
fn reflect_pad_by_two_hand_example() -> TestResult {
    // One row [1 2 3 4] of a 3-row image: reflected by 2 it is [3 2 1 2 3 4 3 2].
    let x = Tensor::from_vec(
        vec![
            1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0,
        ],
        (3, 4),
        &Device::Cpu,
    )?;
    let y = reflect_pad2d(&x, 2)?;
    assert_eq!(y.dims(), &[7, 8]);
    // Rows of the padded image are rows 2, 1, 0, 1, 2, 1, 0 of the width-padded one.
    let rows = [
        [11.0, 10.0, 9.0, 10.0, 11.0, 12.0, 11.0, 10.0],
        [7.0, 6.0, 5.0, 6.0, 7.0, 8.0, 7.0, 6.0],
        [3.0, 2.0, 1.0, 2.0, 3.0, 4.0, 3.0, 2.0],
    ];
    let order = [0, 1, 2, 1, 0, 1, 2];
    let expected: Vec<f64> = order.iter().flat_map(|&r| rows[r]).collect();
    assert_close(&y, &expected, 0.0)
}

#[test]
fn reflect_pad_gradient() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let x = random(&mut rng, &[2, 2, 4, 5])?;
    check_gradient(|t| reflect_pad2d(&t[0], 2), &[x], 1e-6, 1e-8)?.ensure()?;
    Ok(())
}

#[test]
fn reflect_pad_rejects_too_large_padding() -> TestResult {
    let x = Tensor::zeros((1, 1, 2, 5), candle_core::DType::F32, &Device::Cpu)?;
    let err = reflect_pad2d(&x, 2)
        .err()
        .ok_or("accepted pad 2 on 2 rows")?;
    assert!(err.to_string().contains("padding 2"), "{err}");
    Ok(())
}

// ---------------------------------------------------------------- 3x3 box filter

#[test]
fn box_filter_hand_example() -> TestResult {
    // arange(12) as 3x4: the windows over columns 0..3 and 1..4 have means 5 and 6.
    let x = Tensor::arange(0.0f64, 12.0, &Device::Cpu)?.reshape((1, 1, 3, 4))?;
    let y = box_filter3x3(&x)?;
    assert_eq!(y.dims(), &[1, 1, 1, 2]);
    assert_close(&y, &[5.0, 6.0], 1e-12)
}

#[test]
fn box_filter_matches_direct_loop_and_gradient() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (h, w) = (5, 7);
    let x = random(&mut rng, &[2, 3, h, w])?;
    let data = x.flatten_all()?.to_vec1::<f64>()?;
    let mut expected = Vec::new();
    for plane in 0..6 {
        for i in 0..h - 2 {
            for j in 0..w - 2 {
                let mut s = 0.0;
                for di in 0..3 {
                    for dj in 0..3 {
                        s += data[plane * h * w + (i + di) * w + j + dj];
                    }
                }
                expected.push(s / 9.0);
            }
        }
    }
    assert_close(&box_filter3x3(&x)?, &expected, 1e-12)?;
    check_gradient(|t| box_filter3x3(&t[0]), &[x], 1e-6, 1e-8)?.ensure()?;
    Ok(())
}

// ---------------------------------------------------------------- bilinear resize

/// PyTorch `F.interpolate([[1, 2], [3, 4]], size=(4, 4), mode="bilinear", align_corners=False)`:
/// output i reads source (i + 0.5)/2 − 0.5 = −0.25 (clamped to 0), 0.25, 0.75, 1.25 (clamped
/// to the last sample), i.e. weights on the second sample 0, 0.25, 0.75, 1 on both axes.
#[test]
fn resize_2x2_to_4x4_matches_pytorch() -> TestResult {
    let x = Tensor::from_vec(vec![1.0, 2.0, 3.0, 4.0], (1, 1, 2, 2), &Device::Cpu)?;
    let y = resize_bilinear(&x, 4, 4)?;
    #[rustfmt::skip]
    let expected = [
        1.0, 1.25, 1.75, 2.0,
        1.5, 1.75, 2.25, 2.5,
        2.5, 2.75, 3.25, 3.5,
        3.0, 3.25, 3.75, 4.0,
    ];
    assert_close(&y, &expected, 1e-12)
}

/// 4 → 3: sources (i + 0.5)·4/3 − 0.5 = 1/6, 3/2, 17/6, so on [1, 2, 4, 8]:
/// 5/6·1 + 1/6·2 = 7/6, (2 + 4)/2 = 3, 1/6·4 + 5/6·8 = 22/3. Same along the height.
#[test]
fn resize_4_to_3_matches_pytorch() -> TestResult {
    let expected = [7.0 / 6.0, 3.0, 22.0 / 3.0];
    let row = Tensor::from_vec(vec![1.0, 2.0, 4.0, 8.0], (1, 1, 1, 4), &Device::Cpu)?;
    assert_close(&resize_bilinear(&row, 1, 3)?, &expected, 1e-12)?;
    let column = row.reshape((1, 1, 4, 1))?;
    assert_close(&resize_bilinear(&column, 3, 1)?, &expected, 1e-12)
}

#[test]
fn resize_to_same_size_is_identity_and_constant_is_kept() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let x = random(&mut rng, &[2, 3, 4, 5])?;
    let same = resize_bilinear(&x, 4, 5)?;
    assert_eq!((same - &x)?.abs()?.max_all()?.to_scalar::<f64>()?, 0.0);
    let ones = Tensor::ones((1, 2, 3, 5), candle_core::DType::F32, &Device::Cpu)?;
    let up = resize_bilinear(&ones, 12, 20)?;
    assert_eq!(up.dims(), &[1, 2, 12, 20]);
    let dev = (up - 1.0)?.abs()?.max_all()?.to_scalar::<f32>()?;
    assert!(dev < 1e-6, "{dev}");
    Ok(())
}

#[test]
fn resize_gradient_up_and_down() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let x = random(&mut rng, &[2, 2, 3, 5])?;
    check_gradient(
        |t| resize_bilinear(&t[0], 7, 4),
        std::slice::from_ref(&x),
        1e-6,
        1e-8,
    )?
    .ensure()?;
    check_gradient(|t| resize_bilinear(&t[0], 2, 11), &[x], 1e-6, 1e-8)?.ensure()?;
    Ok(())
}

// ---------------------------------------------------------------- nearest x2

#[test]
fn upsample_nearest2x_values_and_gradient() -> TestResult {
    let x = Tensor::from_vec(vec![1.0, 2.0, 3.0, 4.0], (1, 1, 2, 2), &Device::Cpu)?;
    #[rustfmt::skip]
    let expected = [
        1.0, 1.0, 2.0, 2.0,
        1.0, 1.0, 2.0, 2.0,
        3.0, 3.0, 4.0, 4.0,
        3.0, 3.0, 4.0, 4.0,
    ];
    assert_close(&upsample_nearest2x(&x)?, &expected, 0.0)?;
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let x = random(&mut rng, &[2, 2, 3, 4])?;
    check_gradient(|t| upsample_nearest2x(&t[0]), &[x], 1e-6, 1e-8)?.ensure()?;
    Ok(())
}

// ---------------------------------------------------------------- 3x3/s2 max-pool

/// Direct loop: value and (first) argmax of each padded 3×3 window.
fn max_pool_reference(data: &[f64], planes: usize, h: usize, w: usize) -> (Vec<f64>, Vec<usize>) {
    let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
    let (mut values, mut argmax) = (Vec::new(), Vec::new());
    for p in 0..planes {
        for i in 0..ho {
            for j in 0..wo {
                let mut best = (f64::NEG_INFINITY, usize::MAX);
                for r in (2 * i).saturating_sub(1)..(2 * i + 2).min(h) {
                    for c in (2 * j).saturating_sub(1)..(2 * j + 2).min(w) {
                        let k = p * h * w + r * w + c;
                        if data[k] > best.0 {
                            best = (data[k], k);
                        }
                    }
                }
                values.push(best.0);
                argmax.push(best.1);
            }
        }
    }
    (values, argmax)
}

type Op = fn(&Tensor) -> candle_core::Result<Tensor>;

const MAX_POOLS: [(&str, Op); 2] = [
    ("custom op", max_pool3x3_s2),
    ("composite", max_pool3x3_s2_composite),
];

#[test]
fn max_pool_matches_direct_loop_in_value_and_gradient() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    for (name, pool) in MAX_POOLS {
        for (b, c, h, w) in [
            (2, 3, 6, 8),
            (1, 2, 5, 7),
            (1, 1, 1, 1),
            (1, 1, 2, 3),
            (1, 1, 9, 4),
        ] {
            let x = Var::from_tensor(&random(&mut rng, &[b, c, h, w])?)?;
            let y = pool(x.as_tensor())?;
            let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
            assert_eq!(y.dims(), &[b, c, ho, wo], "{name}");
            let data = x.as_tensor().flatten_all()?.to_vec1::<f64>()?;
            let (values, argmax) = max_pool_reference(&data, b * c, h, w);
            assert_close(&y, &values, 0.0)?;

            let weights = random(&mut rng, &[b, c, ho, wo])?;
            let grads = (&y * &weights)?.sum_all()?.backward()?;
            let g = grads.get(x.as_tensor()).ok_or("no gradient")?;
            let mut expected = vec![0.0; data.len()];
            for (k, wk) in argmax.iter().zip(weights.flatten_all()?.to_vec1::<f64>()?) {
                expected[*k] += wk;
            }
            assert_close(g, &expected, 1e-12)?;
        }
    }
    Ok(())
}

#[test]
fn max_pool_gradient_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let x = random(&mut rng, &[1, 2, 5, 6])?;
    for (_, pool) in MAX_POOLS {
        check_gradient(|t| pool(&t[0]), std::slice::from_ref(&x), 1e-7, 1e-6)?.ensure()?;
    }
    Ok(())
}

#[test]
fn max_pool_f32_and_negative_input_never_pick_padding() -> TestResult {
    let x = (Tensor::ones((1, 1, 4, 5), DType::F32, &Device::Cpu)? * -5.0)?;
    for (name, pool) in MAX_POOLS {
        let y = pool(&x)?;
        assert_eq!(y.flatten_all()?.to_vec1::<f32>()?, vec![-5.0; 6], "{name}");
    }
    Ok(())
}

/// On ties the custom op gives the whole gradient to the first maximum (PyTorch's rule).
#[test]
fn max_pool_tie_gradient_goes_to_first_maximum() -> TestResult {
    let x = Var::from_tensor(&Tensor::zeros((1, 1, 2, 2), DType::F64, &Device::Cpu)?)?;
    let grads = max_pool3x3_s2(x.as_tensor())?.sum_all()?.backward()?;
    let g = grads.get(x.as_tensor()).ok_or("no gradient")?;
    assert_close(g, &[1.0, 0.0, 0.0, 0.0], 0.0)
}

#[test]
fn max_pool_propagates_nan() -> TestResult {
    let x = Tensor::from_vec(vec![1.0f32, f32::NAN, 3.0, 4.0], (1, 1, 2, 2), &Device::Cpu)?;
    let y = max_pool3x3_s2(&x)?.flatten_all()?.to_vec1::<f32>()?;
    assert!(y[0].is_nan());
    Ok(())
}

// ---------------------------------------------------------------- SSIM's reflect-padded mean

/// `[[1, 2], [3, 4]]` reflected by 1 is `[[4 3 4 3], [2 1 2 1], [4 3 4 3], [2 1 2 1]]`, whose 3×3
/// window means are 27/9, 24/9, 21/9 and 18/9.
#[test]
fn reflect_mean_hand_example() -> TestResult {
    let x = Tensor::from_vec(vec![1.0, 2.0, 3.0, 4.0], (1, 1, 2, 2), &Device::Cpu)?;
    let expected = [3.0, 8.0 / 3.0, 7.0 / 3.0, 2.0];
    assert_close(&reflect_mean3x3(&x)?, &expected, 1e-12)?;
    assert_close(&box_filter3x3(&reflect_pad2d(&x, 1)?)?, &expected, 1e-12)
}

#[test]
fn reflect_mean_agrees_with_pad_then_box_filter() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for dims in [
        vec![2, 3, 5, 7],
        vec![1, 1, 2, 2],
        vec![3, 4, 3],
        vec![1, 2, 2, 9, 2],
    ] {
        for dtype in [DType::F64, DType::F32] {
            let x = Var::from_tensor(&random(&mut rng, &dims)?.to_dtype(dtype)?)?;
            let weights = random(&mut rng, &dims)?.to_dtype(dtype)?;
            let fused = reflect_mean3x3(x.as_tensor())?;
            let composite = box_filter3x3(&reflect_pad2d(x.as_tensor(), 1)?)?;
            let tol = if dtype == DType::F64 { 1e-14 } else { 1e-6 };
            let dv = (&fused - &composite)?
                .abs()?
                .max_all()?
                .to_dtype(DType::F64)?;
            assert!(dv.to_scalar::<f64>()? < tol, "{dims:?} {dtype:?} value");
            let ga = (&fused * &weights)?.sum_all()?.backward()?;
            let gb = (&composite * &weights)?.sum_all()?.backward()?;
            let ga = ga.get(x.as_tensor()).ok_or("no gradient")?;
            let gb = gb.get(x.as_tensor()).ok_or("no gradient")?;
            let dg = (ga - gb)?.abs()?.max_all()?.to_dtype(DType::F64)?;
            assert!(dg.to_scalar::<f64>()? < tol, "{dims:?} {dtype:?} gradient");
        }
    }
    Ok(())
}

#[test]
fn reflect_mean_gradient_and_constants() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let x = random(&mut rng, &[2, 2, 4, 5])?;
    check_gradient(|t| reflect_mean3x3(&t[0]), &[x], 1e-6, 1e-8)?.ensure()?;
    let ones = Tensor::ones((1, 3, 6, 4), DType::F32, &Device::Cpu)?;
    let dev = (reflect_mean3x3(&ones)? - 1.0)?
        .abs()?
        .max_all()?
        .to_scalar::<f32>()?;
    assert!(dev < 1e-6, "{dev}");
    let one_row = Tensor::ones((1, 1, 1, 4), DType::F32, &Device::Cpu)?;
    assert!(reflect_mean3x3(&one_row).is_err());
    Ok(())
}
