//! A map on its way to the exchange: from the device where it was computed to the host, in the wire's
//! precision.
//!
//! The exchange sends f16. On a GPU the f32 → f16 rounding runs on the device, so the device-to-host copy
//! moves half the bytes and the host does no narrowing of its own; the halves are then widened on the host,
//! exactly (every f16 is an f32), and the wire codec's rounding of them changes nothing. On the CPU the map is
//! read as it is and the codec rounds it (with the CPU's own f16 instructions).

use candle_core::{DType, Tensor};
use half::slice::HalfFloatSliceExt;

/// The values of `t` (any shape, row-major) on the host, as the exchange will send them.
pub fn map_to_host(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    let t = t.detach();
    if t.device().is_cpu() {
        return t.flatten_all()?.to_vec1();
    }
    halves_to_host(&t)
}

/// The device-side path of [`map_to_host`] on any device: rounded to f16 where `t` lives, copied, widened.
pub(crate) fn halves_to_host(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    let halves: Vec<half::f16> = t.flatten_all()?.to_dtype(DType::F16)?.to_vec1()?;
    let mut out = vec![0f32; halves.len()];
    halves.convert_to_f32_slice(&mut out);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Values around every rounding case: ties, subnormals, beyond f16's range, signs.
    fn awkward() -> Vec<f32> {
        let mut v: Vec<f32> = (0..4096)
            .map(|i| ((i as f32) * 0.618_034).sin() * 10f32.powi(i % 9 - 4))
            .collect();
        v.extend([
            1.0 + f32::EPSILON,
            1.000_488_3, // halfway between two f16 values above 1
            6.1e-5,
            5.96e-8,
            65504.0,
            65520.0,
            -80.0,
            0.0,
        ]);
        v
    }

    #[test]
    fn the_device_path_rounds_as_the_host_codec_does() {
        let v = awkward();
        let t = Tensor::from_vec(v.clone(), (4, v.len() / 4), &Device::Cpu).unwrap();
        let device_path = halves_to_host(&t).unwrap();
        let host_codec: Vec<f32> = v.iter().map(|&x| half::f16::from_f32(x).to_f32()).collect();
        assert_eq!(device_path.len(), host_codec.len());
        for (i, (a, b)) in device_path.iter().zip(&host_codec).enumerate() {
            assert!(
                a.to_bits() == b.to_bits(),
                "value {i} ({}): {a} vs {b}",
                v[i]
            );
        }
        // Rounding the widened halves again is exact: the wire gets the same bytes either way.
        for a in &device_path {
            assert_eq!(half::f16::from_f32(*a).to_f32().to_bits(), a.to_bits());
        }
    }

    #[test]
    fn on_the_cpu_the_map_is_read_unrounded() {
        let v = awkward();
        let t = Tensor::from_vec(v.clone(), v.len(), &Device::Cpu).unwrap();
        assert_eq!(map_to_host(&t).unwrap(), v);
    }
}
