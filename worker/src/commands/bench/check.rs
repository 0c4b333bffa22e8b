//! `worker bench --check --device D`: every custom op, and two training steps of each branch, on `D` against
//! the CPU from the same inputs (the same seeded weights, the same batch), as relative errors against stated
//! tolerances. On a GPU the ops run as the model calls them, so their candle composites where the custom op
//! has no kernel for the device; with `--device cpu` the same comparisons run CPU against CPU.

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor, Var};
use mdd_common::data::Dataset;
use mdd_common::job::open_job_data;
use mdd_common::losses::photometric_error;
use mdd_common::ops::{
    batch_norm_eval, batch_norm_train, box_filter3x3, conv2d, max_pool3x3_s2, reflect_mean3x3,
    reflect_pad2d, resize_bilinear, sample_bilinear, upsample2x_concat, upsample_nearest2x,
    ConvSpec,
};
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;

/// Largest |device − cpu| over the largest |cpu| (f32 results, different summation orders and kernels).
pub const OP_TOLERANCE: f64 = 1e-3;
/// The same for a training step's losses (step 0: the same weights; step 1: after one Adam update each).
pub const STEP_TOLERANCE: f64 = 5e-3;

type Op = fn(&[Tensor]) -> candle_core::Result<Tensor>;

/// One op under test: its name, its input shapes (uniform in `range`), and the op.
struct Case {
    name: &'static str,
    inputs: Vec<(Vec<usize>, (f32, f32))>,
    op: Op,
}

fn cases() -> Vec<Case> {
    let img = |c: usize| (vec![2, c, 24, 40], (0.0, 1.0));
    vec![
        Case {
            name: "sample_bilinear",
            inputs: vec![img(3), (vec![2, 24, 40, 2], (-3.0, 42.0))],
            op: |t| sample_bilinear(&t[0], &t[1]),
        },
        Case {
            name: "conv2d 3x3 zeros",
            inputs: vec![
                img(8),
                (vec![16, 8, 3, 3], (-0.2, 0.2)),
                (vec![16], (-0.1, 0.1)),
            ],
            op: |t| conv2d(&t[0], &t[1], Some(&t[2]), ConvSpec::zeros(1, 1)),
        },
        Case {
            name: "conv2d 3x3 s2",
            inputs: vec![img(8), (vec![16, 8, 3, 3], (-0.2, 0.2))],
            op: |t| conv2d(&t[0], &t[1], None, ConvSpec::zeros(2, 1)),
        },
        Case {
            name: "conv2d reflect + elu",
            inputs: vec![
                img(8),
                (vec![4, 8, 3, 3], (-0.2, 0.2)),
                (vec![4], (-0.1, 0.1)),
            ],
            op: |t| conv2d(&t[0], &t[1], Some(&t[2]), ConvSpec::reflect(1).with_elu()),
        },
        Case {
            name: "batch_norm_train + relu",
            inputs: vec![img(8), (vec![8], (0.5, 1.5)), (vec![8], (-0.2, 0.2))],
            op: |t| Ok(batch_norm_train(&t[0], &t[1], &t[2], 1e-5, true)?.0),
        },
        Case {
            name: "batch_norm_eval",
            inputs: vec![
                img(8),
                (vec![8], (0.5, 1.5)),
                (vec![8], (-0.2, 0.2)),
                (vec![8], (0.3, 0.6)),
                (vec![8], (0.05, 0.2)),
            ],
            op: |t| batch_norm_eval(&t[0], &t[1], &t[2], &t[3], &t[4], 1e-5, false),
        },
        Case {
            name: "max_pool3x3_s2",
            inputs: vec![img(4)],
            op: |t| max_pool3x3_s2(&t[0]),
        },
        Case {
            name: "upsample2x_concat",
            inputs: vec![(vec![2, 4, 12, 20], (0.0, 1.0)), img(3)],
            op: |t| upsample2x_concat(&t[0], Some(&t[1])),
        },
        Case {
            name: "upsample_nearest2x",
            inputs: vec![(vec![2, 4, 12, 20], (0.0, 1.0))],
            op: |t| upsample_nearest2x(&t[0]),
        },
        Case {
            name: "resize_bilinear",
            inputs: vec![(vec![2, 1, 12, 20], (0.0, 1.0))],
            op: |t| resize_bilinear(&t[0], 24, 40),
        },
        Case {
            name: "reflect_pad2d",
            inputs: vec![img(3)],
            op: |t| reflect_pad2d(&t[0], 1),
        },
        Case {
            name: "box_filter3x3",
            inputs: vec![img(3)],
            op: |t| box_filter3x3(&t[0]),
        },
        Case {
            name: "reflect_mean3x3",
            inputs: vec![img(3)],
            op: |t| reflect_mean3x3(&t[0]),
        },
        Case {
            name: "photometric_error",
            inputs: vec![img(3), img(3)],
            op: |t| photometric_error(&t[0], &t[1], 0.85),
        },
    ]
}

/// A CPU tensor of `shape`, uniform in `[lo, hi)`, from a fixed xorshift stream (the check is reproducible).
fn uniform(shape: &[usize], lo: f32, hi: f32, state: &mut u64) -> candle_core::Result<Tensor> {
    let n = shape.iter().product();
    let data: Vec<f32> = (0..n)
        .map(|_| {
            *state ^= *state << 13;
            *state ^= *state >> 7;
            *state ^= *state << 17;
            lo + (hi - lo) * ((*state >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect();
    Tensor::from_vec(data, shape, &Device::Cpu)
}

/// max |a − b| / max(max |b|, 1e-12), `b` the CPU result.
fn rel_err(a: &Tensor, b: &Tensor) -> Result<f64> {
    anyhow::ensure!(
        a.dims() == b.dims(),
        "shapes {:?} and {:?}",
        a.dims(),
        b.dims()
    );
    let a = a.to_device(&Device::Cpu)?.to_dtype(DType::F64)?;
    let b = b.to_dtype(DType::F64)?;
    let diff = (a - &b)?.abs()?.max_all()?.to_scalar::<f64>()?;
    let scale = b.abs()?.max_all()?.to_scalar::<f64>()?;
    Ok(diff / scale.max(1e-12))
}

/// The op's output and the gradient of Σ output·r w.r.t. each input, on `dev`, from the CPU tensors given.
fn run_case(case: &Case, inputs: &[Tensor], r: &Tensor, dev: &Device) -> Result<Vec<Tensor>> {
    let vars = inputs
        .iter()
        .map(|t| Var::from_tensor(&t.to_device(dev)?))
        .collect::<candle_core::Result<Vec<_>>>()?;
    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let y = (case.op)(&ts)?;
    let loss = (&y * r.to_device(dev)?)?.sum_all()?;
    let grads = loss.backward()?;
    let mut out = vec![y];
    for v in &vars {
        out.push(
            grads
                .get(v.as_tensor())
                .cloned()
                .unwrap_or_else(|| v.as_tensor().zeros_like().expect("zeros")),
        );
    }
    dev.synchronize()?;
    Ok(out)
}

/// One line of the check's table.
fn line(what: &str, err: f64, tol: f64) -> bool {
    let ok = err.is_finite() && err <= tol;
    println!(
        "{:<40} {:>12.3e} {:>9.0e}  {}",
        what,
        err,
        tol,
        if ok { "ok" } else { "FAIL" }
    );
    ok
}

/// The training-step check's job: full-width networks on a small image, so the CPU side stays short.
fn step_spec() -> Result<JobSpec> {
    Ok(JobSpec::from_toml(
        "kind = \"mutual\"\n[dataset]\nwidth = 128\nheight = 64\ndrives = 1\nframes_per_drive = 8\n[schedule]\nbatch_size = 2\nmetrics_every = 1000000\n",
    )?)
}

pub fn run(dev: &Device, device_name: &str) -> Result<()> {
    println!("# mdd bench --check: {device_name} against cpu");
    println!(
        "{:<40} {:>12} {:>9}  result",
        "what", "max rel err", "tolerance"
    );
    let mut ok = true;
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for case in cases() {
        let inputs = case
            .inputs
            .iter()
            .map(|(shape, (lo, hi))| uniform(shape, *lo, *hi, &mut state))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let probe = (case.op)(&inputs)?;
        let r = uniform(probe.dims(), -1.0, 1.0, &mut state)?;
        let cpu = run_case(&case, &inputs, &r, &Device::Cpu)?;
        let other = run_case(&case, &inputs, &r, dev).with_context(|| case.name.to_string())?;
        let fwd = rel_err(&other[0], &cpu[0])?;
        ok &= line(&format!("{} forward", case.name), fwd, OP_TOLERANCE);
        let bwd = cpu[1..]
            .iter()
            .zip(&other[1..])
            .map(|(c, o)| rel_err(o, c))
            .try_fold(0f64, |m, e| e.map(|e| m.max(e)))?;
        ok &= line(&format!("{} backward", case.name), bwd, OP_TOLERANCE);
    }
    let spec = step_spec()?;
    for branch in [Branch::Sup, Branch::Unsup] {
        let data = open_job_data(&spec, branch).context("the check's synthetic data")?;
        let train: &dyn Dataset = &*data.train;
        let batch = (0..spec.schedule.batch_size)
            .map(|i| train.get(i % train.len()))
            .collect::<Result<Vec<_>, _>>()?;
        let mut cpu = BranchTrainer::new(&spec, branch, &Device::Cpu)?;
        let mut other = BranchTrainer::new(&spec, branch, dev)?;
        for step in 0..2u64 {
            let a = cpu.step(step, batch.clone(), None)?;
            let b = other.step(step, batch.clone(), None)?;
            let (ta, tb) = (a.losses["total"], b.losses["total"]);
            let err = (ta - tb).abs() / ta.abs().max(1e-12);
            ok &= line(
                &format!("{branch} step {step} total loss ({ta:.5})"),
                err,
                STEP_TOLERANCE,
            );
        }
    }
    anyhow::ensure!(
        ok,
        "{device_name} disagrees with the CPU beyond the tolerances above"
    );
    println!("# all within tolerance");
    Ok(())
}
