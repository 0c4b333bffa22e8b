//! What README.md and examples/ promise about job specs stays true.

use mdd_common::spec::{DataSource, JobSpec};
use std::path::Path;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the coordinator crate lies in the workspace")
}

#[test]
fn readme_shows_the_defaults_coordinator_defaults_prints() {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let begin = readme
        .find("<!-- defaults:begin -->")
        .expect("README.md has a defaults block");
    let end = readme.find("<!-- defaults:end -->").unwrap();
    let block = &readme[begin..end];
    let toml_start = block.find("```toml\n").unwrap() + "```toml\n".len();
    let toml_end = block.rfind("```").unwrap();
    let shown = &block[toml_start..toml_end];
    assert_eq!(
        shown,
        JobSpec::default().to_toml(),
        "README.md's defaults block is stale: paste the output of `coordinator defaults`"
    );
    // And it is itself a valid spec that means the defaults.
    assert_eq!(JobSpec::from_toml(shown).unwrap(), JobSpec::default());
}

#[test]
fn every_example_parses_and_the_synthetic_ones_validate() {
    let mut seen = 0;
    for entry in std::fs::read_dir(repo().join("examples")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let spec = JobSpec::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        if spec.dataset.source == DataSource::Synthetic {
            spec.validate(&[])
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        }
        seen += 1;
    }
    assert!(
        seen >= 5,
        "examples/ holds the default, a KITTI job and the baselines"
    );
}
