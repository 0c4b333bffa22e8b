//! Checks of the Kubernetes manifests in `deploy/k8s/`: as written (parsing, wiring, probes, the example job)
//! and as kustomize renders both variants, against the Kubernetes schemas, strictly.

use mdd_common::spec::JobSpec;
use mdd_e2e::deploy::{
    base_manifests, container_port, containers, env_value, find, flag_value, health_listen_addr,
    host_of, http_get_paths, is_workload, k8s_dir, kustomization_resources, name_of, port_of, read,
    run_tool, seq_of, str_of, strings, tool_or_skip, yaml_file, COORDINATOR_HTTP_PATHS,
    HEALTH_PATHS, K8S_TOKEN_FILE, KUBERNETES_VERSION, LIVENESS_PATH, READINESS_PATH,
};
use serde_yaml::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

#[test]
fn kubernetes_manifests_parse_and_the_kustomization_lists_each_of_them() {
    let base = k8s_dir().join("base");
    let listed: BTreeSet<PathBuf> = kustomization_resources(&base).into_iter().collect();
    for file in &listed {
        assert!(
            file.is_file(),
            "base/kustomization.yaml lists {}, which does not exist",
            file.display()
        );
    }
    let entries =
        std::fs::read_dir(&base).unwrap_or_else(|e| panic!("cannot list {}: {e}", base.display()));
    for entry in entries {
        let path = entry.expect("a directory entry of deploy/k8s/base").path();
        if path.extension().is_some_and(|e| e == "yaml") && !path.ends_with("kustomization.yaml") {
            assert!(
                listed.contains(&path),
                "{} is not listed in base/kustomization.yaml",
                path.display()
            );
        }
    }
    for dir in [k8s_dir(), base.clone(), k8s_dir().join("gpu")] {
        for entry in std::fs::read_dir(&dir).expect("the k8s directories exist") {
            let path = entry.expect("a directory entry").path();
            if path.extension().is_some_and(|e| e == "yaml") {
                assert!(
                    !yaml_file(&path).is_empty(),
                    "{} holds no YAML document",
                    path.display()
                );
            }
        }
    }
    let kinds: BTreeSet<String> = base_manifests()
        .iter()
        .map(|(_, d)| str_of(&d["kind"], "kind").to_string())
        .collect();
    for kind in ["Namespace", "StatefulSet", "Service", "Deployment"] {
        assert!(kinds.contains(kind), "the base has no {kind}");
    }
}

#[test]
fn probes_name_the_served_health_endpoints_on_the_served_ports() {
    let docs: Vec<Value> = base_manifests().into_iter().map(|(_, d)| d).collect();
    let workloads: Vec<&Value> = docs.iter().filter(|d| is_workload(d)).collect();
    assert_eq!(
        workloads.len(),
        3,
        "the coordinator StatefulSet and one Deployment per branch"
    );
    for workload in workloads {
        for c in containers(workload) {
            let who = format!("{} container {:?}", name_of(workload), c["name"]);
            let args = strings(&c["args"], "args");
            let served_port = port_of(health_listen_addr(&args));
            for (probe, expected, required) in [
                ("startupProbe", LIVENESS_PATH, false),
                ("livenessProbe", LIVENESS_PATH, true),
                ("readinessProbe", READINESS_PATH, true),
            ] {
                let get = &c[probe]["httpGet"];
                if get.is_null() {
                    assert!(!required, "{who} has no {probe}");
                    continue;
                }
                let path = str_of(&get["path"], "httpGet.path");
                assert!(
                    HEALTH_PATHS.contains(&path),
                    "{who}: {probe} path {path} is not served"
                );
                assert_eq!(path, expected, "{who}: {probe}");
                let port = match &get["port"] {
                    Value::String(name) => container_port(c, name),
                    Value::Number(n) => n
                        .as_u64()
                        .and_then(|p| u16::try_from(p).ok())
                        .expect("a port"),
                    other => panic!("{who}: {probe} port {other:?}"),
                };
                assert_eq!(
                    port, served_port,
                    "{who}: {probe} probes a port the binary does not listen on"
                );
            }
        }
    }
    // Wherever an HTTP probe appears (any container list, any variant), it names exactly the served paths.
    let mut named = BTreeSet::new();
    for doc in &docs {
        http_get_paths(doc, &mut named);
    }
    for doc in yaml_file(&k8s_dir().join("gpu/worker-gpu.yaml")) {
        http_get_paths(&doc, &mut named);
    }
    let served: BTreeSet<String> = HEALTH_PATHS.iter().map(|p| p.to_string()).collect();
    assert_eq!(named, served, "the probe paths named in deploy/k8s");

    let coordinator = find(&docs, "StatefulSet", "mdd-coordinator");
    let annotations = &coordinator["spec"]["template"]["metadata"]["annotations"];
    let scrape_path = str_of(&annotations["prometheus.io/path"], "prometheus.io/path");
    assert!(
        COORDINATOR_HTTP_PATHS.contains(&scrape_path),
        "{scrape_path} is not served"
    );
}

#[test]
fn workloads_are_wired_to_each_other_the_token_and_their_volumes() {
    let docs: Vec<Value> = base_manifests().into_iter().map(|(_, d)| d).collect();
    let coordinator = find(&docs, "StatefulSet", "mdd-coordinator");
    let service = find(&docs, "Service", "mdd-coordinator");
    let headless = find(
        &docs,
        "Service",
        str_of(&coordinator["spec"]["serviceName"], "serviceName"),
    );
    assert!(
        headless["spec"]["clusterIP"].as_str() == Some("None"),
        "the governing Service is headless"
    );
    assert_eq!(
        coordinator["spec"]["replicas"].as_u64(),
        Some(1),
        "one coordinator owns the store"
    );

    let c = &containers(coordinator)[0];
    let args = strings(&c["args"], "coordinator args");
    let grpc_port = port_of(flag_value(&args, "--grpc-addr").expect("--grpc-addr"));
    let http_port = port_of(flag_value(&args, "--http-addr").expect("--http-addr"));
    assert_eq!(container_port(c, "grpc"), grpc_port);
    assert_eq!(container_port(c, "http"), http_port);
    let service_ports: Vec<(u64, &str)> = seq_of(&service["spec"]["ports"], "Service ports")
        .iter()
        .map(|p| {
            (
                p["port"].as_u64().expect("a port number"),
                str_of(&p["targetPort"], "targetPort"),
            )
        })
        .collect();
    assert!(
        service_ports.contains(&(50051, "grpc")),
        "Service mdd-coordinator exposes gRPC 50051: {service_ports:?}"
    );
    assert!(
        service_ports.contains(&(8080, "http")),
        "Service mdd-coordinator exposes HTTP 8080: {service_ports:?}"
    );

    // The store lives on the claim template's volume, at the path --data-dir names.
    let claim = str_of(
        &seq_of(
            &coordinator["spec"]["volumeClaimTemplates"],
            "volumeClaimTemplates",
        )[0]["metadata"]["name"],
        "claim name",
    );
    let data_dir = flag_value(&args, "--data-dir").expect("--data-dir");
    let mounts = seq_of(&c["volumeMounts"], "volumeMounts");
    assert!(
        mounts.iter().any(|m| m["name"].as_str() == Some(claim) && m["mountPath"].as_str() == Some(data_dir)),
        "--data-dir {data_dir} is not the mount of the claim {claim}"
    );

    let workloads: Vec<&Value> = docs.iter().filter(|d| is_workload(d)).collect();
    for w in &workloads {
        let pod = &w["spec"]["template"]["spec"];
        let token_volume = seq_of(&pod["volumes"], "volumes")
            .iter()
            .find(|v| v["secret"]["secretName"].as_str() == Some("mdd-token"))
            .unwrap_or_else(|| panic!("{} does not mount the Secret mdd-token", name_of(w)));
        for c in containers(w) {
            let who = format!("{} container {:?}", name_of(w), c["name"]);
            let env = seq_of(&c["env"], "env");
            let token_file = env
                .iter()
                .find(|e| e["name"].as_str() == Some("MDD_TOKEN_FILE"))
                .map(|e| str_of(&e["value"], "MDD_TOKEN_FILE"))
                .unwrap_or_else(|| panic!("{who} does not set MDD_TOKEN_FILE"));
            assert_eq!(token_file, K8S_TOKEN_FILE, "{who}");
            let mount = seq_of(&c["volumeMounts"], "volumeMounts")
                .iter()
                .find(|m| m["name"] == token_volume["name"])
                .unwrap_or_else(|| panic!("{who} does not mount the token volume"));
            assert_eq!(
                format!("{}/token", str_of(&mount["mountPath"], "mountPath")),
                token_file,
                "{who}: MDD_TOKEN_FILE is not the mounted key `token`"
            );
            for (kind, resource) in [
                ("requests", "cpu"),
                ("requests", "memory"),
                ("limits", "cpu"),
                ("limits", "memory"),
            ] {
                assert!(
                    !c["resources"][kind][resource].is_null(),
                    "{who} has no {kind}.{resource}"
                );
            }
            assert_eq!(
                c["securityContext"]["allowPrivilegeEscalation"].as_bool(),
                Some(false),
                "{who}"
            );
        }
        assert_eq!(
            pod["securityContext"]["runAsNonRoot"].as_bool(),
            Some(true),
            "{}",
            name_of(w)
        );
    }

    // Workers dial the coordinator's Service on its gRPC port.
    for branch in ["sup", "unsup"] {
        let worker = find(&docs, "Deployment", &format!("mdd-worker-{branch}"));
        let wargs = strings(&containers(worker)[0]["args"], "worker args");
        assert_eq!(flag_value(&wargs, "--branch"), Some(branch));
        let url = flag_value(&wargs, "--coordinator").expect("--coordinator");
        assert_eq!(
            host_of(url),
            str_of(&service["metadata"]["name"], "Service name"),
            "{url}"
        );
        assert_eq!(port_of(url), grpc_port, "{url}");
        assert!(worker["spec"]["replicas"].as_u64().is_some_and(|r| r >= 1));
    }
}

#[test]
fn the_dashboard_asks_for_the_token_and_every_workload_keeps_to_the_data_volume() {
    let docs: Vec<Value> = base_manifests().into_iter().map(|(_, d)| d).collect();
    let coordinator = find(&docs, "StatefulSet", "mdd-coordinator");
    let args = strings(&containers(coordinator)[0]["args"], "coordinator args");
    // The coordinator listens on all interfaces: its dashboard must not be anonymous, nor serve without the
    // token.
    for open in ["--dashboard-anonymous", "--no-auth", "--any-data-path"] {
        assert!(
            !args.iter().any(|a| a == open),
            "the coordinator runs with {open}"
        );
    }
    for w in docs.iter().filter(|d| is_workload(d)) {
        for c in containers(w) {
            let args = strings(&c["args"], "args");
            let who = format!("{} container {:?}", name_of(w), c["name"]);
            let root = flag_value(&args, "--data-root")
                .unwrap_or_else(|| panic!("{who} has no --data-root: a job could name any file"));
            let mount = seq_of(&c["volumeMounts"], "volumeMounts")
                .iter()
                .find(|m| m["mountPath"].as_str() == Some(root))
                .unwrap_or_else(|| panic!("{who}: --data-root {root} is not a mounted volume"));
            assert_eq!(mount["readOnly"].as_bool(), Some(true), "{who}");
            assert!(
                !K8S_TOKEN_FILE.starts_with(&format!("{root}/")),
                "{who}: the token lies under the data root"
            );
        }
    }
}

#[test]
fn the_two_worker_deployments_differ_only_in_their_branch() {
    let base = k8s_dir().join("base");
    let sup = read(&base.join("worker-sup-deployment.yaml"));
    let unsup = read(&base.join("worker-unsup-deployment.yaml"));
    // Swap the branch names in one of them: what remains must be the same text.
    let swapped: String = sup
        .split("unsup")
        .map(|part| part.replace("sup", "\u{0}"))
        .collect::<Vec<_>>()
        .join("sup")
        .replace('\u{0}', "unsup");
    assert_eq!(swapped, unsup, "edit both worker Deployments alike");
}

#[test]
fn the_example_job_is_a_valid_spec() {
    let path = k8s_dir().join("base/example-job.toml");
    let spec =
        JobSpec::from_toml(&read(&path)).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    spec.validate(&[])
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let docs = yaml_file(&k8s_dir().join("base/kustomization.yaml"));
    let generated = seq_of(&docs[0]["configMapGenerator"], "configMapGenerator");
    assert!(
        generated.iter().any(|g| strings(&g["files"], "files")
            .iter()
            .any(|f| f == "example-job.toml")),
        "the example job is not turned into a ConfigMap"
    );
}

/// Render deploy/k8s and deploy/k8s/gpu with a throw-away token, as `kubectl apply -k` would.
fn render(kubectl: &Path) -> (tempfile::TempDir, PathBuf, PathBuf) {
    fn copy_tree(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).expect("create a directory in the temp dir");
        for entry in std::fs::read_dir(from)
            .unwrap_or_else(|e| panic!("cannot list {}: {e}", from.display()))
        {
            let entry = entry.expect("a directory entry");
            let (src, dst) = (entry.path(), to.join(entry.file_name()));
            if entry.file_name() == "secrets" {
                continue; // a real token never leaves its place
            } else if src.is_dir() {
                copy_tree(&src, &dst);
            } else {
                std::fs::copy(&src, &dst)
                    .unwrap_or_else(|e| panic!("cannot copy {}: {e}", src.display()));
            }
        }
    }
    let tmp = tempfile::tempdir().expect("a temp dir");
    let k8s = tmp.path().join("k8s");
    copy_tree(&k8s_dir(), &k8s);
    std::fs::create_dir_all(k8s.join("base/secrets")).expect("create the secrets dir");
    std::fs::write(k8s.join("base/secrets/token"), "test-token-not-a-secret\n")
        .expect("write the test token");
    let render_variant = |variant: &str, dir: &Path| -> PathBuf {
        let rendered = run_tool(
            kubectl,
            &["kustomize", dir.to_str().expect("a UTF-8 temp path")],
            &format!("kubectl kustomize ({variant})"),
        );
        let out = tmp.path().join(format!("rendered-{variant}.yaml"));
        std::fs::write(&out, rendered).expect("write the rendered manifests");
        out
    };
    let cpu = render_variant("cpu", &k8s);
    let gpu = render_variant("gpu", &k8s.join("gpu"));
    (tmp, cpu, gpu)
}

#[test]
fn kustomize_renders_both_variants_and_the_gpu_switch_only_touches_the_workers() {
    let Some(kubectl) = tool_or_skip("kubectl", "rendering deploy/k8s with kustomize") else {
        return;
    };
    let (_tmp, cpu_file, gpu_file) = render(&kubectl);
    let cpu = yaml_file(&cpu_file);
    let gpu = yaml_file(&gpu_file);
    assert_eq!(cpu.len(), gpu.len(), "the GPU variant has the same objects");
    for doc in &cpu {
        if doc["kind"].as_str() != Some("Namespace") {
            assert_eq!(
                doc["metadata"]["namespace"].as_str(),
                Some("mdd"),
                "{} is outside mdd",
                name_of(doc)
            );
        }
    }
    for doc in cpu.iter().filter(|d| is_workload(d)) {
        for c in containers(doc) {
            assert!(
                c["resources"]["limits"]["nvidia.com/gpu"].is_null(),
                "{}: GPU in the CPU variant",
                name_of(doc)
            );
            assert_eq!(env_value(c, "MDD_DEVICE"), None, "{}", name_of(doc));
        }
    }
    // The generated ConfigMap carries the example job, and the workloads refer to the generated names.
    let job = cpu
        .iter()
        .find(|d| d["kind"].as_str() == Some("ConfigMap"))
        .map(|d| str_of(&d["data"]["example-job.toml"], "example-job.toml"))
        .expect("a ConfigMap with the example job");
    JobSpec::from_toml(job).expect("the rendered example job parses");
    let secret = cpu
        .iter()
        .find(|d| d["kind"].as_str() == Some("Secret"))
        .map(|d| str_of(&d["metadata"]["name"], "Secret name").to_string())
        .expect("the generated token Secret");
    assert!(secret.starts_with("mdd-token-"), "{secret}");
    for doc in gpu.iter().filter(|d| is_workload(d)) {
        let c = &containers(doc)[0];
        let image = str_of(&c["image"], "image");
        let pod = &doc["spec"]["template"]["spec"];
        let mounts_secret = seq_of(&pod["volumes"], "volumes")
            .iter()
            .any(|v| v["secret"]["secretName"].as_str() == Some(secret.as_str()));
        assert!(mounts_secret, "{} does not mount {secret}", name_of(doc));
        if doc["kind"].as_str() == Some("Deployment") {
            for kind in ["requests", "limits"] {
                assert_eq!(
                    c["resources"][kind]["nvidia.com/gpu"].as_u64(),
                    Some(1),
                    "{} {kind}",
                    name_of(doc)
                );
            }
            assert!(
                image.starts_with("mdd-depth-cuda:"),
                "{}: {image}",
                name_of(doc)
            );
            assert!(!seq_of(&pod["tolerations"], "tolerations").is_empty());
            // The worker's --device comes from MDD_DEVICE (clap `env`); an explicit flag would override it.
            let args = strings(&c["args"], "args");
            assert_eq!(flag_value(&args, "--device"), None, "{}", name_of(doc));
            assert_eq!(
                env_value(c, "MDD_DEVICE"),
                Some("cuda"),
                "{}: the GPU worker trains on the GPU",
                name_of(doc)
            );
        } else {
            assert!(
                image.starts_with("mdd-depth:"),
                "the coordinator keeps the CPU image: {image}"
            );
        }
    }
}

#[test]
fn manifests_pass_the_kubernetes_schemas_strictly() {
    let Some(validator) = tool_or_skip("kubernetes-validate", "the Kubernetes schema validation")
    else {
        return;
    };
    let written: Vec<String> = kustomization_resources(&k8s_dir().join("base"))
        .iter()
        .map(|p| p.to_str().expect("a UTF-8 path").to_string())
        .collect();
    let mut args = vec!["--strict", "--kubernetes-version", KUBERNETES_VERSION];
    args.extend(written.iter().map(String::as_str));
    run_tool(
        &validator,
        &args,
        "kubernetes-validate on the manifests as written",
    );

    let Some(kubectl) = tool_or_skip("kubectl", "the schema validation of the rendered variants")
    else {
        return;
    };
    let (_tmp, cpu, gpu) = render(&kubectl);
    let report = run_tool(
        &validator,
        &[
            "--strict",
            "--kubernetes-version",
            KUBERNETES_VERSION,
            cpu.to_str().expect("a UTF-8 path"),
            gpu.to_str().expect("a UTF-8 path"),
        ],
        "kubernetes-validate on the rendered variants",
    );
    // Every rendered object was checked against a schema (an unknown kind only warns).
    let objects = yaml_file(&cpu).len() + yaml_file(&gpu).len();
    assert_eq!(
        report.matches(" passed for resource ").count(),
        objects,
        "{report}"
    );
}

/// The GPU overlay sets MDD_DEVICE; the worker reads it as its `--device` (a name no flag gave reaches the
/// device parser, which refuses it by name before the worker dials the coordinator).
#[test]
fn the_worker_takes_its_device_from_mdd_device() {
    let worker = mdd_e2e::binary("worker").expect("the worker binary");
    let out = std::process::Command::new(&worker)
        .args(["--branch", "sup", "--coordinator", "http://127.0.0.1:9"])
        .env("MDD_DEVICE", "tpu:3")
        .env("MDD_TOKEN", mdd_e2e::TEST_TOKEN)
        .env_remove("MDD_TOKEN_FILE")
        .output()
        .expect("running the worker");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("\"tpu:3\"") && stderr.contains("expected cpu, cuda or cuda:N"),
        "{stderr}"
    );
}
