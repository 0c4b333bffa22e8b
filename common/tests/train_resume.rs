//! A trainer restored from a checkpoint continues exactly as the one that saved it: the same
//! weights, BatchNorm statistics and Adam moments after the next step (the moments are updated in
//! place, so the restored ones must be the trainer's own copies).

use candle_core::Device;
use mdd_common::job::open_job_data;
use mdd_common::spec::{Branch, JobSpec};
use mdd_common::train::BranchTrainer;

mod support;
use support::checkpoint_tensors as tensors;

const SPEC: &str = r#"
kind = "mutual"
seed = 5
[dataset]
source = "synthetic"
width = 96
height = 64
drives = 2
frames_per_drive = 6
[model]
encoder_width = 0.125
decoder_width = 0.25
[schedule]
steps = 10
batch_size = 2
lr = 1e-3
"#;

#[test]
fn a_restored_trainer_takes_the_same_next_step() {
    let spec = JobSpec::from_toml(SPEC).unwrap();
    spec.validate(&[]).unwrap();
    let data = open_job_data(&spec, Branch::Sup).unwrap();
    let batch = || vec![data.train.get(0).unwrap(), data.train.get(1).unwrap()];
    let mut a = BranchTrainer::new(&spec, Branch::Sup, &Device::Cpu).unwrap();
    for step in 0..2 {
        a.step(step, batch(), None).unwrap();
    }
    let saved = a.save_checkpoint().unwrap();
    let at_save = tensors(&a);
    assert!(at_save.keys().any(|k| k.starts_with("adam.m/")));

    let mut b = BranchTrainer::new(&spec, Branch::Sup, &Device::Cpu).unwrap();
    b.load_checkpoint(&saved).unwrap();
    assert_eq!(tensors(&b), at_save, "the restored state differs");

    a.step(2, batch(), None).unwrap();
    b.step(2, batch(), None).unwrap();
    let (ta, tb) = (tensors(&a), tensors(&b));
    assert_ne!(ta, at_save, "the step changed nothing");
    for (name, va) in &ta {
        assert_eq!(Some(va), tb.get(name), "{name} differs after the next step");
    }
}
