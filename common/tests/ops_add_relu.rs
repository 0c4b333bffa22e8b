//! The ResNet block's fused residual join `relu(a + b)`: a hand example (with the gradient at exactly
//! 0), the candle-op composite (forward and both gradients, f32 and f64, large enough for several
//! rayon tasks), finite differences, and the refusals.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::ops::{add_relu, add_relu_composite};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Values in ±[0.01, 1): the sum is never exactly 0, where candle's ReLU gradient differs.
fn random(rng: &mut ChaCha8Rng, dims: &[usize]) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n)
        .map(|_| {
            let m: f64 = rng.gen_range(0.01..1.0);
            if rng.gen_bool(0.5) {
                m
            } else {
                -m - 0.005
            }
        })
        .collect();
    Tensor::from_vec(v, dims, &Device::Cpu)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> candle_core::Result<f64> {
    (a - b)?
        .abs()?
        .max_all()?
        .to_dtype(DType::F64)?
        .to_scalar::<f64>()
}

#[test]
fn hand_example() -> TestResult {
    let dev = Device::Cpu;
    let a = Var::new(&[1.0f64, -2.0, 0.5, -0.5, 3.0], &dev)?;
    let b = Var::new(&[0.5f64, 1.0, -0.5, 0.25, f64::NEG_INFINITY], &dev)?;
    let y = add_relu(a.as_tensor(), b.as_tensor())?;
    assert_eq!(y.to_vec1::<f64>()?, [1.5, 0.0, 0.0, 0.0, 0.0]);
    let r = Tensor::new(&[10.0f64, 20.0, 30.0, 40.0, 50.0], &dev)?;
    let g = (&y * &r)?.sum_all()?.backward()?;
    // Only the first sum is positive; at exactly 0 (the third) the gradient is 0, as in PyTorch.
    for v in [&a, &b] {
        let got = g.get(v.as_tensor()).expect("gradient").to_vec1::<f64>()?;
        assert_eq!(got, [10.0, 0.0, 0.0, 0.0, 0.0]);
    }
    Ok(())
}

#[test]
fn matches_the_composite() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    // 2·16·48·40 = 61 440 elements: four rayon tasks of the kernel.
    for dims in [&[2usize, 3, 4, 5][..], &[2, 16, 48, 40]] {
        for dtype in [DType::F64, DType::F32] {
            let a = Var::from_tensor(&random(&mut rng, dims)?.to_dtype(dtype)?)?;
            let b = Var::from_tensor(&random(&mut rng, dims)?.to_dtype(dtype)?)?;
            let r = random(&mut rng, dims)?.to_dtype(dtype)?;
            let ours = add_relu(a.as_tensor(), b.as_tensor())?;
            let want = add_relu_composite(a.as_tensor(), b.as_tensor())?;
            assert_eq!(max_abs_diff(&ours, &want)?, 0.0, "{dtype:?} {dims:?}");
            let g1 = (&ours * &r)?.sum_all()?.backward()?;
            let g2 = (&want * &r)?.sum_all()?.backward()?;
            for v in [&a, &b] {
                let got = g1.get(v.as_tensor()).expect("gradient");
                let exp = g2.get(v.as_tensor()).expect("gradient");
                assert_eq!(max_abs_diff(got, exp)?, 0.0, "{dtype:?} {dims:?}");
            }
        }
    }
    Ok(())
}

#[test]
fn gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let a = random(&mut rng, &[1, 2, 3, 4])?;
    let b = random(&mut rng, &[1, 2, 3, 4])?;
    check_gradient(|t| add_relu(&t[0], &t[1]), &[a, b], 1e-6, 1e-8)?.ensure()?;
    Ok(())
}

#[test]
fn an_untracked_argument_gets_no_gradient() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let a = Var::from_tensor(&random(&mut rng, &[1, 2, 3, 3])?)?;
    let b = random(&mut rng, &[1, 2, 3, 3])?;
    let g = add_relu(a.as_tensor(), &b)?.sum_all()?.backward()?;
    assert!(g.get(a.as_tensor()).is_some());
    assert!(g.get(&b).is_none());
    Ok(())
}

#[test]
fn arguments_of_different_shapes_are_refused() -> TestResult {
    let dev = Device::Cpu;
    let a = Tensor::zeros((1, 2, 3, 4), DType::F32, &dev)?;
    let b = Tensor::zeros((1, 2, 4, 3), DType::F32, &dev)?;
    let e = add_relu(&a, &b).unwrap_err().to_string();
    assert!(
        e.contains("second argument") && e.contains("[1, 2, 3, 4]"),
        "{e}"
    );
    Ok(())
}
