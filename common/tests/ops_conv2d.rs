//! The convolution custom op against candle's own convolution (forward and all three gradients,
//! the shapes of the networks: 3×3 s1/s2, 7×7 s2 stem, 1×1 s1/s2, zero and reflection padding,
//! bias, fused ELU) and against finite differences in f64.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::ops::{conv2d, conv2d_composite, ConvSpec, Padding};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random(rng: &mut ChaCha8Rng, dims: &[usize], dtype: DType) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu)?.to_dtype(dtype)
}

/// (input dims, output channels, kernel, spec, bias)
fn cases() -> Vec<([usize; 4], usize, usize, ConvSpec, bool)> {
    let z = ConvSpec::zeros;
    vec![
        ([2, 3, 9, 11], 4, 3, z(1, 1), false),
        ([2, 5, 10, 12], 6, 3, z(2, 1), false),
        // Even sides: candle's own backward takes the output padding of both axes from the height.
        ([2, 3, 18, 20], 5, 7, z(2, 3), false),
        ([2, 6, 10, 12], 4, 1, z(2, 0), false),
        ([2, 6, 5, 7], 3, 1, z(1, 0), true),
        ([1, 4, 6, 8], 5, 3, z(1, 0), true),
        ([2, 4, 6, 9], 3, 3, ConvSpec::reflect(1), true),
        ([2, 4, 6, 9], 3, 3, ConvSpec::reflect(1).with_elu(), true),
        ([1, 3, 5, 6], 2, 5, ConvSpec::reflect(2).with_elu(), false),
        // Large enough for the forward to split the output rows into several im2col tiles.
        ([2, 16, 40, 64], 4, 3, ConvSpec::reflect(1).with_elu(), true),
        ([1, 8, 34, 130], 5, 3, z(2, 1), false),
        // More output channels than pixels: the backward (and with 40 channels on 2×2 the forward too)
        // goes image by image instead of by tiles.
        ([1, 8, 4, 5], 24, 3, z(1, 1), true),
        ([2, 6, 2, 2], 40, 3, ConvSpec::reflect(1).with_elu(), true),
        // Shallow 3×3 stride-1 layers on rows of 128+ pixels: in f32 the direct kernels (forward and
        // input gradient), with 24-, 16- and 8-pixel blocks and single pixels left over.
        ([2, 8, 5, 150], 12, 3, ConvSpec::reflect(1).with_elu(), true),
        ([1, 12, 4, 131], 8, 3, z(1, 1), false),
        ([1, 4, 3, 140], 4, 3, z(1, 0), true),
    ]
}

/// Output and gradients of Σ f(x, w, b)·R for one implementation.
fn run(
    f: impl Fn(&Tensor, &Tensor, Option<&Tensor>) -> candle_core::Result<Tensor>,
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    r_seed: u64,
) -> candle_core::Result<Vec<Tensor>> {
    let (xv, wv) = (Var::from_tensor(x)?, Var::from_tensor(w)?);
    let bv = b.map(Var::from_tensor).transpose()?;
    let y = f(
        xv.as_tensor(),
        wv.as_tensor(),
        bv.as_ref().map(|v| v.as_tensor()),
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(r_seed);
    let r = random(&mut rng, y.dims(), y.dtype())?;
    let grads = (&y * &r)?.sum_all()?.backward()?;
    let mut out = vec![
        y,
        grads.get(&xv).unwrap().clone(),
        grads.get(&wv).unwrap().clone(),
    ];
    if let Some(bv) = &bv {
        out.push(grads.get(bv).unwrap().clone());
    }
    Ok(out)
}

fn max_rel_diff(a: &Tensor, b: &Tensor) -> candle_core::Result<f64> {
    let a: Vec<f64> = a.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let b: Vec<f64> = b.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
    Ok(a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs() / scale)
        .fold(0.0, f64::max))
}

#[test]
fn matches_candle_conv_forward_and_gradients() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 2e-5)] {
        for (i, (dims, co, k, spec, has_bias)) in cases().into_iter().enumerate() {
            let x = random(&mut rng, &dims, dtype)?;
            let w = random(&mut rng, &[co, dims[1], k, k], dtype)?;
            let b = if has_bias {
                Some(random(&mut rng, &[co], dtype)?)
            } else {
                None
            };
            let ours = run(|x, w, b| conv2d(x, w, b, spec), &x, &w, b.as_ref(), 1)?;
            let want = run(
                |x, w, b| conv2d_composite(x, w, b, spec),
                &x,
                &w,
                b.as_ref(),
                1,
            )?;
            for (j, (o, e)) in ours.iter().zip(&want).enumerate() {
                assert_eq!(o.dims(), e.dims(), "case {i} ({spec:?}) tensor {j}");
                let d = max_rel_diff(o, e)?;
                assert!(
                    d < tol,
                    "case {i} ({spec:?}, {dtype:?}): tensor {j} (0 = out, 1 = dx, 2 = dw, 3 = db) differs by {d}"
                );
            }
        }
    }
    Ok(())
}

#[test]
fn gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let z = ConvSpec::zeros;
    for (dims, co, k, spec) in [
        ([2, 2, 5, 6], 3, 3, z(2, 1)),
        ([1, 3, 5, 5], 2, 3, ConvSpec::reflect(1).with_elu()),
        ([2, 3, 3, 4], 2, 1, z(1, 0)),
        ([1, 2, 7, 8], 2, 7, z(2, 3)),
        ([1, 3, 4, 5], 2, 1, z(2, 0)),
    ] {
        let x = random(&mut rng, &dims, DType::F64)?;
        let w = random(&mut rng, &[co, dims[1], k, k], DType::F64)?;
        let b = random(&mut rng, &[co], DType::F64)?;
        let rep = check_gradient(
            |t| conv2d(&t[0], &t[1], Some(&t[2]), spec),
            &[x, w, b],
            1e-6,
            1e-6,
        )?;
        assert!(rep.passed(), "{spec:?}: {rep}");
    }
    Ok(())
}

/// The f32 gradients of a shallow layer (the direct kernels) against central differences of
/// `Σ conv(x, w, b)·R` in f32, at 24 entries each of x and w: the function is nearly linear, so a
/// step of 1e-2 leaves an error of about rounding / step.
#[test]
fn direct_kernel_gradients_match_finite_differences_in_f32() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let spec = ConvSpec::reflect(1).with_elu();
    let x = random(&mut rng, &[1, 8, 4, 136], DType::F32)?;
    let w = (random(&mut rng, &[8, 8, 3, 3], DType::F32)? * 0.2)?;
    let b = random(&mut rng, &[8], DType::F32)?;
    let r = random(&mut rng, &[1, 8, 4, 136], DType::F32)?;
    let loss = |x: &Tensor, w: &Tensor| -> candle_core::Result<f64> {
        let y = conv2d(x, w, Some(&b), spec)?;
        (y.to_dtype(DType::F64)? * r.to_dtype(DType::F64)?)?
            .sum_all()?
            .to_scalar::<f64>()
    };
    let (xv, wv) = (Var::from_tensor(&x)?, Var::from_tensor(&w)?);
    let grads = (conv2d(xv.as_tensor(), wv.as_tensor(), Some(&b), spec)? * &r)?
        .sum_all()?
        .backward()?;
    let eps = 1e-2f32;
    for (which, t) in [("x", &x), ("w", &w)] {
        let analytic: Vec<f32> = grads
            .get(if which == "x" {
                xv.as_tensor()
            } else {
                wv.as_tensor()
            })
            .unwrap()
            .flatten_all()?
            .to_vec1()?;
        let base: Vec<f32> = t.flatten_all()?.to_vec1()?;
        for _ in 0..24 {
            let i = rng.gen_range(0..base.len());
            let shifted = |d: f32| -> candle_core::Result<f64> {
                let mut v = base.clone();
                v[i] += d;
                let t = Tensor::from_vec(v, t.dims(), &Device::Cpu)?;
                if which == "x" {
                    loss(&t, &w)
                } else {
                    loss(&x, &t)
                }
            };
            let numeric = (shifted(eps)? - shifted(-eps)?) / (2.0 * eps as f64);
            let err = (numeric - analytic[i] as f64).abs();
            assert!(
                err < 2e-3 * (1.0 + numeric.abs()),
                "d/d{which}[{i}]: analytic {} numeric {numeric}",
                analytic[i]
            );
        }
    }
    Ok(())
}

#[test]
fn a_tensor_without_gradient_gets_none_and_the_others_are_right() -> TestResult {
    // The network's first convolution sees the image, which needs no gradient.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x = random(&mut rng, &[1, 3, 8, 8], DType::F32)?;
    let w = Var::from_tensor(&random(&mut rng, &[4, 3, 3, 3], DType::F32)?)?;
    let y = conv2d(&x, w.as_tensor(), None, ConvSpec::zeros(1, 1))?;
    let grads = y.sum_all()?.backward()?;
    assert!(grads.get(&x).is_none());
    let yc = conv2d_composite(&x, w.as_tensor(), None, ConvSpec::zeros(1, 1))?;
    let gc = yc.sum_all()?.backward()?;
    let d = max_rel_diff(
        grads.get(w.as_tensor()).unwrap(),
        gc.get(w.as_tensor()).unwrap(),
    )?;
    assert!(d < 1e-5, "{d}");
    Ok(())
}

#[test]
fn bad_shapes_are_refused_with_the_reason() -> TestResult {
    let dev = Device::Cpu;
    let x = Tensor::zeros((1, 3, 4, 4), DType::F32, &dev)?;
    let w = Tensor::zeros((2, 4, 3, 3), DType::F32, &dev)?;
    let e = conv2d(&x, &w, None, ConvSpec::zeros(1, 1)).unwrap_err();
    assert!(e.to_string().contains("weight"), "{e}");
    let w = Tensor::zeros((2, 3, 3, 3), DType::F32, &dev)?;
    let b = Tensor::zeros(3, DType::F32, &dev)?;
    let e = conv2d(&x, &w, Some(&b), ConvSpec::zeros(1, 1)).unwrap_err();
    assert!(e.to_string().contains("bias"), "{e}");
    let spec = ConvSpec {
        stride: 1,
        pad: 4,
        padding: Padding::Reflect,
        elu: false,
    };
    let e = conv2d(&x, &w, None, spec).unwrap_err();
    assert!(e.to_string().contains("reflection"), "{e}");
    Ok(())
}
