//! Bounds on what workers report, which the coordinator stores and shows: text is capped (with a marker
//! saying how much was cut), scalar maps are limited in count and key length, steps are bounded by the job,
//! previews must have the job's shape, and thumbnails must decode as small PNGs within limits set before
//! anything is allocated (a decompression bomb is refused from its header).

use crate::error::CoordError;
use std::collections::BTreeMap;

/// Longest failure reason of a worker kept (the job's message shows it).
pub const MAX_ERROR_BYTES: usize = 4096;
/// Longest worker name field kept (device, version, hostname).
pub const MAX_NAME_BYTES: usize = 256;
/// Most scalars in one metrics or evaluation report, and the longest name of one.
pub const MAX_SCALARS: usize = 64;
pub const MAX_SCALAR_NAME_BYTES: usize = 64;
/// Largest thumbnail PNG accepted.
pub const MAX_THUMBNAIL_BYTES: usize = 4 << 20;

/// `text` cut to at most `max` bytes (at a character boundary) with a marker of what was cut.
pub fn cap(text: &str, max: usize) -> String {
    if text.len() <= max {
        return text.to_string();
    }
    let mut end = max;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… [{} more bytes cut]", &text[..end], text.len() - end)
}

/// A report's named scalars (loss terms, evaluation metrics): a bounded count of short printable names.
pub fn check_scalars(what: &str, scalars: &BTreeMap<String, f64>) -> Result<(), CoordError> {
    if scalars.len() > MAX_SCALARS {
        return Err(CoordError::Invalid(format!(
            "{what}: {} values, at most {MAX_SCALARS}",
            scalars.len()
        )));
    }
    if let Some(k) = scalars.keys().find(|k| {
        k.is_empty() || k.len() > MAX_SCALAR_NAME_BYTES || !k.bytes().all(|b| b.is_ascii_graphic())
    }) {
        return Err(CoordError::Invalid(format!(
            "{what}: the name {} is not 1 to {MAX_SCALAR_NAME_BYTES} printable ASCII characters",
            format_args!("{:?}", cap(k, 32))
        )));
    }
    Ok(())
}

/// A reported step of a job of `steps_total` steps: at most `most` (the total, or the last step index for
/// per-step reports).
pub fn check_step(what: &str, step: u64, most: u64) -> Result<(), CoordError> {
    if step > most {
        return Err(CoordError::Invalid(format!(
            "{what}: step {step} is beyond this job's steps (at most {most})"
        )));
    }
    Ok(())
}

/// The size a worker's input thumbnail has for a `width × height` job (`mdd_common::viz::thumbnail_png`: every
/// `max(width / 320, 2)`-th pixel).
pub fn thumbnail_size(width: u32, height: u32) -> (u32, u32) {
    let step = (width / 320).max(2);
    (width / step, height / step)
}

/// A preview's shape must be one sample at the job's resolution or at its thumbnail size.
pub fn check_preview_shape(
    step: u64,
    (batch, height, width): (u32, u32, u32),
    (job_height, job_width): (u32, u32),
) -> Result<(), CoordError> {
    let (tw, th) = thumbnail_size(job_width, job_height);
    if batch == 1 && ((height, width) == (job_height, job_width) || (height, width) == (th, tw)) {
        return Ok(());
    }
    Err(CoordError::Invalid(format!(
        "the preview of step {step} is {batch}x{height}x{width}; this job's previews are 1x{job_height}x{job_width} (or 1x{th}x{tw})"
    )))
}

/// Decode a thumbnail PNG under limits: at most `max_width × max_height` pixels and the bytes of that many
/// RGBA pixels, checked from the header before anything is allocated. Returns its size.
pub fn check_thumbnail(png: &[u8], max_width: u32, max_height: u32) -> Result<(u32, u32), String> {
    if png.len() > MAX_THUMBNAIL_BYTES {
        return Err(format!(
            "{} bytes, at most {MAX_THUMBNAIL_BYTES}",
            png.len()
        ));
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(max_width);
    limits.max_image_height = Some(max_height);
    limits.max_alloc = Some(
        u64::from(max_width)
            .saturating_mul(u64::from(max_height))
            .saturating_mul(4)
            .saturating_add(1 << 20),
    );
    let mut reader =
        image::ImageReader::with_format(std::io::Cursor::new(png), image::ImageFormat::Png);
    reader.limits(limits);
    let img = reader.decode().map_err(|e| e.to_string())?;
    Ok((img.width(), img.height()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_text_is_cut_at_a_character_boundary_with_a_marker() {
        assert_eq!(cap("short", 10), "short");
        let long = "é".repeat(10);
        let c = cap(&long, 5);
        assert_eq!(c, "éé… [16 more bytes cut]");
        let huge = "x".repeat(10 << 20);
        let c = cap(&huge, MAX_ERROR_BYTES);
        assert!(c.len() < MAX_ERROR_BYTES + 64, "{}", c.len());
        assert!(c.ends_with(&format!(
            "[{} more bytes cut]",
            (10 << 20) - MAX_ERROR_BYTES
        )));
    }

    #[test]
    fn scalar_maps_and_steps_are_bounded() {
        let ok: BTreeMap<String, f64> = [("total".to_string(), 1.0)].into();
        check_scalars("point.losses", &ok).unwrap();
        let many: BTreeMap<String, f64> = (0..65).map(|i| (format!("t{i}"), 0.0)).collect();
        assert!(check_scalars("point.losses", &many).is_err());
        for bad in ["", "a b", &"k".repeat(65), "<script>"] {
            let m: BTreeMap<String, f64> = [(bad.to_string(), 0.0)].into();
            let r = check_scalars("point.losses", &m);
            assert_eq!(r.is_err(), bad != "<script>", "{bad:?}");
        }
        check_step("point", 5, 5).unwrap();
        let e = check_step("point", 1_000_000_000_000_000, 5).unwrap_err();
        assert!(e.to_string().contains("at most 5"), "{e}");
    }

    #[test]
    fn previews_have_the_jobs_shape_or_its_thumbnail_size() {
        check_preview_shape(1, (1, 64, 96), (64, 96)).unwrap();
        // 96 wide: every 2nd pixel.
        check_preview_shape(1, (1, 32, 48), (64, 96)).unwrap();
        assert_eq!(thumbnail_size(640, 192), (320, 96));
        assert_eq!(thumbnail_size(1280, 384), (320, 96));
        for shape in [
            (2, 64, 96),
            (1, 2048, 4096),
            (1, 2_147_549_185, 4_294_836_226),
        ] {
            assert!(
                check_preview_shape(1, shape, (64, 96)).is_err(),
                "{shape:?}"
            );
        }
    }

    #[test]
    fn a_png_bomb_is_refused_from_its_header() {
        // A valid 8×8 PNG passes; under a 4×4 limit its header alone refuses it.
        let small = mdd_common::viz::encode_png(&image::RgbImage::new(8, 8)).unwrap();
        assert_eq!(check_thumbnail(&small, 48, 32).unwrap(), (8, 8));
        let e = check_thumbnail(&small, 4, 4).unwrap_err();
        assert!(e.contains("limit"), "{e}");
        assert!(check_thumbnail(b"not a png", 48, 32).is_err());
        assert!(check_thumbnail(&vec![0u8; MAX_THUMBNAIL_BYTES + 1], 48, 32).is_err());
    }
}
