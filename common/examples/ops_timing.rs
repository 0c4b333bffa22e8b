//! Times the custom ops against their candle composites at the sizes of a 640×192, batch-4 training
//! step; `cargo run --release -p mdd-common --example ops_timing [repeats] [filter]`.

use candle_core::{Device, Tensor, Var};
use mdd_common::ops::{
    box_filter3x3, max_pool3x3_s2, max_pool3x3_s2_composite, reflect_mean3x3, reflect_pad2d,
    resize_bilinear, sample_bilinear_composite, sample_bilinear_custom,
};
use std::time::Instant;

// What is timed: bilinear sampling at 12×3×192×640 (the unsupervised step's 12 full-resolution
// warps in one call), forward and forward + backward w.r.t. the coordinates only (the training
// case: the source image is data) and w.r.t. both inputs; the ResNet stem max-pool on 4×64×96×320,
// SSIM's reflection pad + 3×3 mean on 12×3×192×640 (composed and fused), and the bilinear
// upsampling of 4×1×24×80 disparities to 192×640, forward and fwd+bwd. The filter keeps the lines
// whose name contains it ("custom", "composite", "pool", ...).

type Sampler = fn(&Tensor, &Tensor) -> candle_core::Result<Tensor>;

/// CPU time (user + system, all threads) of this process in ms, from `/proc/self/stat` (Linux;
/// clock ticks of 10 ms). `None` elsewhere.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks * 10.0)
}

/// Median wall time in ms over `repeats` calls (after one warm-up), and the mean CPU time per
/// call (all threads): on a loaded machine the CPU time is the steadier number.
fn time_ms(
    mut f: impl FnMut() -> candle_core::Result<()>,
    repeats: usize,
) -> candle_core::Result<(f64, Option<f64>)> {
    f()?;
    let mut times = Vec::with_capacity(repeats);
    let cpu0 = process_cpu_ms();
    for _ in 0..repeats {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = cpu0
        .zip(process_cpu_ms())
        .map(|(a, b)| (b - a) / repeats as f64);
    times.sort_by(f64::total_cmp);
    Ok((times[times.len() / 2], cpu))
}

fn show((wall, cpu): (f64, Option<f64>)) -> String {
    match cpu {
        Some(cpu) => format!("{wall:7.1} ms (cpu {cpu:6.1} ms)"),
        None => format!("{wall:7.1} ms"),
    }
}

fn main() -> candle_core::Result<()> {
    let repeats: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    // Optional second argument: only the lines whose name contains it.
    let only = std::env::args().nth(2).unwrap_or_default();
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
        "bilinear sampling {b}x{c}x{h}x{w}, grid {b}x{h}x{w}, {} threads, wall: median of {repeats}, cpu: mean",
        rayon::current_num_threads()
    );
    let samplers: [(&str, Sampler); 2] = [
        ("custom op", sample_bilinear_custom),
        ("composite", sample_bilinear_composite),
    ];
    for (name, f) in samplers
        .into_iter()
        .filter(|(name, _)| name.contains(only.as_str()))
    {
        let fwd = time_ms(|| f(&img, &pix).map(|_| ()), repeats)?;
        let bwd_pix = time_ms(
            || {
                let out = f(&img, pix_var.as_tensor())?;
                out.sum_all()?.backward().map(|_| ())
            },
            repeats,
        )?;
        let bwd_both = time_ms(
            || {
                let out = f(img_var.as_tensor(), pix_var.as_tensor())?;
                out.sum_all()?.backward().map(|_| ())
            },
            repeats,
        )?;
        println!(
            "{name:>10}: forward {} | fwd+bwd (coords) {} | fwd+bwd (image and coords) {}",
            show(fwd),
            show(bwd_pix),
            show(bwd_both)
        );
    }
    layer_ops(repeats, &only)
}

/// Forward and forward + backward (w.r.t. the input) of a single-input op.
fn time_layer(
    name: &str,
    only: &str,
    x: &Tensor,
    f: impl Fn(&Tensor) -> candle_core::Result<Tensor>,
    repeats: usize,
) -> candle_core::Result<()> {
    if !name.contains(only) {
        return Ok(());
    }
    let var = Var::from_tensor(x)?;
    let fwd = time_ms(|| f(x).map(|_| ()), repeats)?;
    let both = time_ms(
        || f(var.as_tensor())?.sum_all()?.backward().map(|_| ()),
        repeats,
    )?;
    println!("{name:>28}: forward {} | fwd+bwd {}", show(fwd), show(both));
    Ok(())
}

fn layer_ops(repeats: usize, only: &str) -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let stem = Tensor::rand(-1f32, 1f32, (4, 64, 96, 320), &dev)?;
    time_layer("max-pool 4x64x96x320", only, &stem, max_pool3x3_s2, repeats)?;
    let pool = max_pool3x3_s2_composite;
    time_layer("max-pool composite", only, &stem, pool, repeats)?;
    let images = Tensor::rand(0f32, 1f32, (12, 3, 192, 640), &dev)?;
    let ssim_mean = |x: &Tensor| box_filter3x3(&reflect_pad2d(x, 1)?);
    time_layer("pad+mean 12x3x192x640", only, &images, ssim_mean, repeats)?;
    time_layer(
        "reflect_mean3x3 (fused)",
        only,
        &images,
        reflect_mean3x3,
        repeats,
    )?;
    let disp = Tensor::rand(0f32, 1f32, (4, 1, 24, 80), &dev)?;
    let up = |x: &Tensor| resize_bilinear(x, 192, 640);
    time_layer("resize 4x1x24x80 -> 192x640", only, &disp, up, repeats)?;
    Ok(())
}
