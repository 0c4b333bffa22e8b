//! Monodepth2 split-file lines.

use std::path::Path;

use mdd_common::data::split::{format_split, parse_split};
use mdd_common::data::{DataError, Side, SplitLine};

#[test]
fn parses_monodepth2_lines() {
    let l = SplitLine::parse("2011_09_26/2011_09_26_drive_0022_sync 473 r").expect("line");
    assert_eq!(l.folder, "2011_09_26/2011_09_26_drive_0022_sync");
    assert_eq!(l.frame, 473);
    assert_eq!(l.side, Side::Right);
    assert_eq!(l.date(), "2011_09_26");
    // Zero-padded eigen test lines and numeric sides.
    let t = SplitLine::parse("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l").expect("t");
    assert_eq!(t.frame, 69);
    assert_eq!(SplitLine::parse("a/b 1 3").expect("3").side, Side::Right);
    assert_eq!(SplitLine::parse("a/b 1 2").expect("2").side, Side::Left);
    assert_eq!(t.to_line(), "2011_09_26/2011_09_26_drive_0002_sync 69 l");
}

#[test]
fn rejects_bad_lines_with_reasons() {
    assert!(SplitLine::parse("8 4056 r").is_err()); // odometry
    assert!(SplitLine::parse("a/b x l").is_err());
    assert!(SplitLine::parse("a/b 1 q").is_err());
    assert!(SplitLine::parse("a/b 1").is_err());
    assert!(SplitLine::parse("../b 1 l").is_err());
    let text = "a/b 1 l\n\nc/d -2 r\n";
    let err = parse_split(text, Path::new("train_files.txt")).expect_err("bad");
    match &err {
        DataError::SplitLine { line_no, .. } => assert_eq!(*line_no, 3),
        other => panic!("unexpected {other}"),
    }
    assert!(err.to_string().contains("train_files.txt:3"));
}

#[test]
fn format_and_parse_round_trip() {
    let lines = vec![
        SplitLine {
            folder: "x/y_sync".into(),
            frame: 3,
            side: Side::Left,
        },
        SplitLine {
            folder: "x/z_sync".into(),
            frame: 10,
            side: Side::Right,
        },
    ];
    let text = format_split(&lines);
    assert_eq!(text, "x/y_sync 3 l\nx/z_sync 10 r\n");
    assert_eq!(parse_split(&text, Path::new("s")).expect("parse"), lines);
}
