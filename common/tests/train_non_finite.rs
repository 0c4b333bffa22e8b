//! Non-finite numbers never train the network: a step whose loss is not finite is refused (no weight or
//! Adam update), the report says so, and past `schedule.max_bad_steps` such steps the trainer fails with a
//! clear reason; a non-finite input pixel is refused up front, naming the sample.

use candle_core::Device;
use mdd_common::data::FrameId;
use mdd_common::job::open_job_data;
use mdd_common::peer::{Peer, PeerError, Prediction};
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::{BranchTrainer, TrainError};
use std::collections::BTreeMap;

mod support;

const SPEC: &str = r#"
kind = "mutual"
seed = 3
[dataset]
source = "synthetic"
width = 96
height = 64
drives = 3
frames_per_drive = 6
[model]
encoder_width = 0.125
decoder_width = 0.25
[schedule]
steps = 10
batch_size = 2
lr = 1e-3
max_bad_steps = 2
"#;

/// A peer whose predictions are ours, with NaN depth when `poison` is set (the coordinator's exchange
/// refuses such maps; this reaches the trainer directly).
struct Mirror {
    poison: bool,
}

impl Peer for Mirror {
    fn exchange(&mut self, ours: &Prediction) -> Result<Prediction, PeerError> {
        let mut p = ours.clone();
        if self.poison {
            p.depth.iter_mut().step_by(5).for_each(|d| *d = f32::NAN);
        }
        Ok(p)
    }
}

/// The learnable tensors of a checkpoint (BatchNorm running statistics left out: they follow the forward
/// pass, which runs before the loss is known).
fn weights(t: &BranchTrainer) -> BTreeMap<String, Vec<u8>> {
    let mut all = support::checkpoint_tensors(t);
    all.retain(|name, _| !name.contains("running_"));
    all
}

#[test]
fn non_finite_losses_are_refused_without_an_update_and_too_many_fail_the_branch() {
    let spec = JobSpec::from_toml(SPEC).unwrap();
    spec.validate(&[]).unwrap();
    let data = open_job_data(&spec, Branch::Sup).unwrap();
    let mut t = BranchTrainer::new(&spec, Branch::Sup, &Device::Cpu).unwrap();
    let batch = || vec![data.train.get(0).unwrap(), data.train.get(1).unwrap()];
    let mut good = Mirror { poison: false };
    let mut bad = Mirror { poison: true };

    let r = t.step(0, batch(), Some(&mut good)).unwrap();
    assert!(!r.non_finite, "{:?}", r.losses);
    let before = weights(&t);
    assert!(!before.is_empty());

    for step in 1..=2 {
        let r = t.step(step, batch(), Some(&mut bad)).unwrap();
        assert!(r.non_finite, "step {step}: {:?}", r.losses);
        assert!(r.losses["L_S,d"].is_nan(), "{:?}", r.losses);
        assert_eq!(weights(&t), before, "a refused step changed the weights");
    }
    // A good step still trains afterwards, and the refusals before it do not count against it.
    let r = t.step(3, batch(), Some(&mut good)).unwrap();
    assert!(!r.non_finite && r.losses["total"].is_finite());
    assert_ne!(weights(&t), before);

    // The third refused step is one too many (limit 2): the branch fails, naming count, limit and terms.
    match t.step(4, batch(), Some(&mut bad)) {
        Err(
            e @ TrainError::NonFinite {
                count: 3,
                limit: 2,
                step: 4,
                ..
            },
        ) => {
            let msg = e.to_string();
            assert!(
                msg.contains("non-finite") && msg.contains("L_S,d=NaN"),
                "{msg}"
            );
        }
        other => panic!("expected NonFinite, got {:?}", other.map(|r| r.losses)),
    }
}

#[test]
fn a_non_finite_pixel_is_refused_naming_the_sample() {
    let spec = JobSpec::from_toml(SPEC).unwrap();
    let data = open_job_data(&spec, Branch::Unsup).unwrap();
    let mut t = BranchTrainer::new(&spec, Branch::Unsup, &Device::Cpu).unwrap();
    let mut s = vec![data.train.get(0).unwrap(), data.train.get(1).unwrap()];
    let id = s[1].id.clone();
    s[1].frames.get_mut(&FrameId::Cur).unwrap().data[17] = f32::INFINITY;
    let before = weights(&t);
    let err = t
        .step(0, s, Some(&mut Mirror { poison: false }))
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains(&id) && msg.contains("non-finite pixel"),
        "{msg}"
    );
    assert_eq!(weights(&t), before);
    assert_eq!(t.next_step(), 0, "a refused batch is not a step");
}
