//! Names and splits of a synthetic dataset.

use crate::data::sample::Side;
use crate::data::seed::{derive_seed, tags};
use crate::data::split::{Split, SplitLine};

use super::rig::DATE;

/// The folder of drive `drive`: `<date>/<date>_drive_NNNN_sync`.
///
/// Drive `i` (0-based) is `2011_09_26/2011_09_26_drive_{i+1:04}_sync`. Every split uses the
/// frames that have both temporal neighbours (1 ..= F − 2). With three or more drives the last
/// `test_drives` drives (default 1) are the test split, the one before them validation, the rest
/// training (so no test or validation scene is seen in training); with two drives,
/// drive 1 is the test split and drive 0 is cut into its first 85 % (train) and the rest
/// (validation); with one drive its frames are cut into 70 % train, 15 % validation, 15 % test,
/// in that order. Train and validation lines take the left or right camera by a seeded coin per
/// frame (both sides appear, as in Monodepth2's eigen_zhou lists); test lines use the left
/// camera, like the eigen test list.
pub fn drive_folder(drive: usize) -> String {
    format!("{DATE}/{DATE}_drive_{:04}_sync", drive + 1)
}

/// The drive index of a folder written by [`drive_folder`].
pub fn drive_of_folder(folder: &str) -> Option<usize> {
    let name = folder.strip_prefix(DATE)?.strip_prefix('/')?;
    let num = name
        .strip_prefix(DATE)?
        .strip_prefix("_drive_")?
        .strip_suffix("_sync")?;
    num.parse::<usize>().ok()?.checked_sub(1)
}

fn line(seed: u64, drive: usize, frame: usize, split: Split) -> SplitLine {
    let coin = derive_seed(&[tags::SPLIT, seed, drive as u64, frame as u64]) & 1;
    let side = if split != Split::Test && coin == 1 {
        Side::Right
    } else {
        Side::Left
    };
    SplitLine {
        folder: drive_folder(drive),
        frame,
        side,
    }
}

/// The lines of `split` for `drives` drives of `frames` frames (needs `frames ≥ 5`); with three or more
/// drives the last `test_drives` (1 ..= drives − 2) are the test drives.
pub fn split_lines(
    seed: u64,
    drives: usize,
    test_drives: usize,
    frames: usize,
    split: Split,
) -> Vec<SplitLine> {
    let usable: Vec<usize> = (1..frames.saturating_sub(1)).collect();
    let n = usable.len();
    let mut out = Vec::new();
    let mut take = |drive: usize, range: std::ops::Range<usize>| {
        for &f in &usable[range] {
            out.push(line(seed, drive, f, split));
        }
    };
    match drives {
        0 => {}
        1 => {
            let n_val = ((0.15 * n as f64).round() as usize).max(1);
            let n_test = n_val;
            let n_train = n.saturating_sub(n_val + n_test);
            match split {
                Split::Train => take(0, 0..n_train),
                Split::Val => take(0, n_train..n_train + n_val),
                Split::Test => take(0, n_train + n_val..n),
            }
        }
        2 => {
            let n_val = ((0.15 * n as f64).round() as usize).max(1);
            let n_train = n.saturating_sub(n_val);
            match split {
                Split::Train => take(0, 0..n_train),
                Split::Val => take(0, n_train..n),
                Split::Test => take(1, 0..n),
            }
        }
        d => {
            let t = test_drives.clamp(1, d - 2);
            let val = d - t - 1;
            match split {
                Split::Train => {
                    for drive in 0..val {
                        take(drive, 0..n);
                    }
                }
                Split::Val => take(val, 0..n),
                Split::Test => {
                    for drive in val + 1..d {
                        take(drive, 0..n);
                    }
                }
            }
        }
    }
    out
}
