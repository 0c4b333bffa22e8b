//! Times bilinear sampling at 12×3×192×640 (the unsupervised step's 12 full-resolution warps in
//! one call): forward, and forward + backward w.r.t. coordinates only (the training case: the
//! source image is data) and w.r.t. both inputs, for the custom op and the composite.
//!
//! `cargo run --release -p mdd-common --example grid_sample_timing [repeats]`

use candle_core::{Device, Tensor, Var};
use common::ops::{sample_bilinear_composite, sample_bilinear_custom};
use std::time::Instant;

type Sampler = fn(&Tensor, &Tensor) -> candle_core::Result<Tensor>;

fn median_ms(
    mut f: impl FnMut() -> candle_core::Result<()>,
    repeats: usize,
) -> candle_core::Result<f64> {
    f()?; // warm-up
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

fn main() -> candle_core::Result<()> {
    let repeats: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let (b, c, h, w) = (12, 3, 192, 640);
    let dev = Device::Cpu;
    let img = Tensor::rand(0f32, 1f32, (b, c, h, w), &dev)?;
    // A plausible warp: identity plus a smooth shift of a few pixels, some samples clamped.
    let xs = Tensor::arange(0u32, w as u32, &dev)?.to_dtype(candle_core::DType::F32)?;
    let ys = Tensor::arange(0u32, h as u32, &dev)?.to_dtype(candle_core::DType::F32)?;
    let u = xs.reshape((1, 1, w, 1))?.broadcast_as((b, h, w, 1))?;
    let v = ys.reshape((1, h, 1, 1))?.broadcast_as((b, h, w, 1))?;
    let noise = Tensor::rand(-3f32, 3f32, (b, h, w, 2), &dev)?;
    let pix = (Tensor::cat(&[u, v], 3)? + noise)?;
    let img_var = Var::from_tensor(&img)?;
    let pix_var = Var::from_tensor(&pix)?;
    println!(
        "bilinear sampling {b}x{c}x{h}x{w}, grid {b}x{h}x{w}, {} threads, median of {repeats}",
        rayon::current_num_threads()
    );
    let samplers: [(&str, Sampler); 2] = [
        ("custom op", sample_bilinear_custom),
        ("composite", sample_bilinear_composite),
    ];
    for (name, f) in samplers {
        let fwd = median_ms(|| f(&img, &pix).map(|_| ()), repeats)?;
        let bwd_pix = median_ms(
            || {
                let out = f(&img, pix_var.as_tensor())?;
                out.sum_all()?.backward().map(|_| ())
            },
            repeats,
        )?;
        let bwd_both = median_ms(
            || {
                let out = f(img_var.as_tensor(), pix_var.as_tensor())?;
                out.sum_all()?.backward().map(|_| ())
            },
            repeats,
        )?;
        println!(
            "{name:>10}: forward {fwd:7.1} ms | fwd+bwd (coords) {bwd_pix:7.1} ms | fwd+bwd (image and coords) {bwd_both:7.1} ms"
        );
    }
    Ok(())
}
