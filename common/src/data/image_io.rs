//! Reading and writing images, KITTI uint16 depth PNGs and 8-bit instance-mask PNGs.
//!
//! Writers are deterministic (fixed PNG compression and filter settings), so the same pixels
//! always give the same bytes. Readers bound the file's size, and a file that is not an image is
//! refused without quoting any of it.

use std::io::Cursor;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

use super::bounded_read::{read_bounded, MAX_IMAGE_BYTES};
use super::error::DataError;
use super::excerpt::excerpt;
use super::image::{depth_to_png_value, DepthMap, Mask, Rgb8};

fn read_bytes(path: &Path, needed_by: &str) -> Result<Vec<u8>, DataError> {
    read_bounded(path, MAX_IMAGE_BYTES, needed_by)
}

/// Longest decoder message quoted.
pub(crate) const MAX_REASON_CHARS: usize = 160;

/// Whether `bytes` start as a PNG or a JPEG file does.
fn looks_like_an_image(bytes: &[u8]) -> bool {
    bytes.starts_with(b"\x89PNG\r\n\x1a\n") || bytes.starts_with(&[0xff, 0xd8, 0xff])
}

fn decode(path: &Path, bytes: &[u8]) -> Result<image::DynamicImage, DataError> {
    let refused = |reason: String| DataError::Decode {
        path: path.to_path_buf(),
        reason,
    };
    if !looks_like_an_image(bytes) {
        return Err(refused("it is not a PNG or JPEG file".to_string()));
    }
    image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| DataError::io(path, "image decoding", e))?
        .decode()
        .map_err(|e| refused(excerpt(&e.to_string(), MAX_REASON_CHARS)))
}

/// Reads a PNG or JPEG colour image as 8-bit RGB (grey images are expanded to RGB).
pub fn read_rgb(path: &Path) -> Result<Rgb8, DataError> {
    let bytes = read_bytes(path, "a split line (image)")?;
    let img = decode(path, &bytes)?.into_rgb8();
    Ok(Rgb8 {
        w: img.width() as usize,
        h: img.height() as usize,
        data: img.into_raw(),
    })
}

fn encode_png(w: usize, h: usize, data: &[u8], color: ExtendedColorType) -> Vec<u8> {
    let mut out = Vec::new();
    let encoder =
        PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
    // Encoding into memory only fails on inconsistent dimensions, which callers rule out.
    encoder
        .write_image(data, w as u32, h as u32, color)
        .expect("PNG encoding of a consistent in-memory buffer");
    out
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    std::fs::write(path, bytes).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Encodes 8-bit RGB as PNG bytes.
pub fn rgb_png_bytes(img: &Rgb8) -> Vec<u8> {
    encode_png(img.w, img.h, &img.data, ExtendedColorType::Rgb8)
}

/// Writes 8-bit RGB as a PNG file.
pub fn write_rgb_png(path: &Path, img: &Rgb8) -> Result<(), DataError> {
    write_file(path, &rgb_png_bytes(img))
}

/// Encodes a depth map as a KITTI uint16 PNG (`round(d·256)`, 0 = invalid).
pub fn depth_png_bytes(depth: &DepthMap) -> Vec<u8> {
    // PNG stores 16-bit samples big-endian; the encoder takes native-endian u16 bytes.
    let mut raw = Vec::with_capacity(depth.data.len() * 2);
    for &d in &depth.data {
        raw.extend_from_slice(&depth_to_png_value(d).to_ne_bytes());
    }
    encode_png(depth.w, depth.h, &raw, ExtendedColorType::L16)
}

/// Writes a depth map as a KITTI uint16 PNG.
pub fn write_depth_png(path: &Path, depth: &DepthMap) -> Result<(), DataError> {
    write_file(path, &depth_png_bytes(depth))
}

/// Reads a KITTI uint16 depth PNG (`value / 256` metres, 0 = invalid).
pub fn read_depth_png(path: &Path) -> Result<DepthMap, DataError> {
    let bytes = read_bytes(path, "a split line (depth)")?;
    let img = decode(path, &bytes)?;
    let img = match img {
        image::DynamicImage::ImageLuma16(g) => g,
        other => {
            return Err(DataError::Corrupt {
                path: path.to_path_buf(),
                reason: format!(
                    "a KITTI depth PNG must be 16-bit greyscale, found {:?}",
                    other.color()
                ),
            })
        }
    };
    Ok(DepthMap {
        w: img.width() as usize,
        h: img.height() as usize,
        data: img
            .into_raw()
            .into_iter()
            .map(|v| v as f32 / 256.0)
            .collect(),
    })
}

/// Encodes an instance mask as an 8-bit greyscale PNG.
pub fn mask_png_bytes(mask: &Mask) -> Vec<u8> {
    encode_png(mask.w, mask.h, &mask.data, ExtendedColorType::L8)
}

/// Writes an instance mask as an 8-bit greyscale PNG.
pub fn write_mask_png(path: &Path, mask: &Mask) -> Result<(), DataError> {
    write_file(path, &mask_png_bytes(mask))
}

/// Reads an 8-bit greyscale instance-mask PNG.
pub fn read_mask_png(path: &Path) -> Result<Mask, DataError> {
    let bytes = read_bytes(path, "instance masks")?;
    let img = decode(path, &bytes)?;
    let img = match img {
        image::DynamicImage::ImageLuma8(g) => g,
        other => {
            return Err(DataError::Corrupt {
                path: path.to_path_buf(),
                reason: format!(
                    "an instance mask must be an 8-bit greyscale PNG, found {:?}",
                    other.color()
                ),
            })
        }
    };
    Ok(Mask {
        w: img.width() as usize,
        h: img.height() as usize,
        data: img.into_raw(),
    })
}
