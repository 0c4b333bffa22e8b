//! Plain float image, depth map and instance mask types (row-major, no tensors).

/// A CHW float image; for RGB images `c == 3` and values are in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub data: Vec<f32>,
}

/// A depth map in metres; `0.0` means "no value".
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub h: usize,
    pub w: usize,
    pub data: Vec<f32>,
}

/// An instance mask: `0` is background, any other value is an instance id.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub h: usize,
    pub w: usize,
    pub data: Vec<u8>,
}

/// An 8-bit interleaved RGB image as a camera (or a PNG/JPEG file) delivers it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rgb8 {
    pub w: usize,
    pub h: usize,
    /// `h · w · 3` bytes, row-major, RGB.
    pub data: Vec<u8>,
}

impl Rgb8 {
    /// As a CHW float image in [0, 1].
    pub fn to_image(&self) -> Image {
        Image::from_rgb8(self.w, self.h, &self.data)
    }
}

/// Reverses every row of a row-major `h × w` plane in place.
fn flip_rows<T>(data: &mut [T], w: usize) {
    if w == 0 {
        return;
    }
    for row in data.chunks_exact_mut(w) {
        row.reverse();
    }
}

impl Image {
    pub fn zeros(c: usize, h: usize, w: usize) -> Self {
        Self {
            c,
            h,
            w,
            data: vec![0.0; c * h * w],
        }
    }

    /// Converts interleaved 8-bit RGB (`w·h·3` bytes, row-major) to CHW floats in [0, 1].
    pub fn from_rgb8(w: usize, h: usize, rgb: &[u8]) -> Self {
        debug_assert_eq!(rgb.len(), w * h * 3);
        let plane = w * h;
        let mut data = vec![0.0f32; 3 * plane];
        for (i, px) in rgb.chunks_exact(3).enumerate() {
            data[i] = px[0] as f32 / 255.0;
            data[plane + i] = px[1] as f32 / 255.0;
            data[2 * plane + i] = px[2] as f32 / 255.0;
        }
        Self { c: 3, h, w, data }
    }

    /// Interleaved 8-bit RGB, rounding and clamping each value (needs `c == 3`).
    pub fn to_rgb8(&self) -> Vec<u8> {
        assert_eq!(self.c, 3, "to_rgb8 needs a 3-channel image");
        let plane = self.w * self.h;
        let mut out = Vec::with_capacity(plane * 3);
        for i in 0..plane {
            for ch in 0..3 {
                let v = self.data[ch * plane + i];
                out.push((v.clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        }
        out
    }

    /// The value at channel `ch`, row `y`, column `x`.
    #[inline]
    pub fn at(&self, ch: usize, y: usize, x: usize) -> f32 {
        self.data[(ch * self.h + y) * self.w + x]
    }

    /// One channel as a row-major slice.
    pub fn channel(&self, ch: usize) -> &[f32] {
        let plane = self.h * self.w;
        &self.data[ch * plane..(ch + 1) * plane]
    }

    /// Mirrors the image left to right.
    pub fn flip_horizontal(&mut self) {
        flip_rows(&mut self.data, self.w);
    }
}

impl DepthMap {
    pub fn zeros(h: usize, w: usize) -> Self {
        Self {
            h,
            w,
            data: vec![0.0; h * w],
        }
    }

    #[inline]
    pub fn at(&self, y: usize, x: usize) -> f32 {
        self.data[y * self.w + x]
    }

    /// How many pixels hold a value (> 0).
    pub fn count_valid(&self) -> usize {
        self.data.iter().filter(|&&d| d > 0.0).count()
    }

    /// The fraction of pixels that hold a value.
    pub fn density(&self) -> f64 {
        if self.data.is_empty() {
            0.0
        } else {
            self.count_valid() as f64 / self.data.len() as f64
        }
    }

    /// Mirrors the map left to right.
    pub fn flip_horizontal(&mut self) {
        flip_rows(&mut self.data, self.w);
    }

    /// Rounds every value to the 1/256 m steps of a KITTI uint16 depth PNG (values that do not
    /// fit, above 65535/256 m, become 0 = invalid, as in the PNG).
    pub fn quantized_to_png_steps(&self) -> DepthMap {
        let data = self
            .data
            .iter()
            .map(|&d| f32::from(depth_to_png_value(d)) / 256.0)
            .collect();
        DepthMap {
            h: self.h,
            w: self.w,
            data,
        }
    }
}

/// A depth in metres as a KITTI uint16 PNG value (`round(d·256)`, 0 = invalid or too far).
pub fn depth_to_png_value(d: f32) -> u16 {
    if d.is_nan() || d <= 0.0 {
        return 0;
    }
    let v = (f64::from(d) * 256.0).round();
    if v > f64::from(u16::MAX) {
        0
    } else {
        v as u16
    }
}

impl Mask {
    pub fn zeros(h: usize, w: usize) -> Self {
        Self {
            h,
            w,
            data: vec![0; h * w],
        }
    }

    #[inline]
    pub fn at(&self, y: usize, x: usize) -> u8 {
        self.data[y * self.w + x]
    }

    /// Mirrors the mask left to right.
    pub fn flip_horizontal(&mut self) {
        flip_rows(&mut self.data, self.w);
    }
}
