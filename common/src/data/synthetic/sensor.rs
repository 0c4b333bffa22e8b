//! What a real camera adds to the clean render: a per-view gain (auto-exposure differs between frames and
//! between the two cameras of the rig) and per-pixel Gaussian noise, both seeded per view so that the data
//! stay reproducible. Off (gain 1, no noise) unless the configuration asks.

use crate::data::image::Rgb8;

use super::texture::hash3;

/// One view's sensor: its gain and its noise's standard deviation (in [0, 1] units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensor {
    pub gain: f64,
    pub noise_std: f64,
    /// Seeds the view's noise field.
    pub seed: u64,
}

impl Sensor {
    /// The sensor of one view with a gain jitter of standard deviation `jitter` (a standard normal
    /// draw from `seed`, the gain clamped to [0.5, 1.5]) and noise of standard deviation `noise_std`.
    pub fn for_view(jitter: f64, noise_std: f64, seed: u64) -> Self {
        let gain = (1.0 + jitter * gaussian(u64::MAX, 0, seed)).clamp(0.5, 1.5);
        Self {
            gain,
            noise_std,
            seed,
        }
    }

    /// Whether applying it changes nothing.
    pub fn is_identity(&self) -> bool {
        self.gain == 1.0 && self.noise_std == 0.0
    }

    /// `value · gain + noise`, clamped and rounded back to 8 bits, for every channel of every pixel.
    pub fn apply(&self, img: &mut Rgb8) {
        if self.is_identity() {
            return;
        }
        for (i, px) in img.data.iter_mut().enumerate() {
            let noise = if self.noise_std > 0.0 {
                self.noise_std * gaussian(i as u64, 1, self.seed)
            } else {
                0.0
            };
            let v = f64::from(*px) / 255.0 * self.gain + noise;
            *px = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
}

/// A standard normal draw (Box–Muller over two hashed uniforms) for index `i` of stream `k`.
fn gaussian(i: u64, k: i64, seed: u64) -> f64 {
    let u1 = hash3(i as i64, k, 1, seed).max(1e-12);
    let u2 = hash3(i as i64, k, 2, seed);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_leaves_the_image_alone_and_noise_has_its_spread() {
        let mut img = Rgb8 {
            w: 100,
            h: 100,
            data: vec![128; 30_000],
        };
        let before = img.clone();
        Sensor::for_view(0.0, 0.0, 3).apply(&mut img);
        assert_eq!(img, before);

        // Noise of 0.02 (5.1 levels) around 128: the sample sd is within 5 % of it, the mean unbiased.
        Sensor::for_view(0.0, 0.02, 3).apply(&mut img);
        let n = img.data.len() as f64;
        let mean = img.data.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let sd = (img
            .data
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        assert!((mean - 128.0).abs() < 0.2, "{mean}");
        assert!((sd / (0.02 * 255.0) - 1.0).abs() < 0.05, "{sd}");

        // Same seed, same image; another seed, another.
        let mut again = before.clone();
        Sensor::for_view(0.0, 0.02, 3).apply(&mut again);
        assert_eq!(again, img);
        let mut other = before.clone();
        Sensor::for_view(0.0, 0.02, 4).apply(&mut other);
        assert_ne!(other, img);
    }

    #[test]
    fn gain_scales_and_differs_between_views() {
        let a = Sensor::for_view(0.05, 0.0, 1);
        let b = Sensor::for_view(0.05, 0.0, 2);
        assert_ne!(a.gain, b.gain);
        assert!((a.gain - 1.0).abs() < 0.3 && (b.gain - 1.0).abs() < 0.3);
        let mut img = Rgb8 {
            w: 2,
            h: 1,
            data: vec![100, 200, 50, 0, 255, 10],
        };
        let s = Sensor {
            gain: 1.1,
            noise_std: 0.0,
            seed: 0,
        };
        s.apply(&mut img);
        // 100·1.1 = 110, 200·1.1 = 220, 50·1.1 = 55, 0, 255·1.1 clamps to 255, 10·1.1 = 11.
        assert_eq!(img.data, vec![110, 220, 55, 0, 255, 11]);
    }
}
