//! Checks of `deploy/`: the Kubernetes manifests (as written and as kustomize renders both variants) against
//! the Kubernetes schemas, the Dockerfiles with hadolint, `compose.yaml` against the compose specification,
//! and that every probe and healthcheck names an endpoint the binaries serve, on the port they serve it on.
//!
//! The external tools (`kubectl` for `kubectl kustomize`, `kubernetes-validate`, `hadolint`) are looked up in
//! the virtual environment `deploy/ci-tools.sh` creates (`target/ci-tools/venv`), then on `PATH`. When one is
//! missing, the checks that need it fail if `CI` is set and are skipped with a notice otherwise; the checks
//! that need no tool always run.

use mdd_common::spec::JobSpec;
use serde_yaml::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Kubernetes version whose schemas the manifests must pass, strictly (no unknown fields).
const KUBERNETES_VERSION: &str = "1.33.0";

/// The HTTP paths served for health by the coordinator (on `--http-addr`) and the worker (on `--health-addr`).
const LIVENESS_PATH: &str = "/healthz";
const READINESS_PATH: &str = "/readyz";
const HEALTH_PATHS: [&str; 2] = [LIVENESS_PATH, READINESS_PATH];
/// Every path the coordinator serves on `--http-addr` that a manifest may name (the dashboard is `/`).
const COORDINATOR_HTTP_PATHS: [&str; 4] = ["/", LIVENESS_PATH, READINESS_PATH, "/metrics"];

/// Where the token is mounted and what MDD_TOKEN_FILE must say (Kubernetes; compose uses /run/secrets).
const K8S_TOKEN_FILE: &str = "/var/run/secrets/mdd/token";
const COMPOSE_TOKEN_FILE: &str = "/run/secrets/mdd_token";

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate lives one level below the workspace root")
        .to_path_buf()
}

fn deploy_dir() -> PathBuf {
    repo_root().join("deploy")
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// All YAML documents of a (possibly multi-document) text.
fn yaml_documents(text: &str, origin: &str) -> Vec<Value> {
    use serde::Deserialize;
    serde_yaml::Deserializer::from_str(text)
        .map(|doc| {
            Value::deserialize(doc).unwrap_or_else(|e| panic!("{origin} is not valid YAML: {e}"))
        })
        .filter(|v| !v.is_null())
        .collect()
}

fn yaml_file(path: &Path) -> Vec<Value> {
    yaml_documents(&read(path), &path.display().to_string())
}

fn str_of<'a>(v: &'a Value, what: &str) -> &'a str {
    v.as_str()
        .unwrap_or_else(|| panic!("{what} should be a string, found {v:?}"))
}

fn seq_of<'a>(v: &'a Value, what: &str) -> &'a [Value] {
    v.as_sequence()
        .map(Vec::as_slice)
        .unwrap_or_else(|| panic!("{what} should be a list, found {v:?}"))
}

fn strings(v: &Value, what: &str) -> Vec<String> {
    seq_of(v, what)
        .iter()
        .map(|s| match s {
            Value::String(s) => s.clone(),
            Value::Number(n) => n.to_string(),
            other => panic!("{what} should hold strings, found {other:?}"),
        })
        .collect()
}

/// The value following `flag` in an argument list.
fn flag_value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

/// The port of a `HOST:PORT` listen address or of an `http://HOST:PORT[/...]` URL.
fn port_of(addr: &str) -> u16 {
    let rest = addr.split_once("://").map_or(addr, |(_, r)| r);
    let host_port = rest.split('/').next().unwrap_or(rest);
    let (_, port) = host_port
        .rsplit_once(':')
        .unwrap_or_else(|| panic!("{addr} has no port"));
    port.parse()
        .unwrap_or_else(|e| panic!("{addr}: port is not a number: {e}"))
}

fn host_of(url: &str) -> &str {
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    rest.split([':', '/']).next().unwrap_or(rest)
}

fn path_of(url: &str) -> String {
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    rest.find('/')
        .map_or("/".to_string(), |i| rest[i..].to_string())
}

// ---------------------------------------------------------------------------------------------------------
// External tools

/// Whether missing tools must fail the run rather than skip their checks.
fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

fn find_tool(name: &str) -> Option<PathBuf> {
    let in_venv = repo_root().join("target/ci-tools/venv/bin").join(name);
    if in_venv.is_file() {
        return Some(in_venv);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(name))
        .find(|candidate| candidate.is_file())
}

/// The tool, or `None` (with a notice) when it is missing outside CI; missing in CI is a failure.
fn tool_or_skip(name: &str, checks: &str) -> Option<PathBuf> {
    if let Some(found) = find_tool(name) {
        return Some(found);
    }
    assert!(
        !in_ci(),
        "{name} is needed for {checks} but was found neither in target/ci-tools/venv/bin nor on PATH; \
         CI is set, so the check is not skipped: run deploy/ci-tools.sh first"
    );
    eprintln!(
        "notice: {name} not found (target/ci-tools/venv/bin, PATH): skipping {checks}; \
         run deploy/ci-tools.sh to install it"
    );
    None
}

/// Run a tool and return its stdout; a non-zero exit fails the test with everything it printed.
fn run_tool(tool: &Path, args: &[&str], what: &str) -> String {
    let out = Command::new(tool)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", tool.display()));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{what} failed ({}): {} {}\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        out.status,
        tool.display(),
        args.join(" ")
    );
    stdout
}

// ---------------------------------------------------------------------------------------------------------
// Kubernetes

fn k8s_dir() -> PathBuf {
    deploy_dir().join("k8s")
}

/// The resource files a kustomization lists, as paths.
fn kustomization_resources(dir: &Path) -> Vec<PathBuf> {
    let docs = yaml_file(&dir.join("kustomization.yaml"));
    strings(&docs[0]["resources"], "resources")
        .into_iter()
        .map(|r| dir.join(r))
        .collect()
}

/// The manifests of the base, as written: (file, document).
fn base_manifests() -> Vec<(PathBuf, Value)> {
    kustomization_resources(&k8s_dir().join("base"))
        .into_iter()
        .flat_map(|file| {
            yaml_file(&file)
                .into_iter()
                .map(move |doc| (file.clone(), doc))
        })
        .collect()
}

fn name_of(doc: &Value) -> String {
    format!(
        "{}/{}",
        str_of(&doc["kind"], "kind"),
        str_of(&doc["metadata"]["name"], "metadata.name")
    )
}

fn find<'a>(docs: &'a [Value], kind: &str, name: &str) -> &'a Value {
    docs.iter()
        .find(|d| d["kind"].as_str() == Some(kind) && d["metadata"]["name"].as_str() == Some(name))
        .unwrap_or_else(|| panic!("no {kind}/{name} among the manifests"))
}

fn containers(workload: &Value) -> &[Value] {
    seq_of(
        &workload["spec"]["template"]["spec"]["containers"],
        "spec.template.spec.containers",
    )
}

fn is_workload(doc: &Value) -> bool {
    matches!(doc["kind"].as_str(), Some("Deployment" | "StatefulSet"))
}

/// The port of a container port named `name`.
fn container_port(container: &Value, name: &str) -> u16 {
    seq_of(&container["ports"], "ports")
        .iter()
        .find(|p| p["name"].as_str() == Some(name))
        .and_then(|p| p["containerPort"].as_u64())
        .and_then(|p| u16::try_from(p).ok())
        .unwrap_or_else(|| {
            panic!(
                "container {:?} declares no port named {name}",
                container["name"]
            )
        })
}

/// Every `httpGet.path` anywhere in a document.
fn http_get_paths(v: &Value, out: &mut BTreeSet<String>) {
    match v {
        Value::Mapping(m) => {
            for (key, value) in m {
                if key.as_str() == Some("httpGet") {
                    out.insert(str_of(&value["path"], "httpGet.path").to_string());
                }
                http_get_paths(value, out);
            }
        }
        Value::Sequence(items) => items.iter().for_each(|i| http_get_paths(i, out)),
        _ => {}
    }
}

/// The listen address a container's command gives its health endpoints.
fn health_listen_addr(args: &[String]) -> &str {
    flag_value(args, "--http-addr")
        .or_else(|| flag_value(args, "--health-addr"))
        .unwrap_or_else(|| panic!("{args:?} gives neither --http-addr nor --health-addr"))
}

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

// ---------------------------------------------------------------------------------------------------------
// Dockerfiles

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

// ---------------------------------------------------------------------------------------------------------
// compose

#[test]
fn compose_file_follows_the_compose_spec_and_wires_secret_volume_ports_and_healthchecks() {
    let path = deploy_dir().join("compose.yaml");
    let text = read(&path);
    let typed: compose_spec::Compose = serde_yaml::from_str(&text)
        .unwrap_or_else(|e| panic!("{} is not a valid compose file: {e}", path.display()));
    typed
        .validate_all()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));

    let doc = &yaml_documents(&text, "compose.yaml")[0];
    let services = &doc["services"];
    let secret = "mdd_token";
    assert!(
        !doc["secrets"][secret]["file"].is_null(),
        "the top-level secret {secret} comes from a file"
    );

    let coordinator = &services["coordinator"];
    let cargs = strings(&coordinator["command"], "coordinator command");
    assert_eq!(&cargs[..2], ["coordinator", "serve"]);
    let grpc_port = port_of(flag_value(&cargs, "--grpc-addr").expect("--grpc-addr"));
    let http_port = port_of(flag_value(&cargs, "--http-addr").expect("--http-addr"));
    let data_dir = flag_value(&cargs, "--data-dir").expect("--data-dir");
    let volumes = strings(&coordinator["volumes"], "coordinator volumes");
    let store = volumes
        .iter()
        .find(|v| v.split(':').nth(1) == Some(data_dir))
        .unwrap_or_else(|| panic!("no volume is mounted at --data-dir {data_dir}: {volumes:?}"));
    let volume_name = store.split(':').next().expect("a volume source");
    assert!(
        doc["volumes"]
            .as_mapping()
            .is_some_and(|m| m.contains_key(volume_name)),
        "{volume_name} is not a named volume"
    );
    let published = strings(&coordinator["ports"], "coordinator ports");
    let publishes = |port: u16| published.iter().any(|p| p.ends_with(&format!(":{port}")));
    assert!(
        publishes(http_port),
        "the dashboard port {http_port} is not published: {published:?}"
    );
    assert!(
        publishes(grpc_port),
        "the gRPC port {grpc_port} is not published: {published:?}"
    );

    for (name, branch) in [
        ("coordinator", None),
        ("worker-sup", Some("sup")),
        ("worker-unsup", Some("unsup")),
    ] {
        let service = &services[name];
        let args = strings(&service["command"], "command");
        assert!(
            strings(&service["secrets"], "secrets")
                .iter()
                .any(|s| s == secret),
            "{name} does not get the secret {secret}"
        );
        assert_eq!(
            service["environment"]["MDD_TOKEN_FILE"].as_str(),
            Some(COMPOSE_TOKEN_FILE),
            "{name}: MDD_TOKEN_FILE"
        );
        if let Some(branch) = branch {
            assert_eq!(args[0], "worker");
            assert_eq!(flag_value(&args, "--branch"), Some(branch), "{name}");
            let url = flag_value(&args, "--coordinator").expect("--coordinator");
            assert_eq!(host_of(url), "coordinator", "{name} dials {url}");
            assert_eq!(port_of(url), grpc_port, "{name} dials {url}");
        }
        let test = strings(&service["healthcheck"]["test"], "healthcheck.test");
        let url = test
            .iter()
            .find(|w| w.starts_with("http://"))
            .unwrap_or_else(|| panic!("{name}: the healthcheck names no URL: {test:?}"));
        assert!(
            HEALTH_PATHS.contains(&path_of(url).as_str()),
            "{name}: {url} is not served"
        );
        assert_eq!(
            port_of(url),
            port_of(health_listen_addr(&args)),
            "{name}: {url} is not where it listens"
        );
    }
}

/// Every HTTP probe path a workload of the base names, per branch of the product it runs ("coordinator" for
/// the StatefulSet, the worker's branch for the Deployments).
fn probe_paths_by_process() -> Vec<(String, BTreeSet<String>)> {
    let docs: Vec<Value> = base_manifests().into_iter().map(|(_, d)| d).collect();
    let mut out = Vec::new();
    for workload in docs.iter().filter(|d| is_workload(d)) {
        for c in containers(workload) {
            let args = strings(&c["args"], "args");
            let who = if args.iter().any(|a| a == "serve") {
                "coordinator".to_string()
            } else {
                flag_value(&args, "--branch")
                    .unwrap_or_else(|| panic!("{}: a worker without --branch", name_of(workload)))
                    .to_string()
            };
            let mut paths = BTreeSet::new();
            for probe in ["startupProbe", "livenessProbe", "readinessProbe"] {
                http_get_paths(&c[probe], &mut paths);
            }
            out.push((who, paths));
        }
    }
    out
}

#[test]
fn the_probed_endpoints_answer_on_a_running_coordinator_and_workers() {
    let mut cluster = mdd_e2e::Cluster::start("10s").unwrap();
    let sup = cluster.add_worker("sup").unwrap();
    let unsup = cluster.add_worker("unsup").unwrap();
    let by_process = probe_paths_by_process();
    assert_eq!(by_process.len(), 3, "{by_process:?}");
    for (who, paths) in by_process {
        assert!(!paths.is_empty(), "{who} has no HTTP probes");
        let addr = match who.as_str() {
            "coordinator" => cluster.http,
            "sup" => cluster.workers[sup].1,
            "unsup" => cluster.workers[unsup].1,
            other => panic!("unexpected workload {other}"),
        };
        for path in paths {
            let (code, body) = mdd_e2e::http_get(addr, &path).unwrap();
            assert_eq!(code, 200, "{who}: GET {path} answered {code}: {body}");
        }
    }
    // A path nobody serves is a 404, so the checks above are not vacuous.
    assert_eq!(
        mdd_e2e::http_get(cluster.http, "/no-such-probe").unwrap().0,
        404
    );
}
