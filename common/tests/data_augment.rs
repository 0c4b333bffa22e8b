//! Flip, colour jitter and instance-aware noise.

use std::collections::BTreeMap;

use mdd_common::data::augment::instance_noise;
use mdd_common::data::{
    augment, AugmentSpec, DepthMap, FrameId, Image, JitterParams, Mask, Sample, Side,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const W: usize = 16;
const H: usize = 6;

fn random_image(seed: u64) -> Image {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Image {
        c: 3,
        h: H,
        w: W,
        data: (0..3 * H * W).map(|_| rng.gen_range(0.05..0.95)).collect(),
    }
}

fn sample(same_frames: bool) -> Sample {
    let mut frames = BTreeMap::new();
    for (i, f) in [FrameId::Prev, FrameId::Cur, FrameId::Next, FrameId::Stereo]
        .into_iter()
        .enumerate()
    {
        frames.insert(f, random_image(if same_frames { 0 } else { i as u64 }));
    }
    let mut mask = Mask::zeros(H, W);
    for y in 2..5 {
        for x in 3..8 {
            mask.data[y * W + x] = 4;
        }
    }
    let mut sparse = DepthMap::zeros(H, W);
    sparse.data[W + 2] = 7.5;
    let mut gt = DepthMap::zeros(H * 2, W * 2);
    gt.data[5] = 3.0;
    Sample {
        id: "2011_09_26/2011_09_26_drive_0001_sync 3 l".into(),
        frames,
        k: [
            [9.28, 0.0, 7.5, 0.0],
            [0.0, 11.52, 3.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        baseline: 0.54,
        side: Side::Left,
        sparse_depth: Some(sparse),
        gt_depth: Some(gt),
        instances: Some(mask),
    }
}

fn spec(flip: bool, jitter: bool, noise: bool) -> AugmentSpec {
    AugmentSpec {
        flip,
        color_jitter: jitter,
        instance_noise: noise,
        p_flip: 1.0,
        p_jitter: 1.0,
        ..AugmentSpec::default()
    }
}

#[test]
fn flipping_twice_is_the_identity() {
    let original = sample(false);
    let mut s = original.clone();
    s.flip_horizontal();
    assert_ne!(s, original);
    // The mask rectangle x ∈ [3, 8) mirrors to [8, 13); cx mirrors to W − 1 − cx.
    let m = s.instances.as_ref().expect("mask");
    assert_eq!(m.at(2, 8), 4);
    assert_eq!(m.at(2, 7), 0);
    assert_eq!(s.k[0][2], 7.5);
    assert_eq!(s.sparse_depth.as_ref().expect("sparse").at(1, W - 3), 7.5);
    let cur = s.cur();
    assert_eq!(cur.at(1, 0, 0), original.cur().at(1, 0, W - 1));
    s.flip_horizontal();
    assert_eq!(s, original);

    let mut s2 = original.clone();
    s2.k[0][2] = 6.0;
    s2.flip_horizontal();
    assert_eq!(s2.k[0][2], 9.0);
}

#[test]
fn augment_flip_flips_everything_and_reports_it() {
    let original = sample(false);
    let a = augment(original.clone(), &spec(true, false, false), 1, 0, 5, 0);
    assert!(a.flipped);
    let mut expected = original;
    expected.flip_horizontal();
    assert_eq!(a.sample, expected);
    // Without jitter or noise the network sees the (flipped) frames unchanged.
    assert_eq!(a.net_input, a.sample.frames);
}

#[test]
fn jitter_draw_is_identical_across_the_frames_of_a_sample() {
    for step in 0..20 {
        let a = augment(sample(true), &spec(false, true, false), 42, 1, step, 3);
        let j = a.jitter.expect("jitter applied with p = 1");
        let first = &a.net_input[&FrameId::Cur];
        for img in a.net_input.values() {
            assert_eq!(img, first);
        }
        assert_eq!(first, &j.apply(&a.sample.frames[&FrameId::Cur]));
        assert_ne!(first, &a.sample.frames[&FrameId::Cur]);
        // Losses see the un-augmented frames.
        assert_eq!(a.sample.frames, sample(true).frames);
        for f in [j.brightness, j.contrast, j.saturation] {
            assert!((0.8..=1.2).contains(&f));
        }
        assert!((-0.1..=0.1).contains(&j.hue));
        let mut order = j.order;
        order.sort();
        assert_eq!(order, [0, 1, 2, 3]);
    }
}

#[test]
fn instance_noise_leaves_instance_pixels_unchanged() {
    for (jitter, step) in [(false, 0u64), (true, 1), (true, 2)] {
        let a = augment(sample(false), &spec(false, jitter, true), 9, 1, step, 0);
        assert!(a.noise.is_some());
        let mask = a.sample.instances.as_ref().expect("mask");
        let clean = a.sample.frames[&FrameId::Cur].clone();
        let before = a.jitter.map_or(clean.clone(), |j| j.apply(&clean));
        let after = &a.net_input[&FrameId::Cur];
        let plane = H * W;
        let mut changed_bg = 0;
        for ch in 0..3 {
            for i in 0..plane {
                let (x, y) = (before.data[ch * plane + i], after.data[ch * plane + i]);
                if mask.data[i] > 0 {
                    assert_eq!(x, y, "instance pixel {i} changed");
                } else if x != y {
                    changed_bg += 1;
                }
            }
        }
        let background = 3 * mask.data.iter().filter(|&&m| m == 0).count();
        assert!(changed_bg as f64 > 0.9 * background as f64);
        // The other frames get only the jitter.
        let prev = &a.net_input[&FrameId::Prev];
        let prev_clean = &a.sample.frames[&FrameId::Prev];
        assert_eq!(
            prev,
            &a.jitter.map_or(prev_clean.clone(), |j| j.apply(prev_clean))
        );
    }
}

#[test]
fn noise_without_mask_covers_the_whole_image() {
    let img = random_image(5);
    let draw = JitterParams::identity();
    let out = instance_noise(&img, None, &draw, 0.05, 17);
    let changed = img
        .data
        .iter()
        .zip(&out.data)
        .filter(|(a, b)| a != b)
        .count();
    assert!(changed as f64 > 0.95 * img.data.len() as f64);
    let mut s = sample(false);
    s.instances = None;
    let a = augment(s, &spec(false, false, true), 3, 1, 0, 0);
    assert_ne!(a.net_input[&FrameId::Cur], a.sample.frames[&FrameId::Cur]);
}

#[test]
fn draws_are_seeded_by_seed_branch_step_and_index() {
    let spec = AugmentSpec {
        instance_noise: true,
        ..AugmentSpec::default()
    };
    let a = augment(sample(false), &spec, 1, 0, 10, 2);
    let b = augment(sample(false), &spec, 1, 0, 10, 2);
    assert_eq!(a.net_input, b.net_input);
    assert_eq!(a.flipped, b.flipped);
    assert_eq!(a.jitter, b.jitter);
    let mut differs = false;
    for step in 0..8 {
        let x = augment(sample(false), &spec, 1, 0, step, 0);
        let y = augment(sample(false), &spec, 1, 1, step, 0);
        differs |= x.net_input != y.net_input;
    }
    assert!(differs, "the two branches draw the same augmentation");
    // With default p = 0.5, flips happen about half the time.
    let flips = (0..200)
        .filter(|&s| augment(sample(false), &AugmentSpec::default(), 7, 0, s, 0).flipped)
        .count();
    assert!((60..140).contains(&flips), "{flips} flips of 200");
}

#[test]
fn spec_defaults_are_monodepth2_values() {
    let s: AugmentSpec = serde_json::from_str("{}").expect("defaults");
    assert_eq!(s, AugmentSpec::default());
    assert!(s.flip && s.color_jitter && !s.instance_noise);
    assert_eq!((s.p_flip, s.p_jitter), (0.5, 0.5));
    assert_eq!(
        (s.brightness, s.contrast, s.saturation, s.hue),
        (0.2, 0.2, 0.2, 0.1)
    );
    let none = augment(sample(false), &AugmentSpec::none(), 1, 0, 0, 0);
    assert!(!none.flipped && none.jitter.is_none() && none.noise.is_none());
    assert_eq!(none.net_input, none.sample.frames);
}
