//! Finite-difference gradient checking, in f64, for every differentiable function of the project
//! (ops, losses, geometry).

use candle_core::{DType, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt;

/// Why a gradient check could not run, or failed.
#[derive(Debug, thiserror::Error)]
pub enum GradCheckError {
    /// The function under test or a tensor operation of the checker failed.
    #[error("gradient check: evaluating the function failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// The function's output changed shape when an input was perturbed.
    #[error("gradient check: output shape changed from {first:?} to {now:?} under perturbation")]
    OutputShapeChanged { first: Vec<usize>, now: Vec<usize> },
    /// No inputs were given.
    #[error("gradient check: no input tensors given")]
    NoInputs,
    /// Some analytic gradients disagree with the finite differences.
    #[error("gradient check failed:\n{0}")]
    Mismatch(GradReport),
}

/// One checked element: where it is and both gradients.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementCheck {
    /// Index into the flattened input.
    pub flat_index: usize,
    /// Multi-dimensional index into the input.
    pub position: Vec<usize>,
    /// Value of the input element.
    pub value: f64,
    pub analytic: f64,
    pub numeric: f64,
}

impl ElementCheck {
    pub fn abs_err(&self) -> f64 {
        (self.analytic - self.numeric).abs()
    }
    /// Relative error `|a − n| / max(|a|, |n|)` (0 where both are 0).
    pub fn rel_err(&self) -> f64 {
        let scale = self.analytic.abs().max(self.numeric.abs());
        if scale == 0.0 {
            0.0
        } else {
            self.abs_err() / scale
        }
    }
    /// The error the tolerance is compared with: `|a − n| / max(1, |a|, |n|)`, NaN-safe (a
    /// non-finite gradient is an infinite error).
    pub fn scaled_err(&self) -> f64 {
        let scale = 1f64.max(self.analytic.abs()).max(self.numeric.abs());
        let e = self.abs_err() / scale;
        if e.is_finite() {
            e
        } else {
            f64::INFINITY
        }
    }
}

/// The result for one input tensor.
#[derive(Clone, Debug)]
pub struct InputReport {
    /// Position of the input in the `inputs` slice.
    pub input: usize,
    pub shape: Vec<usize>,
    /// Number of elements compared.
    pub checked: usize,
    /// Elements whose scaled error exceeded the tolerance.
    pub failed: usize,
    pub max_abs_err: f64,
    pub max_rel_err: f64,
    /// The element with the largest scaled error, if any element was checked.
    pub worst: Option<ElementCheck>,
    /// Up to [`GradCheck::MAX_LISTED`] failing elements, in index order.
    pub failures: Vec<ElementCheck>,
}

/// Results of a gradient check for all inputs.
#[derive(Clone, Debug)]
pub struct GradReport {
    pub eps: f64,
    pub tol: f64,
    pub inputs: Vec<InputReport>,
}

impl GradReport {
    /// True when every checked element of every input is within tolerance.
    pub fn passed(&self) -> bool {
        self.inputs.iter().all(|r| r.failed == 0)
    }

    /// `Ok` when passed, otherwise `Err(GradCheckError::Mismatch)` whose message lists the worst
    /// and the first failing elements of each input.
    pub fn ensure(&self) -> Result<(), GradCheckError> {
        if self.passed() {
            Ok(())
        } else {
            Err(GradCheckError::Mismatch(self.clone()))
        }
    }

    /// Largest absolute error over all inputs.
    pub fn max_abs_err(&self) -> f64 {
        self.inputs
            .iter()
            .map(|r| r.max_abs_err)
            .fold(0.0, f64::max)
    }

    /// Largest relative error over all inputs.
    pub fn max_rel_err(&self) -> f64 {
        self.inputs
            .iter()
            .map(|r| r.max_rel_err)
            .fold(0.0, f64::max)
    }
}

fn fmt_element(f: &mut fmt::Formatter<'_>, e: &ElementCheck) -> fmt::Result {
    write!(
        f,
        "at {:?} (x = {:.6e}): analytic {:.9e}, numeric {:.9e}, abs err {:.3e}, rel err {:.3e}",
        e.position,
        e.value,
        e.analytic,
        e.numeric,
        e.abs_err(),
        e.rel_err()
    )
}

impl fmt::Display for GradReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let verdict = if self.passed() { "passed" } else { "FAILED" };
        writeln!(
            f,
            "gradient check {verdict} (eps {:e}, tol {:e})",
            self.eps, self.tol
        )?;
        for r in &self.inputs {
            writeln!(
                f,
                "  input {} {:?}: {} of {} checked elements failed; max abs err {:.3e}, max rel err {:.3e}",
                r.input, r.shape, r.failed, r.checked, r.max_abs_err, r.max_rel_err
            )?;
            if let Some(w) = &r.worst {
                write!(f, "    worst ")?;
                fmt_element(f, w)?;
                writeln!(f)?;
            }
            for e in &r.failures {
                write!(f, "    failed ")?;
                fmt_element(f, e)?;
                writeln!(f)?;
            }
        }
        Ok(())
    }
}

/// Options of a gradient check; [`check_gradient`] is the common case.
#[derive(Clone, Debug)]
pub struct GradCheck {
    /// Finite-difference step.
    pub eps: f64,
    /// Tolerance on `|a − n| / max(1, |a|, |n|)`.
    pub tol: f64,
    /// Check at most this many elements per input (a seeded random subset); `None`: all.
    pub max_elements: Option<usize>,
    /// Seed of the output weights and of the element subset.
    pub seed: u64,
}

impl GradCheck {
    /// Failing elements listed per input in the report.
    pub const MAX_LISTED: usize = 8;

    /// Checks every element with seed 0.
    pub fn new(eps: f64, tol: f64) -> Self {
        GradCheck {
            eps,
            tol,
            max_elements: None,
            seed: 0,
        }
    }

    /// Checks a random subset of at most `n` elements of each input.
    pub fn max_elements(mut self, n: usize) -> Self {
        self.max_elements = Some(n);
        self
    }

    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Runs the check of `f` at `inputs` (converted to f64 first; `f` must accept f64 tensors).
    /// Returns the report whether or not it passed; call [`GradReport::ensure`] to turn a failure
    /// into an error.
    pub fn run<F>(&self, f: F, inputs: &[Tensor]) -> Result<GradReport, GradCheckError>
    where
        F: Fn(&[Tensor]) -> candle_core::Result<Tensor>,
    {
        if inputs.is_empty() {
            return Err(GradCheckError::NoInputs);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let values: Vec<Tensor> = inputs
            .iter()
            .map(|t| t.to_dtype(DType::F64))
            .collect::<candle_core::Result<_>>()?;
        let vars: Vec<Var> = values
            .iter()
            .map(Var::from_tensor)
            .collect::<candle_core::Result<_>>()?;
        let var_tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();

        let out = f(&var_tensors)?.to_dtype(DType::F64)?;
        let out_shape = out.dims().to_vec();
        let weights: Vec<f64> = (0..out.elem_count())
            .map(|_| rng.gen_range(-1.0..1.0))
            .collect();
        let weights = Tensor::from_vec(weights, out.shape(), out.device())?;
        let grads = (&out * &weights)?.sum_all()?.backward()?;

        let objective = |xs: &[Tensor]| -> Result<f64, GradCheckError> {
            let y = f(xs)?.to_dtype(DType::F64)?;
            if y.dims() != out_shape.as_slice() {
                return Err(GradCheckError::OutputShapeChanged {
                    first: out_shape.clone(),
                    now: y.dims().to_vec(),
                });
            }
            Ok((&y * &weights)?.sum_all()?.to_scalar::<f64>()?)
        };

        let mut reports = Vec::with_capacity(inputs.len());
        for (k, var) in vars.iter().enumerate() {
            let shape = values[k].dims().to_vec();
            let n = values[k].elem_count();
            let analytic: Vec<f64> = match grads.get(var.as_tensor()) {
                Some(g) => g.flatten_all()?.to_vec1()?,
                None => vec![0.0; n],
            };
            let base: Vec<f64> = values[k].flatten_all()?.to_vec1()?;
            let indices: Vec<usize> = match self.max_elements {
                Some(m) if m < n => {
                    let mut v = rand::seq::index::sample(&mut rng, n, m).into_vec();
                    v.sort_unstable();
                    v
                }
                _ => (0..n).collect(),
            };
            let mut xs = values.clone();
            let mut perturbed = |i: usize, delta: f64| -> Result<f64, GradCheckError> {
                let mut data = base.clone();
                data[i] += delta;
                xs[k] = Tensor::from_vec(data, values[k].shape(), values[k].device())?;
                objective(&xs)
            };
            let mut report = InputReport {
                input: k,
                shape: shape.clone(),
                checked: indices.len(),
                failed: 0,
                max_abs_err: 0.0,
                max_rel_err: 0.0,
                worst: None,
                failures: Vec::new(),
            };
            for &i in &indices {
                let numeric =
                    (perturbed(i, self.eps)? - perturbed(i, -self.eps)?) / (2.0 * self.eps);
                let e = ElementCheck {
                    flat_index: i,
                    position: unflatten(i, &shape),
                    value: base[i],
                    analytic: analytic[i],
                    numeric,
                };
                report.max_abs_err = report.max_abs_err.max(nan_as_inf(e.abs_err()));
                report.max_rel_err = report.max_rel_err.max(nan_as_inf(e.rel_err()));
                let worse = report
                    .worst
                    .as_ref()
                    .is_none_or(|w| e.scaled_err() > w.scaled_err());
                if e.scaled_err() > self.tol {
                    report.failed += 1;
                    if report.failures.len() < Self::MAX_LISTED {
                        report.failures.push(e.clone());
                    }
                }
                if worse {
                    report.worst = Some(e);
                }
            }
            reports.push(report);
        }
        Ok(GradReport {
            eps: self.eps,
            tol: self.tol,
            inputs: reports,
        })
    }
}

fn nan_as_inf(x: f64) -> f64 {
    if x.is_nan() {
        f64::INFINITY
    } else {
        x
    }
}

fn unflatten(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut pos = vec![0; shape.len()];
    for (p, &d) in pos.iter_mut().zip(shape).rev() {
        *p = i % d;
        i /= d;
    }
    pos
}

/// Checks the gradient of `f` w.r.t. every element of every input (in f64) against central
/// differences with step `eps`; see the module docs for the criterion. Returns the report;
/// `check_gradient(..)?.ensure()?` fails with a message naming the worst elements.
///
/// The checked scalar is `L = Σ f(inputs) ⊙ R` with `R` fixed random weights (seeded), so every
/// output element matters and errors cannot cancel out. Analytic gradients come from candle's
/// `backward`; numeric ones from central differences `(L(x + ε e_i) − L(x − ε e_i)) / 2ε`.
/// An element passes when `|analytic − numeric| ≤ tol · max(1, |analytic|, |numeric|)`.
///
/// ```no_run
/// use mdd_common::gradcheck::check_gradient;
/// # fn demo(a: candle_core::Tensor, b: candle_core::Tensor) -> Result<(), Box<dyn std::error::Error>> {
/// let report = check_gradient(|x| x[0].mul(&x[1])?.exp(), &[a, b], 1e-6, 1e-6)?;
/// report.ensure()?; // Err with the worst elements named when it fails
/// # Ok(()) }
/// ```
pub fn check_gradient<F>(
    f: F,
    inputs: &[Tensor],
    eps: f64,
    tol: f64,
) -> Result<GradReport, GradCheckError>
where
    F: Fn(&[Tensor]) -> candle_core::Result<Tensor>,
{
    GradCheck::new(eps, tol).run(f, inputs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn input() -> candle_core::Result<Tensor> {
        Tensor::from_vec(
            vec![0.3f32, -1.2, 0.7, 2.0, -0.1, 0.05],
            (2, 3),
            &Device::Cpu,
        )
    }

    #[test]
    fn correct_gradient_passes() -> Result<(), GradCheckError> {
        let y = Tensor::from_vec(vec![1.0f64, -2.0, 0.5], 3, &Device::Cpu)?;
        let report = check_gradient(
            |x| x[0].broadcast_mul(&x[1])?.tanh()?.sqr(),
            &[input()?, y],
            1e-6,
            1e-7,
        )?;
        report.ensure()?;
        assert_eq!(report.inputs.len(), 2);
        assert_eq!(report.inputs[0].checked, 6);
        assert_eq!(report.inputs[1].checked, 3);
        assert!(report.max_abs_err() < 1e-8);
        Ok(())
    }

    #[test]
    fn wrong_gradient_fails_naming_the_element() -> Result<(), GradCheckError> {
        // d(x·detach(x))/dx is reported as x by backward, the truth is 2x.
        let report = check_gradient(|x| x[0].mul(&x[0].detach()), &[input()?], 1e-6, 1e-6)?;
        assert!(!report.passed());
        assert_eq!(report.inputs[0].failed, 6);
        let worst = report.inputs[0]
            .worst
            .clone()
            .expect("elements were checked");
        assert_eq!(worst.position, vec![1, 0]); // x = 2.0, the largest error
        assert!((worst.numeric - 2.0 * worst.analytic).abs() < 1e-6);
        let message = report.ensure().expect_err("must fail").to_string();
        assert!(
            message.contains("FAILED") && message.contains("[1, 0]"),
            "{message}"
        );
        Ok(())
    }

    #[test]
    fn unused_input_has_zero_gradient() -> Result<(), GradCheckError> {
        let unused = Tensor::ones(4, DType::F64, &Device::Cpu)?;
        let report = check_gradient(|x| x[0].exp(), &[input()?, unused], 1e-6, 1e-7)?;
        report.ensure()?;
        assert_eq!(report.inputs[1].max_abs_err, 0.0);
        Ok(())
    }

    #[test]
    fn subset_checks_at_most_n_elements() -> Result<(), GradCheckError> {
        let x = Tensor::arange(0.0f64, 100.0, &Device::Cpu)?.affine(0.01, 0.0)?;
        let report = GradCheck::new(1e-6, 1e-7)
            .max_elements(10)
            .seed(3)
            .run(|x| x[0].sin(), &[x])?;
        report.ensure()?;
        assert_eq!(report.inputs[0].checked, 10);
        Ok(())
    }

    #[test]
    fn shape_changing_function_is_an_error() -> Result<(), GradCheckError> {
        use std::cell::Cell;
        let calls = Cell::new(0);
        let result = check_gradient(
            |x| {
                calls.set(calls.get() + 1);
                if calls.get() == 1 {
                    Ok(x[0].clone())
                } else {
                    x[0].sum_all()
                }
            },
            &[input()?],
            1e-6,
            1e-7,
        );
        assert!(matches!(
            result,
            Err(GradCheckError::OutputShapeChanged { .. })
        ));
        Ok(())
    }

    #[test]
    fn unflatten_is_row_major() {
        assert_eq!(unflatten(7, &[2, 3, 2]), vec![1, 0, 1]);
        assert_eq!(unflatten(0, &[4]), vec![0]);
    }
}
