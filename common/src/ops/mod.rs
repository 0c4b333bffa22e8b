//! Differentiable tensor ops that candle 0.11.1 lacks or gets wrong.
//!
//! Each op here is built so that `Tensor::backward` gives a correct gradient, and each has a
//! finite-difference gradient test (see `common/tests/ops_*.rs`):
//!
//! * [`sample_bilinear`]: bilinear sampling at pixel coordinates with border padding (the
//!   warping of the photometric loss), a custom op with a hand-written CPU forward and backward,
//!   and [`sample_bilinear_composite`], the same function built from candle ops (test oracle and
//!   fallback on non-CPU devices).
//! * [`conv2d`]: the networks' convolution (zero or reflection padding, bias, fused ELU), a
//!   custom op with im2col + GEMM kernels on the CPU (direct AVX2 kernels for the shallow 3×3
//!   layers in f32) and [`conv2d_composite`] (candle's `conv2d`) as its oracle and fallback.
//! * [`batch_norm_train`] / [`batch_norm_eval`]: `BatchNorm2d` (optionally fused with ReLU), a
//!   custom op with a hand-written backward on the CPU, [`batch_norm_train_composite`] as oracle.
//! * [`conv2d_batch_norm_train`]: the encoder's convolution and train-mode BatchNorm2d (+ ReLU) as
//!   one custom op on the CPU (the convolution's output is then no node of candle's graph), with
//!   the two ops as its oracle and fallback.
//! * [`reflect_pad2d`]: PyTorch `ReflectionPad2d`.
//! * [`box_filter3x3`]: the 3×3 stride-1 mean without padding (`AvgPool2d(3, 1)`), and
//!   [`reflect_mean3x3`], SSIM's local mean (reflection pad by 1, then the 3×3 mean) fused into a
//!   custom op on the CPU.
//! * [`resize_bilinear`]: bilinear resize with `align_corners = false` (PyTorch
//!   `F.interpolate(mode="bilinear")`), and [`upsample_nearest2x`].
//! * [`upsample2x_concat`]: the decoder's nearest ×2 upsampling fused with its skip concatenation,
//!   a custom op on the CPU with [`upsample2x_concat_composite`] as oracle and fallback, and
//!   [`upsample2x_concat_conv2d`], the same joined with the next [`conv2d`] into one op (the joined
//!   input is then no node of candle's graph).
//! * [`photometric_error_fused`]: Monodepth2's photometric error (SSIM + L1, channel mean) as one
//!   custom op with a hand-written backward; `losses::photometric_error_composite` is its oracle.
//! * [`max_pool3x3_s2`]: torchvision ResNet's 3×3 / stride 2 / padding 1 max-pool, a custom op
//!   on the CPU, with [`max_pool3x3_s2_composite`] (strided views + `maximum`) as its oracle and
//!   fallback.
//! * [`add_relu`]: the ResNet block's residual join `relu(y + skip)` as one custom op on the CPU,
//!   with [`add_relu_composite`] (candle's `add` and `relu`) as its oracle and fallback.
//! * [`adam_update_in_place`]: Adam's update of one parameter as in-place passes over its data
//!   (not differentiable: the optimiser's step), with `optim::composite_update` as its oracle.

mod adam_update;
mod add_relu;
mod batch_norm;
mod batch_norm_cpu;
mod box_filter;
mod conv2d;
mod conv2d_cpu;
mod conv2d_direct;
mod conv_batch_norm;
mod cpu_kernel;
mod elu_cpu;
mod error;
mod gemm;
mod grid_sample;
mod grid_sample_composite;
mod grid_sample_cpu;
mod max_pool;
mod max_pool_cpu;
mod out_buffer;
mod photometric;
mod photometric_cpu;
mod reflect_mean;
mod reflect_mean_cpu;
mod reflect_pad;
mod resize;
mod upsample_concat;
mod upsample_concat_conv;
mod upsample_concat_cpu;

pub use adam_update::{adam_in_place_available, adam_update_in_place, AdamCoefficients};
pub use add_relu::{add_relu, add_relu_composite};
pub use batch_norm::{
    batch_norm_eval, batch_norm_eval_composite, batch_norm_train, batch_norm_train_composite,
    BatchStats,
};
pub use box_filter::box_filter3x3;
pub use conv2d::{conv2d, conv2d_composite, ConvSpec, Padding};
pub use conv_batch_norm::conv2d_batch_norm_train;
pub use error::OpsError;
pub use grid_sample::{sample_bilinear, sample_bilinear_custom};
pub use grid_sample_composite::sample_bilinear_composite;
pub use max_pool::{max_pool3x3_s2, max_pool3x3_s2_composite};
pub use photometric::{photometric_error_fused, photometric_fused_available};
pub use reflect_mean::reflect_mean3x3;
pub use reflect_pad::reflect_pad2d;
pub use resize::{interpolation_matrix, resize_bilinear, upsample_nearest2x};
pub use upsample_concat::{upsample2x_concat, upsample2x_concat_composite};
pub use upsample_concat_conv::upsample2x_concat_conv2d;
