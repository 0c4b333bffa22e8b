//! The encoder's convolution + train-mode BatchNorm2d (+ ReLU) as one op: the same numbers as the two
//! ops it joins (output, batch statistics and the four gradients bit for bit: the same kernels on the
//! same data), candle's own ops, finite differences, and the refusals.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::ops::{
    batch_norm_train, batch_norm_train_composite, conv2d, conv2d_batch_norm_train,
    conv2d_composite, ConvSpec,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random(rng: &mut ChaCha8Rng, dims: &[usize], lo: f64, hi: f64) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(lo..hi)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> candle_core::Result<f64> {
    (a - b)?
        .abs()?
        .max_all()?
        .to_dtype(DType::F64)?
        .to_scalar::<f64>()
}

fn max_abs(a: &Tensor) -> candle_core::Result<f64> {
    a.abs()?.max_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()
}

/// (b, ci, h, w, co, k, stride, pad).
type Shape = (usize, usize, usize, usize, usize, usize, usize, usize);

/// A 3×3 layer, the 7×7/2 stem, a 1×1/2 downsample, a 3×3 layer on rows of 128 pixels (the direct
/// kernels in f32).
const SHAPES: [Shape; 4] = [
    (2, 3, 6, 7, 4, 3, 1, 1),
    (1, 3, 12, 14, 5, 7, 2, 3),
    (2, 4, 6, 6, 6, 1, 2, 0),
    (1, 4, 3, 128, 8, 3, 1, 1),
];

struct Case {
    x: Var,
    w: Var,
    gamma: Var,
    beta: Var,
    spec: ConvSpec,
}

impl Case {
    fn new(
        rng: &mut ChaCha8Rng,
        (b, ci, h, w, co, k, s, p): Shape,
        dtype: DType,
    ) -> candle_core::Result<Self> {
        let var = |t: Tensor| Var::from_tensor(&t.to_dtype(dtype)?);
        Ok(Case {
            x: var(random(rng, &[b, ci, h, w], -1.0, 1.0)?)?,
            w: var(random(rng, &[co, ci, k, k], -0.3, 0.3)?)?,
            gamma: var(random(rng, &[co], 0.5, 1.5)?)?,
            beta: var(random(rng, &[co], -0.5, 0.5)?)?,
            spec: ConvSpec::zeros(s, p),
        })
    }

    fn vars(&self) -> [&Tensor; 4] {
        [
            self.x.as_tensor(),
            self.w.as_tensor(),
            self.gamma.as_tensor(),
            self.beta.as_tensor(),
        ]
    }
}

#[test]
fn matches_the_two_ops_bit_for_bit() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    for dtype in [DType::F32, DType::F64] {
        for dims in SHAPES {
            for relu in [true, false] {
                let c = Case::new(&mut rng, dims, dtype)?;
                let [x, w, gamma, beta] = c.vars();
                let (ours, s1) = conv2d_batch_norm_train(x, w, c.spec, gamma, beta, 1e-5, relu)?;
                let (two, s2) =
                    batch_norm_train(&conv2d(x, w, None, c.spec)?, gamma, beta, 1e-5, relu)?;
                assert_eq!(max_abs_diff(&ours, &two)?, 0.0, "{dtype:?} {dims:?}");
                assert_eq!(max_abs_diff(&s1.mean, &s2.mean)?, 0.0);
                assert_eq!(max_abs_diff(&s1.var, &s2.var)?, 0.0);
                assert_eq!(s1.count, s2.count);
                let r = random(&mut rng, ours.dims(), -1.0, 1.0)?.to_dtype(dtype)?;
                let g1 = (&ours * &r)?.sum_all()?.backward()?;
                let g2 = (&two * &r)?.sum_all()?.backward()?;
                for v in c.vars() {
                    let (a, e) = (g1.get(v).expect("gradient"), g2.get(v).expect("gradient"));
                    assert_eq!(
                        max_abs_diff(a, e)?,
                        0.0,
                        "{dtype:?} {dims:?} {:?}",
                        v.dims()
                    );
                }
            }
        }
    }
    Ok(())
}

#[test]
fn matches_candle_ops() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for (dtype, tol) in [(DType::F32, 5e-4), (DType::F64, 1e-9)] {
        for dims in SHAPES {
            let c = Case::new(&mut rng, dims, dtype)?;
            let [x, w, gamma, beta] = c.vars();
            let (ours, s1) = conv2d_batch_norm_train(x, w, c.spec, gamma, beta, 1e-5, true)?;
            let (plain, s2) = batch_norm_train_composite(
                &conv2d_composite(x, w, None, c.spec)?,
                gamma,
                beta,
                1e-5,
                true,
            )?;
            assert!(max_abs_diff(&ours, &plain)? <= tol * max_abs(&plain)?.max(1.0));
            assert!(max_abs_diff(&s1.var, &s2.var)? <= tol * max_abs(&s2.var)?.max(1.0));
            let r = random(&mut rng, ours.dims(), -1.0, 1.0)?.to_dtype(dtype)?;
            let g1 = (&ours * &r)?.sum_all()?.backward()?;
            let g2 = (&plain * &r)?.sum_all()?.backward()?;
            for v in c.vars() {
                let (a, e) = (g1.get(v).expect("gradient"), g2.get(v).expect("gradient"));
                let d = max_abs_diff(a, e)?;
                assert!(
                    d <= tol * max_abs(e)?.max(1.0),
                    "{dtype:?} {dims:?} {:?}: {d}",
                    v.dims()
                );
            }
        }
    }
    Ok(())
}

#[test]
fn gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let x = random(&mut rng, &[2, 2, 4, 5], -1.0, 1.0)?;
    let w = random(&mut rng, &[3, 2, 3, 3], -0.5, 0.5)?;
    let gamma = random(&mut rng, &[3], 0.5, 1.5)?;
    let beta = random(&mut rng, &[3], -0.5, 0.5)?;
    for (spec, relu) in [
        (ConvSpec::zeros(1, 1), true),
        (ConvSpec::zeros(2, 1), false),
    ] {
        check_gradient(
            |t| Ok(conv2d_batch_norm_train(&t[0], &t[1], spec, &t[2], &t[3], 1e-5, relu)?.0),
            &[x.clone(), w.clone(), gamma.clone(), beta.clone()],
            1e-6,
            1e-6,
        )?
        .ensure()?;
    }
    Ok(())
}

#[test]
fn wrong_shapes_are_refused() -> TestResult {
    let dev = Device::Cpu;
    let x = Tensor::zeros((1, 2, 5, 5), DType::F32, &dev)?;
    let spec = ConvSpec::zeros(1, 1);
    let gamma = Tensor::ones(4, DType::F32, &dev)?;
    let bad_w = Tensor::zeros((4, 3, 3, 3), DType::F32, &dev)?;
    let e = conv2d_batch_norm_train(&x, &bad_w, spec, &gamma, &gamma, 1e-5, true).unwrap_err();
    assert!(e.to_string().contains("weight"), "{e}");
    let w = Tensor::zeros((4, 2, 3, 3), DType::F32, &dev)?;
    let short = Tensor::ones(3, DType::F32, &dev)?;
    let e = conv2d_batch_norm_train(&x, &w, spec, &short, &gamma, 1e-5, true).unwrap_err();
    assert!(e.to_string().contains("gamma"), "{e}");
    Ok(())
}
