//! Diagnostics of the distillation weights, without gradient: how many pixels the term effectively
//! averages over, and how much of its weight sits where the teacher had no depth signal of its own.

use candle_core::{DType, Result, Tensor};

/// What the weights of one distillation term look like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeightStats {
    /// The effective sample size (Σw)²/Σw² as a fraction of the pixel count: 1 when every pixel weighs
    /// the same, 1/N when one pixel holds all the weight; 0 when there is no weight at all.
    pub ess: f64,
    /// Σ w over the pixels where the teacher had no signal, over Σ w (0 when there is no weight);
    /// `None` without a signal mask.
    pub nosignal: Option<f64>,
}

/// The statistics of `weight` ([B, 1, H, W], non-negative); `signal` is 1 where the teacher had a depth
/// signal, 0 where not.
pub fn weight_stats(weight: &Tensor, signal: Option<&Tensor>) -> Result<WeightStats> {
    let w: Vec<f64> = weight
        .detach()
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1()?;
    let n = w.len() as f64;
    let sum: f64 = w.iter().sum();
    let sq: f64 = w.iter().map(|v| v * v).sum();
    let ess = if sq > 0.0 && n > 0.0 {
        sum * sum / sq / n
    } else {
        0.0
    };
    let nosignal = match signal {
        Some(s) => {
            let s: Vec<f64> = s.detach().to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
            let off: f64 = w
                .iter()
                .zip(&s)
                .filter(|(_, &s)| s <= 0.5)
                .map(|(w, _)| w)
                .sum();
            Some(if sum > 0.0 { off / sum } else { 0.0 })
        }
        None => None,
    };
    Ok(WeightStats { ess, nosignal })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn hand_computed_statistics() {
        let dev = Device::Cpu;
        // w = [1, 1, 2, 0]: (Σw)² = 16, Σw² = 6, N = 4 → ESS 16/6/4 = 2/3.
        // No signal at pixels 2 and 3: (2 + 0)/4 = 0.5 of the weight.
        let w = Tensor::new(&[[[[1.0f32, 1.0], [2.0, 0.0]]]], &dev).unwrap();
        let signal = Tensor::new(&[[[[1.0f32, 1.0], [0.0, 0.0]]]], &dev).unwrap();
        let st = weight_stats(&w, Some(&signal)).unwrap();
        assert!((st.ess - 2.0 / 3.0).abs() < 1e-12, "{st:?}");
        assert_eq!(st.nosignal, Some(0.5));
        assert_eq!(weight_stats(&w, None).unwrap().nosignal, None);

        // Equal weights: ESS 1. One pixel with everything: ESS 1/N.
        let even = Tensor::ones((2, 1, 2, 3), DType::F32, &dev).unwrap();
        assert!((weight_stats(&even, None).unwrap().ess - 1.0).abs() < 1e-12);
        let one = Tensor::new(&[[[[0.0f32, 0.0], [300.0, 0.0]]]], &dev).unwrap();
        assert!((weight_stats(&one, None).unwrap().ess - 0.25).abs() < 1e-12);

        // The sky: weight 300 on 1 of 10 pixels without signal, 0.3 on the 9 textured ones:
        // Σw = 302.7, Σw² = 90000.81 → ESS = 302.7²/90000.81/10 ≈ 0.1018, 300/302.7 of it unsignalled.
        let mut v = vec![0.3f32; 10];
        v[0] = 300.0;
        let w = Tensor::from_vec(v, (1, 1, 2, 5), &dev).unwrap();
        let mut s = vec![1.0f32; 10];
        s[0] = 0.0;
        let signal = Tensor::from_vec(s, (1, 1, 2, 5), &dev).unwrap();
        let st = weight_stats(&w, Some(&signal)).unwrap();
        let (sum, sq) = (300.0 + 9.0 * 0.3f64, 300.0f64 * 300.0 + 9.0 * 0.09);
        assert!((st.ess - sum * sum / sq / 10.0).abs() < 1e-6, "{st:?}");
        assert!((st.nosignal.unwrap() - 300.0 / sum).abs() < 1e-6, "{st:?}");

        // No weight at all.
        let zero = Tensor::zeros((1, 1, 2, 2), DType::F32, &dev).unwrap();
        let st = weight_stats(&zero, Some(&signal.narrow(3, 0, 2).unwrap())).unwrap();
        assert_eq!((st.ess, st.nosignal), (0.0, Some(0.0)));
    }
}
