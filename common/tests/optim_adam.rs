//! Adam's in-place CPU update against the candle-op composite it replaces: several steps with a
//! changing learning rate, f32 and f64, a small parameter and one large enough for the parallel
//! passes; what the kernel refuses; and the composite oracle on a hand example.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::ops::{adam_in_place_available, adam_update_in_place, AdamCoefficients};
use mdd_common::optim::{composite_update, Adam};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

fn random(rng: &mut ChaCha8Rng, n: usize, dtype: DType) -> candle_core::Result<Tensor> {
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, n, &Device::Cpu)?.to_dtype(dtype)
}

fn coefficients(t: u64, lr: f64) -> AdamCoefficients {
    AdamCoefficients {
        beta1: BETA1,
        beta2: BETA2,
        eps: EPS,
        step_size: lr / (1.0 - BETA1.powi(t as i32)),
        inv_sqrt_bc2: 1.0 / (1.0 - BETA2.powi(t as i32)).sqrt(),
    }
}

/// Largest |a − b| / max(|b|, 1e-3) over the elements.
fn max_rel(a: &Tensor, b: &Tensor) -> candle_core::Result<f64> {
    let a: Vec<f64> = a.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let b: Vec<f64> = b.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    Ok(a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1e-3))
        .fold(0.0, f64::max))
}

#[test]
fn optimiser_matches_the_composite_over_several_steps() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for dtype in [DType::F64, DType::F32] {
        // 70 000 elements takes the parallel passes, 60 the sequential ones.
        for n in [60usize, 70_000] {
            let init = random(&mut rng, n, dtype)?;
            let w = random(&mut rng, n, dtype)?;
            let fused = Var::from_tensor(&init.copy()?)?;
            let mut opt = Adam::new(vec![("p".into(), fused.clone())], BETA1, BETA2, EPS)?;
            let reference = Var::from_tensor(&init.copy()?)?;
            let (mut m, mut v) = (init.zeros_like()?, init.zeros_like()?);
            for t in 1..=6u64 {
                let lr = 1e-2 / t as f64;
                // Loss Σ p·w + Σ p³/3: the gradient w + p² changes with the parameter.
                let loss = |p: &Var| -> candle_core::Result<Tensor> {
                    let cube = p.as_tensor().powf(3.0)?.affine(1.0 / 3.0, 0.0)?;
                    (p.as_tensor() * &w)?.sum_all()? + cube.sum_all()?
                };
                opt.step(&loss(&fused)?.backward()?, lr)?;
                let grads = loss(&reference)?.backward()?;
                let g = grads.get(reference.as_tensor()).ok_or("no gradient")?;
                (m, v) = composite_update(&reference, &m, &v, g, &coefficients(t, lr))?;
            }
            let (_, fm, fv) = opt.state().next().ok_or("no state")?;
            for (what, a, b) in [
                ("parameter", fused.as_tensor(), reference.as_tensor()),
                ("m", fm, &m),
                ("v", fv, &v),
            ] {
                let err = max_rel(a, b)?;
                assert!(
                    err < 1e-6,
                    "{dtype:?} n={n} {what}: max relative error {err}"
                );
            }
            let moved = max_rel(fused.as_tensor(), &init)?;
            assert!(moved > 1e-3, "{dtype:?} n={n}: the parameter did not move");
        }
    }
    Ok(())
}

#[test]
fn in_place_update_takes_only_matching_contiguous_cpu_tensors() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let p = Var::from_tensor(&random(&mut rng, 12, DType::F32)?.reshape((3, 4))?)?;
    let m = p.as_tensor().zeros_like()?;
    let v = p.as_tensor().zeros_like()?;
    let g = random(&mut rng, 12, DType::F32)?.reshape((3, 4))?;
    assert!(adam_in_place_available(p.as_tensor(), &m, &v, &g));
    // A transposed gradient, a wrong dtype and a wrong shape are refused with a message.
    let gt = random(&mut rng, 12, DType::F32)?.reshape((4, 3))?.t()?;
    let g64 = g.to_dtype(DType::F64)?;
    let flat = g.flatten_all()?;
    for bad in [&gt, &g64, &flat] {
        assert!(!adam_in_place_available(p.as_tensor(), &m, &v, bad));
        let err = adam_update_in_place(p.as_tensor(), &m, &v, bad, &coefficients(1, 0.1))
            .err()
            .ok_or("accepted a tensor it cannot take")?;
        assert!(err.to_string().contains("in-place"), "{err}");
    }
    Ok(())
}

#[test]
fn composite_first_step_moves_by_lr_against_the_gradient_sign() -> TestResult {
    // The oracle itself: with bias correction the first step is lr·g/(|g| + ε) ≈ lr·sign(g).
    let p = Var::new(&[1.0f64, -2.0], &Device::Cpu)?;
    let g = Tensor::new(&[3.0f64, -0.5], &Device::Cpu)?;
    let zeros = g.zeros_like()?;
    let (m, v) = composite_update(&p, &zeros, &zeros, &g, &coefficients(1, 0.1))?;
    let p: Vec<f64> = p.as_tensor().to_vec1()?;
    assert!(
        (p[0] - 0.9).abs() < 1e-6 && (p[1] - -1.9).abs() < 1e-6,
        "{p:?}"
    );
    let (m, v): (Vec<f64>, Vec<f64>) = (m.to_vec1()?, v.to_vec1()?);
    assert!(
        (m[0] - 0.3).abs() < 1e-12 && (v[1] - 0.00025).abs() < 1e-12,
        "{m:?} {v:?}"
    );
    Ok(())
}
