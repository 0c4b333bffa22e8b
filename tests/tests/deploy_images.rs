//! Checks of the container images' Dockerfiles in `deploy/`: a non-root final stage whose HEALTHCHECK probes
//! a served path on an exposed port, and hadolint with `deploy/.hadolint.yaml`.

use mdd_e2e::deploy::{deploy_dir, path_of, read, run_tool, tool_or_skip, LIVENESS_PATH};
use std::collections::BTreeSet;
use std::path::Path;

/// The instructions of a Dockerfile, continuation lines joined: (INSTRUCTION, rest).
fn dockerfile_instructions(path: &Path) -> Vec<(String, String)> {
    let text = read(path);
    let mut out = Vec::new();
    let mut current = String::new();
    for line in text.lines() {
        let trimmed = line.trim();
        // Comment lines are dropped, also between continuation lines, as Docker does.
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        if let Some(head) = trimmed.strip_suffix('\\') {
            current.push_str(head);
            current.push(' ');
            continue;
        }
        current.push_str(trimmed);
        let (instr, rest) = current.split_once(' ').unwrap_or((current.as_str(), ""));
        out.push((instr.to_ascii_uppercase(), rest.trim().to_string()));
        current.clear();
    }
    out
}

/// The instructions of the last stage (the image that ships).
fn final_stage(path: &Path) -> Vec<(String, String)> {
    let all = dockerfile_instructions(path);
    let start = all.iter().rposition(|(i, _)| i == "FROM").expect("a FROM");
    all[start..].to_vec()
}

#[test]
fn dockerfiles_ship_a_non_root_image_whose_healthcheck_is_served() {
    for (file, ports) in [
        ("Dockerfile", &[50051, 8080, 8081][..]),
        ("Dockerfile.cuda", &[8081][..]),
    ] {
        let path = deploy_dir().join(file);
        let stage = final_stage(&path);
        let all = |name: &str| -> Vec<&str> {
            stage
                .iter()
                .filter(|(i, _)| i == name)
                .map(|(_, r)| r.as_str())
                .collect()
        };
        let user = *all("USER")
            .last()
            .unwrap_or_else(|| panic!("{file}: the final stage sets no USER"));
        let uid = user.split(':').next().unwrap_or(user);
        assert!(uid != "root" && uid != "0", "{file} runs as {user}");
        let exposed: BTreeSet<u16> = all("EXPOSE")
            .iter()
            .flat_map(|r| r.split_whitespace())
            .map(|p| {
                p.parse()
                    .unwrap_or_else(|e| panic!("{file}: EXPOSE {p}: {e}"))
            })
            .collect();
        assert_eq!(exposed, ports.iter().copied().collect(), "{file}: EXPOSE");
        let health = *all("HEALTHCHECK")
            .last()
            .unwrap_or_else(|| panic!("{file}: no HEALTHCHECK"));
        let url = health
            .split(['"', ' '])
            .find(|w| w.starts_with("http://"))
            .unwrap_or_else(|| panic!("{file}: the HEALTHCHECK names no URL: {health}"));
        assert_eq!(path_of(url), LIVENESS_PATH, "{file}: HEALTHCHECK {url}");
        // The port it probes by default is one the image serves.
        let default_port = all("ENV")
            .iter()
            .flat_map(|r| r.split_whitespace())
            .find_map(|kv| kv.strip_prefix("MDD_HEALTH_PORT="))
            .unwrap_or_else(|| panic!("{file}: no default MDD_HEALTH_PORT"));
        let default_port: u16 = default_port
            .parse()
            .unwrap_or_else(|e| panic!("{file}: MDD_HEALTH_PORT: {e}"));
        assert!(
            exposed.contains(&default_port),
            "{file}: MDD_HEALTH_PORT={default_port} is not exposed"
        );
        assert!(
            !all("VOLUME").is_empty() || file == "Dockerfile.cuda",
            "{file}: the store volume"
        );
    }
}

#[test]
fn dockerfiles_pass_hadolint() {
    let Some(hadolint) = tool_or_skip("hadolint", "linting the Dockerfiles") else {
        return;
    };
    let deploy = deploy_dir();
    let config = deploy.join(".hadolint.yaml");
    let files: Vec<String> = ["Dockerfile", "Dockerfile.cuda"]
        .iter()
        .map(|f| deploy.join(f).to_str().expect("a UTF-8 path").to_string())
        .collect();
    let mut args = vec![
        "--no-color",
        "--config",
        config.to_str().expect("a UTF-8 path"),
    ];
    args.extend(files.iter().map(String::as_str));
    run_tool(&hadolint, &args, "hadolint");
}

/// The CUDA image's worker must accept `--device cuda`: its build enables the worker's own `cuda` feature
/// (candle's CUDA backend features alone leave the worker refusing the device).
#[test]
fn the_cuda_image_builds_the_worker_with_its_cuda_feature() {
    let all = dockerfile_instructions(&deploy_dir().join("Dockerfile.cuda"));
    let default = all
        .iter()
        .filter(|(i, _)| i == "ARG")
        .find_map(|(_, rest)| rest.strip_prefix("CARGO_FEATURES="))
        .expect("an ARG CARGO_FEATURES with a default");
    let features: Vec<&str> = default
        .trim_matches('"')
        .split([',', ' '])
        .filter(|f| !f.is_empty())
        .collect();
    assert!(features.contains(&"cuda"), "CARGO_FEATURES={default}");
    let build = all
        .iter()
        .find(|(i, rest)| i == "RUN" && rest.contains("cargo build"))
        .map(|(_, rest)| rest.as_str())
        .expect("a RUN cargo build");
    assert!(build.contains("-p mdd-worker"), "{build}");
    assert!(
        build.contains("--features \"${CARGO_FEATURES}\"")
            || build.contains("--features ${CARGO_FEATURES}"),
        "the build does not pass CARGO_FEATURES to the worker: {build}"
    );
    // The worker's `cuda` feature is the one that turns candle's CUDA backend on.
    let manifest = read(&deploy_dir().join("../worker/Cargo.toml"));
    let cuda = manifest
        .lines()
        .find(|l| l.trim_start().starts_with("cuda ="))
        .expect("worker/Cargo.toml has a `cuda` feature");
    assert!(cuda.contains("\"candle-core/cuda\""), "{cuda}");
    assert!(cuda.contains("\"mdd-common/cuda\""), "{cuda}");
}
