//! The fused BatchNorm2d (+ ReLU) op against candle-op composites (forward, statistics, all three
//! gradients, train and eval mode), finite differences in f64, values worked out by hand, and the running
//! statistics of the `BatchNorm2d` module.

use candle_core::{DType, Device, Tensor, Var};
use mdd_common::gradcheck::check_gradient;
use mdd_common::init::SeededVarMap;
use mdd_common::model::BatchNorm2d;
use mdd_common::ops::{
    batch_norm_eval, batch_norm_eval_composite, batch_norm_train, batch_norm_train_composite,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn random(rng: &mut ChaCha8Rng, dims: &[usize], dtype: DType) -> candle_core::Result<Tensor> {
    let n = dims.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, dims, &Device::Cpu)?.to_dtype(dtype)
}

fn max_diff(a: &Tensor, b: &Tensor) -> candle_core::Result<f64> {
    let a: Vec<f64> = a.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    let b: Vec<f64> = b.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
    assert_eq!(a.len(), b.len());
    Ok(a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max))
}

type Norm<'a> = dyn Fn(&Tensor, &Tensor, &Tensor) -> candle_core::Result<Tensor> + 'a;

/// Output and the gradients of Σ f·R w.r.t. x, γ, β.
fn run(f: &Norm<'_>, x: &Tensor, g: &Tensor, b: &Tensor) -> candle_core::Result<Vec<Tensor>> {
    let (xv, gv, bv) = (
        Var::from_tensor(x)?,
        Var::from_tensor(g)?,
        Var::from_tensor(b)?,
    );
    let y = f(xv.as_tensor(), gv.as_tensor(), bv.as_tensor())?;
    let r = random(&mut ChaCha8Rng::seed_from_u64(9), y.dims(), y.dtype())?;
    let grads = (&y * &r)?.sum_all()?.backward()?;
    Ok(vec![
        y,
        grads.get(&xv).unwrap().clone(),
        grads.get(&gv).unwrap().clone(),
        grads.get(&bv).unwrap().clone(),
    ])
}

#[test]
fn matches_the_composite_in_train_and_eval_mode() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for (dtype, tol) in [(DType::F64, 1e-11), (DType::F32, 5e-5)] {
        for relu in [false, true] {
            let x = (random(&mut rng, &[3, 4, 5, 6], dtype)? * 2.0)?;
            let g = random(&mut rng, &[4], dtype)?;
            let b = random(&mut rng, &[4], dtype)?;
            let ours = run(
                &|x, g, b| Ok(batch_norm_train(x, g, b, 1e-5, relu)?.0),
                &x,
                &g,
                &b,
            )?;
            let want = run(
                &|x, g, b| Ok(batch_norm_train_composite(x, g, b, 1e-5, relu)?.0),
                &x,
                &g,
                &b,
            )?;
            for (j, (o, w)) in ours.iter().zip(&want).enumerate() {
                let d = max_diff(o, w)?;
                assert!(
                    d < tol,
                    "train relu={relu} {dtype:?}: tensor {j} differs by {d}"
                );
            }
            let (_, s) = batch_norm_train(&x, &g, &b, 1e-5, relu)?;
            let (_, sc) = batch_norm_train_composite(&x, &g, &b, 1e-5, relu)?;
            assert!(max_diff(&s.mean, &sc.mean)? < tol && max_diff(&s.var, &sc.var)? < tol);
            assert_eq!(s.count, 3 * 30);
            let mean = random(&mut rng, &[4], dtype)?;
            let var = (random(&mut rng, &[4], dtype)?.abs()? + 0.5)?;
            let ours = run(
                &|x, g, b| batch_norm_eval(x, g, b, &mean, &var, 1e-5, relu),
                &x,
                &g,
                &b,
            )?;
            let want = run(
                &|x, g, b| batch_norm_eval_composite(x, g, b, &mean, &var, 1e-5, relu),
                &x,
                &g,
                &b,
            )?;
            for (j, (o, w)) in ours.iter().zip(&want).enumerate() {
                let d = max_diff(o, w)?;
                assert!(
                    d < tol,
                    "eval relu={relu} {dtype:?}: tensor {j} differs by {d}"
                );
            }
        }
    }
    Ok(())
}

#[test]
fn gradients_match_finite_differences() -> TestResult {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let x = random(&mut rng, &[2, 3, 3, 4], DType::F64)?;
    let g = random(&mut rng, &[3], DType::F64)?;
    let b = random(&mut rng, &[3], DType::F64)?;
    for relu in [false, true] {
        let rep = check_gradient(
            |t| Ok(batch_norm_train(&t[0], &t[1], &t[2], 1e-5, relu)?.0),
            &[x.clone(), g.clone(), b.clone()],
            1e-6,
            1e-6,
        )?;
        assert!(rep.passed(), "train relu={relu}: {rep}");
    }
    let mean = random(&mut rng, &[3], DType::F64)?;
    let var = (random(&mut rng, &[3], DType::F64)?.abs()? + 0.5)?;
    let rep = check_gradient(
        |t| batch_norm_eval(&t[0], &t[1], &t[2], &mean, &var, 1e-5, true),
        &[x, g, b],
        1e-6,
        1e-6,
    )?;
    assert!(rep.passed(), "eval: {rep}");
    Ok(())
}

#[test]
fn hand_computed_normalisation_and_running_statistics() -> TestResult {
    // One channel [1, 2, 3, 4]: mean 2.5, biased variance 1.25, unbiased 5/3.
    let dev = Device::Cpu;
    let x = Tensor::from_vec(vec![1.0f64, 2.0, 3.0, 4.0], (1, 1, 2, 2), &dev)?;
    let g = Tensor::new(&[2.0f64], &dev)?;
    let b = Tensor::new(&[0.5f64], &dev)?;
    let (y, s) = batch_norm_train(&x, &g, &b, 0.0, false)?;
    let r = 1.0 / 1.25f64.sqrt();
    let want: Vec<f64> = [-1.5, -0.5, 0.5, 1.5]
        .iter()
        .map(|d| 2.0 * d * r + 0.5)
        .collect();
    let got: Vec<f64> = y.flatten_all()?.to_vec1()?;
    for (a, e) in got.iter().zip(&want) {
        assert!((a - e).abs() < 1e-12, "{got:?} vs {want:?}");
    }
    assert!((s.mean.to_vec1::<f64>()?[0] - 2.5).abs() < 1e-12);
    assert!((s.var.to_vec1::<f64>()?[0] - 1.25).abs() < 1e-12);
    // The module: running_mean = 0.1·2.5, running_var = 0.9·1 + 0.1·5/3.
    let vars = SeededVarMap::new(0);
    let bn = BatchNorm2d::new(1, vars.var_builder(DType::F64, &dev))?;
    bn.forward_t(&x, true, false)?;
    let data = vars.varmap().data().lock().unwrap();
    let rm: Vec<f64> = data["running_mean"].as_tensor().to_vec1()?;
    let rv: Vec<f64> = data["running_var"].as_tensor().to_vec1()?;
    assert!((rm[0] - 0.25).abs() < 1e-12, "{rm:?}");
    assert!((rv[0] - (0.9 + 0.1 * 5.0 / 3.0)).abs() < 1e-12, "{rv:?}");
    Ok(())
}

#[test]
fn wrong_parameter_shapes_are_refused() -> TestResult {
    let dev = Device::Cpu;
    let x = Tensor::zeros((1, 3, 2, 2), DType::F32, &dev)?;
    let g = Tensor::ones(4, DType::F32, &dev)?;
    let b = Tensor::zeros(3, DType::F32, &dev)?;
    let e = batch_norm_train(&x, &g, &b, 1e-5, false).unwrap_err();
    assert!(e.to_string().contains("gamma"), "{e}");
    Ok(())
}
