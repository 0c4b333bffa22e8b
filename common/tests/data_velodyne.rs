//! Velodyne projection with Monodepth2's `generate_depth_map` semantics, values by hand.

use std::path::PathBuf;

use mdd_common::data::calib::Calibration;
use mdd_common::data::velodyne::{bin_bytes, parse_bin, project_to_depth};

/// A 10×5 camera with f = 10 and (1-based) principal point (5, 3); the velodyne axes map to
/// the camera's (x = −y_velo, y = −z_velo, z = x_velo) with translation `t`.
fn calib(t: [f64; 3]) -> Calibration {
    let p = [
        [10.0, 0.0, 5.0, 0.0],
        [0.0, 10.0, 3.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ];
    Calibration {
        p_rect: [p, p, p, p],
        r_rect_00: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        image_size: (10, 5),
        velo_to_cam: [
            [0.0, -1.0, 0.0, t[0]],
            [0.0, 0.0, -1.0, t[1]],
            [1.0, 0.0, 0.0, t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ],
        source: PathBuf::from("test"),
    }
}

/// The velodyne point at depth `z` that projects to 1-based image position (x, y).
fn point_at(x: f64, y: f64, z: f64) -> [f32; 4] {
    let cam_x = (x - 5.0) * z / 10.0;
    let cam_y = (y - 3.0) * z / 10.0;
    [z as f32, -cam_x as f32, -cam_y as f32, 0.5]
}

#[test]
fn point_lands_at_round_minus_one() {
    let c = calib([0.0; 3]);
    let d = project_to_depth(&[point_at(5.0, 3.0, 10.0)], &c, 2, (10, 5), false);
    // u = round(5) − 1 = 4, v = round(3) − 1 = 2.
    assert_eq!(d.at(2, 4), 10.0);
    assert_eq!(d.count_valid(), 1);
}

#[test]
fn rounding_is_half_to_even() {
    let c = calib([0.0; 3]);
    // x = 4.5 rounds to 4 (even) → column 3; x = 5.5 rounds to 6 → column 5.
    let d = project_to_depth(
        &[point_at(4.5, 3.0, 8.0), point_at(5.5, 2.0, 4.0)],
        &c,
        2,
        (10, 5),
        false,
    );
    assert_eq!(d.at(2, 3), 8.0);
    assert_eq!(d.at(1, 5), 4.0);
}

#[test]
fn duplicates_keep_the_minimum_and_points_behind_are_dropped() {
    let c = calib([0.0; 3]);
    let pts = [
        point_at(3.0, 2.0, 8.0),
        point_at(3.0, 2.0, 12.0), // same pixel, written last but not the minimum
        [-4.0, 0.0, 0.0, 1.0],    // behind the velodyne (x < 0)
        point_at(30.0, 2.0, 5.0), // outside the image
    ];
    let d = project_to_depth(&pts, &c, 2, (10, 5), false);
    assert_eq!(d.at(1, 2), 8.0);
    assert_eq!(d.count_valid(), 1);
}

#[test]
fn row_wrap_quirk_of_sub2ind() {
    // sub2ind = v·(W − 1) + u − 1 puts (u = 9, v = 1) and (u = 0, v = 2) in one group: the
    // first point's pixel gets the group minimum, the other keeps its own value.
    let c = calib([0.0; 3]);
    let pts = [point_at(10.0, 2.0, 20.0), point_at(1.0, 3.0, 5.0)];
    let d = project_to_depth(&pts, &c, 2, (10, 5), false);
    assert_eq!(d.at(1, 9), 5.0);
    assert_eq!(d.at(2, 0), 5.0);
}

#[test]
fn vel_depth_and_negative_depths() {
    // Camera z = velodyne x + 0.5: vel_depth stores the velodyne x instead.
    let c = calib([0.0, 0.0, 0.5]);
    let p = [10.0f32, 0.0, 0.0, 1.0];
    assert_eq!(project_to_depth(&[p], &c, 2, (10, 5), false).at(2, 4), 10.5);
    assert_eq!(project_to_depth(&[p], &c, 2, (10, 5), true).at(2, 4), 10.0);
    // A point in front of the velodyne but behind the camera projects in bounds with a
    // negative depth, which is set to 0.
    let c = calib([0.0, 0.0, -1.0]);
    let d = project_to_depth(&[[0.5, 0.0, 0.0, 1.0]], &c, 2, (10, 5), false);
    assert_eq!(d.count_valid(), 0);
}

#[test]
fn projection_at_another_size_uses_pixel_area_alignment() {
    let c = calib([0.0; 3]);
    // 1-based x = 5 is the centre of native column 4, which covers target columns 8 and 9:
    // x' = (5 − 0.5)·2 + 0.5 = 9.5 rounds (to even) to 10 → column 9; y' = 2.5·2 + 0.5 = 5.5
    // rounds to 6 → row 5.
    let d = project_to_depth(&[point_at(5.0, 3.0, 10.0)], &c, 2, (20, 10), false);
    assert_eq!(d.at(5, 9), 10.0);
    assert_eq!(d.count_valid(), 1);
}

#[test]
fn bin_round_trip_and_truncated_file() {
    let pts = vec![[1.0f32, -2.0, 3.5, 0.25], [0.0, 0.0, 0.0, 1.0]];
    let bytes = bin_bytes(&pts);
    assert_eq!(bytes.len(), 32);
    let back = parse_bin(&bytes, &PathBuf::from("x.bin")).expect("parse");
    assert_eq!(back, pts);
    let err = parse_bin(&bytes[..30], &PathBuf::from("scan.bin")).expect_err("truncated");
    assert!(err.to_string().contains("scan.bin"));
}
