//! Every convolution shape of DepthNet (ResNet18 encoder, Monodepth2 decoder) at 640x192, timed alone
//! through `ops::conv2d`: forward, and forward + backward (input, weight and bias gradients; none for the
//! image), median of 5 after a warm-up. `bench/conv_layers.py` is its PyTorch twin; the `count` column is
//! how often the shape occurs in one DepthNet with both decoders.
//!
//!     cargo build --release --workspace --examples
//!     RAYON_NUM_THREADS=2 [B=1] [LAYER=disp0] target/release/examples/conv_layers
use candle_core::{Device, Tensor, Var};
use mdd_common::ops::{conv2d, ConvSpec};
use std::time::Instant;

/// name, ci, co, h, w, kernel, stride, pad, reflect, elu, count in one DepthNet with both decoders.
type Layer = (
    &'static str,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    bool,
    bool,
    usize,
);

fn main() -> candle_core::Result<()> {
    // The worker's allocator settings: freed blocks are reused, not page-faulted in again.
    mdd_common::allocator::keep_freed_memory();
    let b: usize = std::env::var("B")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let layers: &[Layer] = &[
        ("enc.conv1", 3, 64, 192, 640, 7, 2, 3, false, false, 1),
        ("enc.l1", 64, 64, 48, 160, 3, 1, 1, false, false, 4),
        ("enc.l2s2", 64, 128, 48, 160, 3, 2, 1, false, false, 1),
        ("enc.l2", 128, 128, 24, 80, 3, 1, 1, false, false, 3),
        ("enc.l3s2", 128, 256, 24, 80, 3, 2, 1, false, false, 1),
        ("enc.l3", 256, 256, 12, 40, 3, 1, 1, false, false, 3),
        ("enc.l4s2", 256, 512, 12, 40, 3, 2, 1, false, false, 1),
        ("enc.l4", 512, 512, 6, 20, 3, 1, 1, false, false, 3),
        ("dec4.0", 512, 256, 6, 20, 3, 1, 1, true, true, 2),
        ("dec4.1", 512, 256, 12, 40, 3, 1, 1, true, true, 2),
        ("dec3.0", 256, 128, 12, 40, 3, 1, 1, true, true, 2),
        ("dec3.1", 256, 128, 24, 80, 3, 1, 1, true, true, 2),
        ("dec2.0", 128, 64, 24, 80, 3, 1, 1, true, true, 2),
        ("dec2.1", 128, 64, 48, 160, 3, 1, 1, true, true, 2),
        ("dec1.0", 64, 32, 48, 160, 3, 1, 1, true, true, 2),
        ("dec1.1", 96, 32, 96, 320, 3, 1, 1, true, true, 2),
        ("dec0.0", 32, 16, 96, 320, 3, 1, 1, true, true, 2),
        ("dec0.1", 16, 16, 192, 640, 3, 1, 1, true, true, 2),
        ("disp0", 16, 1, 192, 640, 3, 1, 1, true, false, 2),
        ("disp1", 32, 1, 96, 320, 3, 1, 1, true, false, 2),
        ("disp2", 64, 1, 48, 160, 3, 1, 1, true, false, 2),
        ("disp3", 128, 1, 24, 80, 3, 1, 1, true, false, 2),
    ];
    let dev = Device::Cpu;
    let iters = 5;
    let (mut tf, mut tb) = (0.0, 0.0);
    println!("layer\tfwd_ms\tfwd+bwd_ms\tcount");
    let only = std::env::var("LAYER").ok();
    for &(name, ci, co, h, w, k, s, p, refl, elu, n) in layers {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, ci, h, w), &dev)?)?;
        let wt = Var::from_tensor(&Tensor::randn(0f32, 0.05, (co, ci, k, k), &dev)?)?;
        let bias = Var::from_tensor(&Tensor::zeros(co, candle_core::DType::F32, &dev)?)?;
        let mut spec = if refl {
            ConvSpec::reflect(p)
        } else {
            ConvSpec::zeros(s, p)
        };
        if elu {
            spec = spec.with_elu();
        }
        // The image needs no gradient, as in the networks.
        let xin = if name == "enc.conv1" {
            x.as_tensor().detach()
        } else {
            x.as_tensor().clone()
        };
        let run = |bwd: bool| -> candle_core::Result<f64> {
            let mut ts = vec![];
            for _ in 0..=iters {
                let t0 = Instant::now();
                let y = conv2d(&xin, wt.as_tensor(), Some(bias.as_tensor()), spec)?;
                if bwd {
                    y.sum_all()?.backward()?;
                }
                ts.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            ts.remove(0);
            ts.sort_by(f64::total_cmp);
            Ok(ts[ts.len() / 2])
        };
        let f = run(false)?;
        let fb = run(true)?;
        tf += f * n as f64;
        tb += fb * n as f64;
        println!("{name}\t{f:.2}\t{fb:.2}\t{n}");
    }
    println!("total\t{tf:.1}\t{tb:.1}");
    Ok(())
}
