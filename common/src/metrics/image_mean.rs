//! The mean over images of per-image metrics (Monodepth2's `np.array(errors).mean(0)`): every image counts
//! once, whatever its number of valid pixels.

use std::marker::PhantomData;

use super::error::MetricsError;

/// Metrics of one image as a fixed list of values, so that they can be averaged over images.
pub trait PerImageMetrics<const N: usize>: Sized {
    /// What the mean is of, for the error when no image was added.
    const MEAN_OF: &'static str;
    fn to_array(&self) -> [f64; N];
    fn from_array(v: [f64; N]) -> Self;
}

/// Accumulates per-image metrics and gives their mean.
#[derive(Debug, Clone)]
pub struct ImageMean<M, const N: usize> {
    sums: [f64; N],
    count: usize,
    metrics: PhantomData<M>,
}

impl<M: PerImageMetrics<N>, const N: usize> Default for ImageMean<M, N> {
    fn default() -> Self {
        Self {
            sums: [0.0; N],
            count: 0,
            metrics: PhantomData,
        }
    }
}

impl<M: PerImageMetrics<N>, const N: usize> ImageMean<M, N> {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the metrics of one image.
    pub fn push(&mut self, m: &M) {
        for (s, v) in self.sums.iter_mut().zip(m.to_array()) {
            *s += v;
        }
        self.count += 1;
    }

    /// Number of images added.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The mean over the images added; an error if none was.
    pub fn mean(&self) -> Result<M, MetricsError> {
        if self.count == 0 {
            return Err(MetricsError::Empty { what: M::MEAN_OF });
        }
        let n = self.count as f64;
        Ok(M::from_array(self.sums.map(|s| s / n)))
    }
}
