//! The decoder's fused nearest ×2 upsampling + skip concatenation: a hand example, the candle-op composite
//! (forward and both gradients) and finite differences.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::ops::{upsample2x_concat, upsample2x_concat_composite};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random(rng: &mut ChaCha8Rng, dims: &[usize]) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu)
}

#[test]
fn hand_example() -> TestResult {
    let dev = Device::Cpu;
    let x = Tensor::new(&[[[[1.0f64, 2.0]]]], &dev)?; // [1, 1, 1, 2]
    let skip = Tensor::new(
        &[[[[5.0f64, 6.0, 7.0, 8.0], [9.0, 10.0, 11.0, 12.0]]]],
        &dev,
    )?;
    let y: Vec<f64> = upsample2x_concat(&x, Some(&skip))?
        .flatten_all()?
        .to_vec1()?;
    #[rustfmt::skip]
    let want = [1.0, 1.0, 2.0, 2.0, 1.0, 1.0, 2.0, 2.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0];
    assert_eq!(y, want);
    Ok(())
}

#[test]
fn matches_the_composite_with_and_without_skip() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for dtype in [DType::F64, DType::F32] {
        for with_skip in [true, false] {
            let x = Var::from_tensor(&random(&mut rng, &[2, 3, 4, 5])?.to_dtype(dtype)?)?;
            let s = Var::from_tensor(&random(&mut rng, &[2, 2, 8, 10])?.to_dtype(dtype)?)?;
            let skip = with_skip.then(|| s.as_tensor());
            let r =
                random(&mut rng, &[2, if with_skip { 5 } else { 3 }, 8, 10])?.to_dtype(dtype)?;
            let ours = upsample2x_concat(x.as_tensor(), skip)?;
            let want = upsample2x_concat_composite(x.as_tensor(), skip)?;
            let d = (&ours - &want)?
                .abs()?
                .max_all()?
                .to_dtype(DType::F64)?
                .to_scalar::<f64>()?;
            assert_eq!(d, 0.0);
            let g1 = (&ours * &r)?.sum_all()?.backward()?;
            let g2 = (&want * &r)?.sum_all()?.backward()?;
            let mut vars = vec![x.as_tensor()];
            if with_skip {
                vars.push(s.as_tensor());
            }
            for v in vars {
                let a = g1.get(v).expect("gradient");
                let b = g2.get(v).expect("gradient");
                let d = (a - b)?
                    .abs()?
                    .max_all()?
                    .to_dtype(DType::F64)?
                    .to_scalar::<f64>()?;
                assert!(d < 1e-5, "{dtype:?} skip={with_skip}: {d}");
            }
        }
    }
    Ok(())
}

#[test]
fn gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let x = random(&mut rng, &[1, 2, 3, 2])?;
    let s = random(&mut rng, &[1, 3, 6, 4])?;
    check_gradient(
        |t| upsample2x_concat(&t[0], Some(&t[1])),
        &[x, s],
        1e-6,
        1e-8,
    )?
    .ensure()?;
    Ok(())
}

#[test]
fn a_skip_of_the_wrong_size_is_refused() -> TestResult {
    let dev = Device::Cpu;
    let x = Tensor::zeros((1, 2, 3, 4), DType::F32, &dev)?;
    let s = Tensor::zeros((1, 2, 6, 7), DType::F32, &dev)?;
    let e = upsample2x_concat(&x, Some(&s)).unwrap_err();
    assert!(e.to_string().contains("skip feature"), "{e}");
    Ok(())
}
