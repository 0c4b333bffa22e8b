//! The decoder's upsampling + concatenation + ConvBlock as one op: the same numbers as the two ops it
//! joins (bit for bit: the same kernels on the same data), candle's own ops (forward and all four
//! gradients, f32 on the direct kernels and f64 on im2col), finite differences, and its backward
//! called twice.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::ops::{
    conv2d, conv2d_composite, upsample2x_concat, upsample2x_concat_composite,
    upsample2x_concat_conv2d, ConvSpec,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random(rng: &mut ChaCha8Rng, dims: &[usize], scale: f64) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-scale..scale)).collect();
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

/// The inputs of one case as variables: x `[b, c, h, w]`, skip `[b, cs, 2h, 2w]`, weight, bias.
struct Case {
    x: Var,
    skip: Option<Var>,
    w: Var,
    b: Var,
}

impl Case {
    fn new(
        rng: &mut ChaCha8Rng,
        (b, c, cs, h, w, co): (usize, usize, usize, usize, usize, usize),
        dtype: DType,
    ) -> candle_core::Result<Self> {
        let var = |t: Tensor| Var::from_tensor(&t.to_dtype(dtype)?);
        Ok(Case {
            x: var(random(rng, &[b, c, h, w], 1.0)?)?,
            skip: if cs > 0 {
                Some(var(random(rng, &[b, cs, 2 * h, 2 * w], 1.0)?)?)
            } else {
                None
            },
            w: var(random(rng, &[co, c + cs, 3, 3], 0.3)?)?,
            b: var(random(rng, &[co], 0.3)?)?,
        })
    }

    fn vars(&self) -> Vec<&Tensor> {
        let mut v = vec![self.x.as_tensor(), self.w.as_tensor(), self.b.as_tensor()];
        v.extend(self.skip.as_ref().map(|s| s.as_tensor()));
        v
    }

    fn skip(&self) -> Option<&Tensor> {
        self.skip.as_ref().map(|s| s.as_tensor())
    }
}

/// (b, c, cs, h, w, co): with and without a skip; widths of 128 output pixels (the direct kernels
/// in f32) and of 10; one case whose parameters outweigh its joined input (the two-op path).
const SHAPES: [(usize, usize, usize, usize, usize, usize); 5] = [
    (1, 4, 3, 3, 64, 8),
    (2, 3, 0, 4, 64, 4),
    (2, 5, 6, 3, 5, 12),
    (1, 2, 2, 2, 5, 3),
    (1, 8, 8, 1, 2, 16),
];

#[test]
fn matches_the_two_ops_bit_for_bit() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    for dtype in [DType::F32, DType::F64] {
        for dims in SHAPES {
            for spec in [ConvSpec::reflect(1).with_elu(), ConvSpec::reflect(1)] {
                let c = Case::new(&mut rng, dims, dtype)?;
                let (x, w, b) = (c.x.as_tensor(), c.w.as_tensor(), c.b.as_tensor());
                let ours = upsample2x_concat_conv2d(x, c.skip(), w, b, spec)?;
                let two = conv2d(&upsample2x_concat(x, c.skip())?, w, Some(b), spec)?;
                assert_eq!(max_abs_diff(&ours, &two)?, 0.0, "{dtype:?} {dims:?}");
                let r = random(&mut rng, ours.dims(), 1.0)?.to_dtype(dtype)?;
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
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    for (dtype, tol) in [(DType::F32, 2e-4), (DType::F64, 1e-10)] {
        for dims in SHAPES {
            let spec = ConvSpec::reflect(1).with_elu();
            let c = Case::new(&mut rng, dims, dtype)?;
            let (x, w, b) = (c.x.as_tensor(), c.w.as_tensor(), c.b.as_tensor());
            let ours = upsample2x_concat_conv2d(x, c.skip(), w, b, spec)?;
            let plain =
                conv2d_composite(&upsample2x_concat_composite(x, c.skip())?, w, Some(b), spec)?;
            let scale = max_abs(&plain)?.max(1.0);
            assert!(
                max_abs_diff(&ours, &plain)? <= tol * scale,
                "{dtype:?} {dims:?}"
            );
            let r = random(&mut rng, ours.dims(), 1.0)?.to_dtype(dtype)?;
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
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    // Joined input 3·4·6 = 72 elements against 2·27 + 2 = 56 parameters: the fused op.
    let x = random(&mut rng, &[1, 2, 2, 3], 1.0)?;
    let s = random(&mut rng, &[1, 1, 4, 6], 1.0)?;
    let w = random(&mut rng, &[2, 3, 3, 3], 0.5)?;
    let b = random(&mut rng, &[2], 0.5)?;
    for spec in [ConvSpec::reflect(1).with_elu(), ConvSpec::zeros(1, 1)] {
        check_gradient(
            |t| upsample2x_concat_conv2d(&t[0], Some(&t[1]), &t[2], &t[3], spec),
            &[x.clone(), s.clone(), w.clone(), b.clone()],
            1e-6,
            1e-7,
        )?
        .ensure()?;
    }
    Ok(())
}

#[test]
fn backward_twice_and_partly_tracked_inputs() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(34);
    let c = Case::new(&mut rng, (1, 3, 2, 3, 8, 4), DType::F64)?;
    let spec = ConvSpec::reflect(1).with_elu();
    let (x, w, b) = (c.x.as_tensor(), c.w.as_tensor(), c.b.as_tensor());
    let loss = upsample2x_concat_conv2d(x, c.skip(), w, b, spec)?.sum_all()?;
    let (g1, g2) = (loss.backward()?, loss.backward()?);
    for v in c.vars() {
        let (a, e) = (g1.get(v).expect("gradient"), g2.get(v).expect("gradient"));
        assert_eq!(max_abs_diff(a, e)?, 0.0);
    }
    // Only the skip and the weight tracked: none for the input (candle itself gives every argument
    // of the parameters' concatenation one, tracked or not), the same ones for those two.
    let (xd, bd) = (x.detach(), b.detach());
    let g = upsample2x_concat_conv2d(&xd, c.skip(), w, &bd, spec)?
        .sum_all()?
        .backward()?;
    assert!(g.get(&xd).is_none());
    let skip = c.skip().expect("a skip");
    for v in [skip, w] {
        let d = max_abs_diff(g.get(v).expect("gradient"), g1.get(v).expect("gradient"))?;
        assert_eq!(d, 0.0);
    }
    Ok(())
}

#[test]
fn wrong_shapes_are_refused() -> TestResult {
    let dev = Device::Cpu;
    let x = Tensor::zeros((1, 2, 3, 4), DType::F32, &dev)?;
    let skip = Tensor::zeros((1, 2, 6, 8), DType::F32, &dev)?;
    let b = Tensor::zeros(5, DType::F32, &dev)?;
    // The weight must take the joined input's 4 channels.
    let w = Tensor::zeros((5, 2, 3, 3), DType::F32, &dev)?;
    let spec = ConvSpec::reflect(1);
    let e = upsample2x_concat_conv2d(&x, Some(&skip), &w, &b, spec).unwrap_err();
    assert!(e.to_string().contains("weight"), "{e}");
    let bad_skip = Tensor::zeros((1, 2, 6, 7), DType::F32, &dev)?;
    let w = Tensor::zeros((5, 4, 3, 3), DType::F32, &dev)?;
    let e = upsample2x_concat_conv2d(&x, Some(&bad_skip), &w, &b, spec).unwrap_err();
    assert!(e.to_string().contains("skip feature"), "{e}");
    Ok(())
}
