//! KITTI calibration parsing, intrinsics, baseline and intrinsics scaling.

use std::path::Path;

use mdd_common::data::calib::{scale_intrinsics, CalibFile, Calibration};
use mdd_common::data::DataError;

const CAM: &str = "calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";

const VELO: &str = "calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
";

fn parse() -> Calibration {
    Calibration::from_files(
        &CalibFile::parse(CAM),
        Path::new("cam.txt"),
        &CalibFile::parse(VELO),
        Path::new("velo.txt"),
    )
    .expect("calibration")
}

#[test]
fn parses_kitti_2011_09_26() {
    let cam = CalibFile::parse(CAM);
    assert_eq!(cam.text["calib_time"], "09-Jan-2012 13:57:47");
    let c = parse();
    assert_eq!(c.image_size, (1242, 375));
    let k = c.intrinsics(2);
    assert_eq!(k[0][0], 721.5377);
    // 1-based principal point 609.5593 is 608.5593 with 0-based pixel centres.
    assert!((k[0][2] - 608.5593).abs() < 1e-9);
    assert!((k[1][2] - 171.854).abs() < 1e-9);
    // (44.85728 + 339.5242) / 721.5377 = 0.53272 m.
    assert!((c.baseline() - (44.85728 + 339.5242) / 721.5377).abs() < 1e-12);
    assert!((c.baseline() - 0.5327).abs() < 1e-3);
    assert_eq!(c.velo_to_cam[2][0], 9.998621e-01);
    assert_eq!(c.velo_to_cam[0][3], -4.069766e-03);
    assert_eq!(c.velo_to_cam[3], [0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn velo_to_image_composes_p_rect_r_rect_and_velo2cam() {
    let c = parse();
    let p = c.velo_to_image(2);
    // A point 20 m ahead of the velodyne, straight: project it both ways.
    let x = [20.0, 0.0, 0.0, 1.0];
    let dot = |row: &[f64], v: &[f64]| row.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    let cam: Vec<f64> = c.velo_to_cam.iter().map(|row| dot(row, &x)).collect();
    let mut rect: Vec<f64> = c.r_rect_00.iter().map(|row| dot(row, &cam[..3])).collect();
    rect.push(1.0);
    for (p_row, rect_row) in p.iter().zip(&c.p_rect[2]) {
        let direct = dot(rect_row, &rect);
        let composed = dot(p_row, &x);
        assert!((direct - composed).abs() < 1e-9);
    }
}

#[test]
fn missing_key_names_file_and_key() {
    let cam = CalibFile::parse(&CAM.replace("P_rect_03", "X_rect_03"));
    let err = Calibration::from_files(
        &cam,
        Path::new("/data/2011_09_26/calib_cam_to_cam.txt"),
        &CalibFile::parse(VELO),
        Path::new("velo.txt"),
    )
    .expect_err("missing key");
    assert!(matches!(err, DataError::Calib { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("calib_cam_to_cam.txt") && msg.contains("P_rect_03"),
        "{msg}"
    );
}

#[test]
fn intrinsics_scale_with_pixel_area_alignment() {
    let k = [[100.0, 0.0, 49.5], [0.0, 200.0, 19.5], [0.0, 0.0, 1.0]];
    // Halving 100×40: f halves; c' = (c + 0.5)/2 − 0.5 keeps the image centre at the centre.
    let s = scale_intrinsics(&k, (100, 40), (50, 20));
    assert_eq!(s[0][0], 50.0);
    assert_eq!(s[1][1], 100.0);
    assert_eq!(s[0][2], 24.5);
    assert_eq!(s[1][2], 9.5);
    assert_eq!(s[2][2], 1.0);
    assert_eq!(s[3][3], 1.0);
    assert_eq!(scale_intrinsics(&k, (100, 40), (100, 40))[0][2], 49.5);
}
