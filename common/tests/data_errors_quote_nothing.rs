//! A job may point any data field at any file its worker can read (a token, a key), and data errors end up
//! on the dashboard and in the logs. Every reader's error names the file (and the line), never the content
//! of a file that is not what it should be; a split file that has shown itself to be one may be quoted
//! shortly and sanitised. Sizes and shapes from a file are checked before anything is allocated for them.

use std::io::{Cursor, Write};
use std::path::Path;

use mdd_common::data::calib::Calibration;
use mdd_common::data::image_io::{read_depth_png, read_rgb};
use mdd_common::data::split::{parse_split, read_split_file};
use mdd_common::data::velodyne::read_bin;
use mdd_common::data::DataError;
use mdd_common::npy::{from_npy_bytes, read_npz_from, read_npz_member};

const SECRET: &str = "tok-7f3a9c1e5b2d4f6a8c0e";

fn assert_quiet(err: &dyn std::fmt::Display, path: &Path) {
    let msg = err.to_string();
    assert!(!msg.contains(SECRET), "the error quotes the file: {msg}");
    assert!(
        msg.contains(&path.display().to_string()),
        "the error does not name the file: {msg}"
    );
}

#[test]
fn a_token_file_as_a_split_is_named_with_its_line_but_not_quoted() {
    let dir = tempfile::tempdir().unwrap();
    for content in [
        format!("{SECRET}\n"),
        format!("{SECRET} 1 l\n"),
        format!("a/b {SECRET} l\n"),
        format!("a/b 1 {SECRET}\n"),
        format!("\n\n{SECRET}/x 1 l extra\n"),
        format!("a/../{SECRET} 1 l\n"),
    ] {
        let p = dir.path().join("token");
        std::fs::write(&p, &content).unwrap();
        let e = read_split_file(&p).unwrap_err();
        assert!(matches!(e, DataError::SplitLine { .. }), "{e}");
        assert_quiet(&e, &p);
        let line = content.lines().position(|l| !l.is_empty()).unwrap() + 1;
        assert!(
            e.to_string()
                .contains(&format!("token:{line}: bad split line")),
            "{e}"
        );
    }
}

#[test]
fn after_a_valid_line_a_bad_line_is_quoted_short_and_sanitised() {
    let path = Path::new("train_files.txt");
    let e = parse_split("a/b_sync 1 l\na/b_sync two l\n", path).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("train_files.txt:2"), "{msg}");
    assert!(msg.contains("\"a/b_sync two l\""), "{msg}");
    assert!(msg.contains("frame index (field 2)"), "{msg}");
    // Control characters and non-ASCII are masked; long lines are cut.
    let long = format!("a/b_sync 1 l\nx/y\u{1b}[2J\u{e9} 1 {}\n", "q".repeat(200));
    let msg = parse_split(&long, path).unwrap_err().to_string();
    assert!(msg.contains("x/y?[2J? 1 qqq"), "{msg}");
    assert!(
        !msg.contains('\u{1b}') && !msg.contains(&"q".repeat(70)),
        "{msg}"
    );
    assert!(msg.contains('…'), "{msg}");
}

#[test]
fn split_files_that_are_not_text_or_too_large_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("binary");
    let mut bytes = SECRET.as_bytes().to_vec();
    bytes.extend_from_slice(&[0xff, 0xfe, 0x00]);
    std::fs::write(&p, bytes).unwrap();
    let e = read_split_file(&p).unwrap_err();
    assert_quiet(&e, &p);
    assert!(e.to_string().contains("not UTF-8"), "{e}");
    // A device never ends: refused before it is read.
    let e = read_split_file(Path::new("/dev/zero")).unwrap_err();
    assert!(e.to_string().contains("not a regular file"), "{e}");
}

#[test]
fn a_token_file_as_a_calibration_is_not_quoted() {
    let dir = tempfile::tempdir().unwrap();
    let date = dir.path().join("2011_09_26");
    std::fs::create_dir_all(&date).unwrap();
    let cam = date.join("calib_cam_to_cam.txt");
    std::fs::write(&cam, format!("P_rect_00: {SECRET}\n{SECRET}\n")).unwrap();
    std::fs::write(date.join("calib_velo_to_cam.txt"), format!("R: {SECRET}\n")).unwrap();
    let e = Calibration::load(&date).unwrap_err();
    assert_quiet(&e, &cam);
    // Oversized: refused by its size.
    std::fs::write(&cam, vec![b'#'; 2 << 20]).unwrap();
    let e = Calibration::load(&date).unwrap_err();
    assert!(e.to_string().contains("larger than"), "{e}");
}

#[test]
fn a_token_file_as_a_velodyne_scan_is_not_quoted() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("0000000000.bin");
    std::fs::write(&p, format!("{SECRET}\n")).unwrap();
    let e = read_bin(&p).unwrap_err();
    assert_quiet(&e, &p);
    assert!(e.to_string().contains("16-byte"), "{e}");
}

#[test]
fn a_token_file_as_an_image_is_not_quoted() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("0000000000.png");
    std::fs::write(&p, format!("{SECRET}\n")).unwrap();
    for e in [read_rgb(&p).unwrap_err(), read_depth_png(&p).unwrap_err()] {
        assert!(matches!(e, DataError::Decode { .. }), "{e}");
        assert_quiet(&e, &p);
        assert!(e.to_string().contains("not a PNG or JPEG"), "{e}");
    }
    // A PNG signature followed by the secret: the decoder's complaint, which quotes none of it.
    let mut bytes = b"\x89PNG\r\n\x1a\n".to_vec();
    bytes.extend_from_slice(SECRET.as_bytes());
    std::fs::write(&p, bytes).unwrap();
    let e = read_rgb(&p).unwrap_err();
    assert_quiet(&e, &p);
}

/// `.npy` bytes with `header` as the header dict.
fn npy_with_header(header: &str) -> Vec<u8> {
    let mut h = header.to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out
}

#[test]
fn npy_headers_are_not_quoted_beyond_a_short_name() {
    let e = from_npy_bytes(
        &npy_with_header(&format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': ({SECRET},), }}"
        )),
        "gt.npy",
    )
    .unwrap_err();
    assert!(!e.to_string().contains(SECRET), "{e}");
    assert!(e.to_string().contains("shape entry 1"), "{e}");
    let long = "x".repeat(200);
    let e = from_npy_bytes(
        &npy_with_header(&format!(
            "{{'descr': '{long}', 'fortran_order': False, 'shape': (1,), }}"
        )),
        "gt.npy",
    )
    .unwrap_err();
    assert!(!e.to_string().contains(&"x".repeat(40)), "{e}");
    // A shape whose size overflows is an error, not a panic or a wrapped size.
    let e = from_npy_bytes(
        &npy_with_header(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (4611686018427387904, 8), }",
        ),
        "gt.npy",
    )
    .unwrap_err();
    assert!(e.to_string().contains("more values"), "{e}");
}

/// A zip archive with these members (stored).
fn zip_with(members: &[(&str, &[u8])]) -> Vec<u8> {
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    for (name, bytes) in members {
        zip.start_file(*name, zip::write::SimpleFileOptions::default())
            .unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

#[test]
fn archive_member_names_are_not_listed_unless_they_are_arrays() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("gt_depths.npz");
    let not_npz = format!("{SECRET}.txt");
    std::fs::write(&p, zip_with(&[(not_npz.as_str(), b"x")])).unwrap();
    let e = read_npz_member(&p, "data").unwrap_err();
    assert_quiet(&e, &p);
    assert!(e.to_string().contains("no .npy member among 1"), "{e}");
    // Member names are quoted sanitised and capped where they are arrays.
    let odd = format!("{}\u{1b}.npy", "m".repeat(100));
    std::fs::write(&p, zip_with(&[(odd.as_str(), b"not npy")])).unwrap();
    let e = read_npz_member(&p, "data").unwrap_err().to_string();
    assert!(!e.contains('\u{1b}') && !e.contains(&"m".repeat(40)), "{e}");
    let bytes = std::fs::read(&p).unwrap();
    let e = read_npz_from(Cursor::new(bytes), &p)
        .unwrap_err()
        .to_string();
    assert!(!e.contains('\u{1b}') && !e.contains(&"m".repeat(40)), "{e}");
}
