//! The spec's own tests: defaults, the TOML round trip, the `[encoder]` alias, and the field each refusal
//! names.

use super::*;
use std::path::Path;

#[test]
fn f32_fields_are_written_as_typed_and_read_back_exactly() {
    let text = JobSpec::default().to_toml();
    for line in [
        "brightness = 0.2\n",
        "hue = 0.1\n",
        "noise_std = 0.02\n",
        "p_flip = 0.5\n",
    ] {
        assert!(text.contains(line), "{line:?} not in\n{text}");
    }
    let mut s = JobSpec::default();
    s.sup.augment.contrast = 0.123_456_78;
    s.unsup.augment.noise_std = 1e-7;
    assert_eq!(JobSpec::from_toml(&s.to_toml()).unwrap(), s);
}

#[test]
fn encoder_pretrained_is_model_pretrained() {
    let a = JobSpec::from_toml("[encoder]\npretrained = \"w/resnet18.pth\"\n").unwrap();
    let b = JobSpec::from_toml("[model]\npretrained = \"w/resnet18.pth\"\n").unwrap();
    assert_eq!(a, b);
    assert_eq!(
        a.model.pretrained.as_deref(),
        Some(Path::new("w/resnet18.pth"))
    );
    assert!(a.encoder.pretrained.is_none());
    // Stored once, under [model]; the text round-trips.
    let text = a.to_toml();
    assert!(!text.contains("[encoder]"), "{text}");
    assert_eq!(JobSpec::from_toml(&text).unwrap(), a);
    // Both spellings with the same file are fine; with two files, refused naming the key.
    let same = "[model]\npretrained = \"w.pth\"\n[encoder]\npretrained = \"w.pth\"\n";
    assert!(JobSpec::from_toml(same).is_ok());
    let two = "[model]\npretrained = \"a.pth\"\n[encoder]\npretrained = \"b.pth\"\n";
    let e = JobSpec::from_toml(two).unwrap_err();
    assert_eq!(e.field, "encoder.pretrained");
    assert!(
        e.message.contains("a.pth") && e.message.contains("b.pth"),
        "{e}"
    );
    // Only `pretrained` lives there.
    let e = JobSpec::from_toml("[encoder]\nwidth = 0.5\n").unwrap_err();
    assert!(e.to_string().contains("width"), "{e}");
}

#[test]
fn empty_spec_takes_the_papers_values() {
    let s = JobSpec::from_toml("").unwrap();
    assert_eq!(s.kind, JobKind::Mutual);
    assert_eq!(s.loss.mu_s, 3.0);
    assert_eq!(s.loss.mu_u, 0.03);
    assert_eq!(s.loss.lambda_s, 1.0);
    assert_eq!(s.loss.lambda_u, 0.05);
    assert_eq!(s.loss.lambda_smooth, 1e-3);
    assert_eq!(s.loss.alpha, 0.85);
    assert_eq!(s.loss.tau, 0.1);
    assert_eq!(s.schedule.lr, 1e-4);
    assert_eq!(s.schedule.beta1, 0.9);
    assert_eq!(s.schedule.beta2, 0.999);
    assert_eq!(s.schedule.batch_size, 16);
    assert_eq!((s.dataset.width, s.dataset.height), (640, 192));
    assert_eq!(s.loss.distill_variant, DistillVariant::Uw);
    assert_eq!(s.loss.unsup_mode, UnsupMode::MS);
    assert!(s.sup.augment.instance_noise && !s.unsup.augment.instance_noise);
    s.validate(&[]).unwrap();
    assert_eq!(JobSpec::default(), s);
}

#[test]
fn an_empty_section_takes_that_sections_defaults() {
    let s =
        JobSpec::from_toml("[dataset]\n[model]\n[schedule]\n[loss]\n[unsup]\n[unsup.augment]\n")
            .unwrap();
    assert_eq!(s, JobSpec::default());
}

#[test]
fn round_trips_through_toml() {
    let s = JobSpec::from_toml("name = \"a\"\n[loss]\ndistill_variant = \"ut\"\n").unwrap();
    let back = JobSpec::from_toml(&s.to_toml()).unwrap();
    assert_eq!(s, back);
}

#[test]
fn unknown_keys_are_named() {
    let err = JobSpec::from_toml("[schedule]\nlearning_rate = 0.1\n").unwrap_err();
    assert_eq!(err.field, "schedule.learning_rate");
    assert!(
        err.message.contains("unknown field `learning_rate`"),
        "{}",
        err.message
    );
    assert!(err.message.contains("line 2"), "{}", err.message);
    let err = JobSpec::from_toml("kindd = \"mutual\"\n").unwrap_err();
    assert_eq!(err.field, "kindd");
    let err = JobSpec::from_toml("[sup.augment]\nflipp = true\n").unwrap_err();
    assert_eq!(err.field, "sup.augment.flipp");
    let err = JobSpec::from_toml("[encoder]\nwidth = 0.5\n").unwrap_err();
    assert_eq!(err.field, "encoder.width");
}

#[test]
fn wrong_types_and_unknown_variants_are_named_by_their_path() {
    let cases = [
        (
            "[schedule]\nlr = \"fast\"\n",
            "schedule.lr",
            "invalid type: string \"fast\", expected f64",
        ),
        (
            "[loss]\ndistill_variant = \"fancy\"\n",
            "loss.distill_variant",
            "unknown variant `fancy`",
        ),
        ("kind = \"both\"\n", "kind", "unknown variant `both`"),
        (
            "[unsup.augment]\np_flip = true\n",
            "unsup.augment.p_flip",
            "expected f32",
        ),
        (
            "[schedule]\nlr_decay_steps = [10, \"x\"]\n",
            "schedule.lr_decay_steps[1]",
            "expected u64",
        ),
        (
            "sup = { augment = { hue = \"a\" } }\n",
            "sup.augment.hue",
            "expected f32",
        ),
        ("loss = 3\n", "loss", "expected struct LossSpec"),
    ];
    for (text, field, message) in cases {
        let err = JobSpec::from_toml(text).unwrap_err();
        assert_eq!(err.field, field, "{text}: {err}");
        assert!(err.message.contains(message), "{text}: {err}");
        // Each case's key is on its last line.
        let line = format!("(line {})", text.lines().count());
        assert!(err.message.ends_with(&line), "{text}: {err}");
    }
    // The line is the key's, also past other tables.
    let err = JobSpec::from_toml("name = \"a\"\n[model]\nscales = 2\n\n[loss]\ntau = \"x\"\n")
        .unwrap_err();
    assert_eq!(err.field, "loss.tau");
    assert!(err.message.ends_with("(line 6)"), "{err}");
}

#[test]
fn text_that_is_not_toml_names_the_spec() {
    let err = JobSpec::from_toml("[dataset\nwidth = 64\n").unwrap_err();
    assert_eq!(err.field, "<spec>");
    assert!(err.message.contains("line 1"), "{err}");
    let err = JobSpec::from_toml(&"#".repeat(MAX_SPEC_BYTES + 1)).unwrap_err();
    assert_eq!(err.field, "<spec>");
    assert!(err.message.contains("bytes"), "{err}");
}

#[test]
fn a_made_up_key_is_capped_in_the_field() {
    let key = "k".repeat(1000);
    let err = JobSpec::from_toml(&format!("[loss]\n{key} = 1\n")).unwrap_err();
    assert_eq!(err.field.chars().count(), MAX_FIELD_CHARS);
    assert!(err.field.starts_with("loss.kkk"), "{}", err.field);
}

#[test]
fn bad_values_name_their_field() {
    let cases = [
        ("[schedule]\nlr = -1e-4\n", "schedule.lr"),
        ("[dataset]\nwidth = 100\n", "dataset.width"),
        ("[loss]\nmu_s = 0.0\n", "loss.mu_s"),
        ("[schedule]\nbatch_size = 0\n", "schedule.batch_size"),
        ("[schedule]\nlr_decay_steps = [10, 5]\n", "schedule.lr_decay_steps"),
        ("[dataset]\nsource = \"kitti\"\nroot = \"/nonexistent/kitti\"\ntrain_split = \"t.txt\"\n", "dataset.root"),
        ("[dataset]\nsource = \"kitti\"\nroot = \"/tmp/../etc\"\ntrain_split = \"t.txt\"\n", "dataset.root"),
        ("[model]\nscales = 5\n", "model.scales"),
        ("[unsup.augment]\nhue = 0.9\n", "unsup.augment"),
        ("[sup.augment]\np_flip = 2.0\n", "sup.augment"),
        ("[schedule]\nkeep_checkpoints = 0\n", "schedule.keep_checkpoints"),
        ("[schedule]\nkeep_best = \"speed\"\n", "schedule.keep_best"),
        ("[schedule]\nmax_restarts = 5000\n", "schedule.max_restarts"),
    ];
    for (text, field) in cases {
        let err = JobSpec::from_toml(text)
            .and_then(|s| s.validate(&[]).map(|_| s))
            .unwrap_err();
        assert_eq!(err.field, field, "{text}: {err}");
    }
    let err = JobSpec::from_toml("[loss]\ndistill_variant = \"fancy\"\n").unwrap_err();
    assert!(err.message.contains("fancy"), "{err}");
}

#[test]
fn lr_step_decay() {
    let s = JobSpec::from_toml("[schedule]\nlr = 1e-4\nlr_decay_steps = [10, 20]\n").unwrap();
    assert_eq!(s.lr_at(0), 1e-4);
    assert!((s.lr_at(10) - 1e-5).abs() < 1e-18);
    assert!((s.lr_at(25) - 1e-6).abs() < 1e-19);
}

#[test]
fn a_sup_table_keeps_the_sup_branch_defaults_it_does_not_set() {
    // Setting another key of the sup branch's augmentation must not switch its instance noise off.
    let s = JobSpec::from_toml("[sup.augment]\np_flip = 0.3\n").unwrap();
    assert!(s.sup.augment.instance_noise);
    assert_eq!(s.sup.augment.p_flip, 0.3);
    let s = JobSpec::from_toml("[sup]\n").unwrap();
    assert!(s.sup.augment.instance_noise);
    let s = JobSpec::from_toml("[sup.augment]\ninstance_noise = false\n").unwrap();
    assert!(!s.sup.augment.instance_noise);
    // The unsup branch's default stays off.
    let s = JobSpec::from_toml("[unsup.augment]\np_flip = 0.3\n").unwrap();
    assert!(!s.unsup.augment.instance_noise);
    // A stored spec reads back as written.
    let mut off = JobSpec::default();
    off.sup.augment.instance_noise = false;
    assert_eq!(JobSpec::from_toml(&off.to_toml()).unwrap(), off);
}

#[test]
fn a_kitti_job_trains_on_the_annotated_depth_unless_it_asks_for_scans() {
    let kitti = "[dataset]\nsource = \"kitti\"\nroot = \"k\"\ntrain_split = \"t.txt\"\n";
    let s = JobSpec::from_toml(kitti).unwrap();
    assert_eq!(s.dataset.sparse, SparseKind::Annotated);
    let s = JobSpec::from_toml(&format!("{kitti}sparse = \"velodyne\"\n")).unwrap();
    assert_eq!(s.dataset.sparse, SparseKind::Velodyne);
    // Synthetic jobs keep single scans, with or without a [dataset] table.
    assert_eq!(
        JobSpec::from_toml("").unwrap().dataset.sparse,
        SparseKind::Velodyne
    );
    let s = JobSpec::from_toml("[dataset]\nwidth = 128\n").unwrap();
    assert_eq!(s.dataset.sparse, SparseKind::Velodyne);
    // A stored KITTI spec of either kind reads back as written.
    for kind in [SparseKind::Velodyne, SparseKind::Annotated] {
        let mut spec = JobSpec::from_toml(kitti).unwrap();
        spec.dataset.sparse = kind;
        assert_eq!(JobSpec::from_toml(&spec.to_toml()).unwrap(), spec);
    }
}

#[test]
fn retention_and_restart_settings_default_and_bound() {
    let s = ScheduleSpec::default();
    assert_eq!(
        (s.keep_checkpoints, s.keep_best.as_str(), s.max_restarts),
        (3, "abs_rel", 10)
    );
    for ok in ["", "a1", "ause", "aurg"] {
        let text = format!("[schedule]\nkeep_best = \"{ok}\"\n");
        JobSpec::from_toml(&text).unwrap().validate(&[]).unwrap();
    }
    // A padded decay list would make every job status carry it: refused past the cap.
    let steps: Vec<String> = (1..=MAX_LR_DECAY_STEPS + 1)
        .map(|i| i.to_string())
        .collect();
    let text = format!("[schedule]\nlr_decay_steps = [{}]\n", steps.join(", "));
    let err = JobSpec::from_toml(&text)
        .unwrap()
        .validate(&[])
        .unwrap_err();
    assert_eq!(err.field, "schedule.lr_decay_steps");
    assert!(err.message.contains("at most 64"), "{err}");
}
