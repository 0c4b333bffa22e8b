//! Our 8-bit resize against Pillow's `Image.LANCZOS` (Monodepth2's `ANTIALIAS`) on the fixture that
//! `fixtures/make_resize_fixture.py` made with Pillow: the input is rebuilt here from the same integer formula
//! (its FNV-1a hash is checked against the one the script recorded), resized at each recorded size, and
//! compared byte by byte with Pillow's output. Agreement reached: identical bytes (max difference 0 levels, 0 %
//! of the values differing) at 1242×375 → 640×192 (KITTI), → 416×128, and 320×96 → 640×192 (upscaling).

use mdd_common::data::image_io::read_rgb;
use mdd_common::data::resize::resize_rgb8;
use mdd_common::data::Rgb8;
use std::path::PathBuf;

const W: usize = 1242;
const H: usize = 375;

/// The fixture's input pixel (see the script's docstring).
fn pixel(x: i64, y: i64, c: i64) -> u8 {
    if (100..300).contains(&x) && (50..150).contains(&y) {
        return (255 - c * 40) as u8;
    }
    if (900..1100).contains(&x) && (200..330).contains(&y) {
        return 0;
    }
    if (400..560).contains(&x) && (250..340).contains(&y) {
        let h = ((x * 73856093) ^ (y * 19349663) ^ (c * 83492791)) as u64;
        return ((h.wrapping_mul(2654435761) % (1 << 32)) >> 24) as u8;
    }
    let z = ((x - 621).pow(2) * (c + 1) + (y - 187).pow(2) * (3 - c)) >> 10;
    (z % 256) as u8
}

fn input() -> Rgb8 {
    let mut data = Vec::with_capacity(W * H * 3);
    for y in 0..H as i64 {
        for x in 0..W as i64 {
            for c in 0..3 {
                data.push(pixel(x, y, c));
            }
        }
    }
    Rgb8 { w: W, h: H, data }
}

fn crop(img: &Rgb8, w: usize, h: usize) -> Rgb8 {
    let mut data = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        data.extend_from_slice(&img.data[y * img.w * 3..][..w * 3]);
    }
    Rgb8 { w, h, data }
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/resize")
}

/// One case: its name, the input crop (w, h) and the output (w, h).
type Case = (String, (usize, usize), (usize, usize));

/// Every case, and the input hash the script recorded.
fn cases() -> (u64, Vec<Case>) {
    let text = std::fs::read_to_string(fixtures().join("cases.txt")).expect("cases.txt");
    let mut lines = text.lines();
    let header = lines.next().expect("a header line");
    let hash = header
        .split_whitespace()
        .skip_while(|w| *w != "fnv1a64")
        .nth(1)
        .expect("the input hash");
    let hash = u64::from_str_radix(hash, 16).expect("a hex hash");
    let cases = lines
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let n = |i: usize| f[i].parse::<usize>().expect("a size");
            (f[0].to_string(), (n(1), n(2)), (n(3), n(4)))
        })
        .collect();
    (hash, cases)
}

/// Largest difference in levels and the fraction of values that differ.
fn agreement(ours: &[u8], pillow: &[u8]) -> (u8, f64) {
    assert_eq!(ours.len(), pillow.len());
    let max = ours
        .iter()
        .zip(pillow)
        .map(|(a, b)| a.abs_diff(*b))
        .max()
        .unwrap_or(0);
    let differ = ours.iter().zip(pillow).filter(|(a, b)| a != b).count();
    (max, differ as f64 / ours.len() as f64)
}

#[test]
fn the_8_bit_resize_reproduces_pillow_lanczos_to_the_byte() {
    let (hash, cases) = cases();
    let img = input();
    assert_eq!(
        fnv1a64(&img.data),
        hash,
        "the input rebuilt here is not the script's"
    );
    assert!(cases.len() >= 3, "{cases:?}");
    assert!(cases.iter().any(|(_, _, out)| *out == (640, 192)));
    assert!(cases.iter().any(|(_, src, out)| out.0 > src.0));
    for (name, (cw, ch), (w, h)) in cases {
        let src = if (cw, ch) == (W, H) {
            img.clone()
        } else {
            crop(&img, cw, ch)
        };
        let pillow = read_rgb(&fixtures().join(format!("{name}.png"))).expect("the fixture PNG");
        assert_eq!((pillow.w, pillow.h), (w, h), "{name}");
        let ours = resize_rgb8(&src, w, h);
        assert_eq!((ours.w, ours.h), (w, h), "{name}");
        let (max, frac) = agreement(&ours.data, &pillow.data);
        eprintln!(
            "{name}: resize_rgb8 vs Pillow: max {max} levels, {:.4} % differ",
            frac * 100.0
        );
        assert_eq!((max, frac), (0, 0.0), "{name}");
    }
}

#[test]
fn one_changed_dimension_is_resampled_alone_and_equal_sizes_are_kept() {
    let img = crop(&input(), 200, 90);
    assert_eq!(resize_rgb8(&img, 200, 90), img);
    // Only the width changes: every row is the horizontal pass of that row alone.
    let wide = resize_rgb8(&img, 120, 90);
    for y in [0, 45, 89] {
        let row = Rgb8 {
            w: 200,
            h: 1,
            data: img.data[y * 600..(y + 1) * 600].to_vec(),
        };
        assert_eq!(
            resize_rgb8(&row, 120, 1).data,
            wide.data[y * 360..(y + 1) * 360]
        );
    }
    // A constant image stays constant through both passes, shrinking and growing.
    let flat = Rgb8 {
        w: 50,
        h: 20,
        data: [10u8, 128, 250].repeat(1000),
    };
    for (w, h) in [(17, 9), (120, 47)] {
        let r = resize_rgb8(&flat, w, h);
        assert_eq!(r.data, [10u8, 128, 250].repeat(w * h), "{w}x{h}");
    }
}
