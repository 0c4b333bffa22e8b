//! What the checks of `deploy/` share (`tests/tests/deploy_*.rs`): where the files are, YAML and
//! command-line helpers, the endpoints the binaries serve, and the external tools the checks run.

use serde_yaml::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Kubernetes version whose schemas the manifests must pass, strictly (no unknown fields).
pub const KUBERNETES_VERSION: &str = "1.33.0";

/// The HTTP paths served for health by the coordinator (on `--http-addr`) and the worker (on `--health-addr`).
pub const LIVENESS_PATH: &str = "/healthz";
pub const READINESS_PATH: &str = "/readyz";
pub const HEALTH_PATHS: [&str; 2] = [LIVENESS_PATH, READINESS_PATH];
/// Every path the coordinator serves on `--http-addr` that a manifest may name (the dashboard is `/`).
pub const COORDINATOR_HTTP_PATHS: [&str; 4] = ["/", LIVENESS_PATH, READINESS_PATH, "/metrics"];

/// Where the token is mounted and what MDD_TOKEN_FILE must say (Kubernetes; compose uses /run/secrets).
pub const K8S_TOKEN_FILE: &str = "/var/run/secrets/mdd/token";
pub const COMPOSE_TOKEN_FILE: &str = "/run/secrets/mdd_token";

/// The workspace root (the parent of the tests crate).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate lives one level below the workspace root")
        .to_path_buf()
}

/// `deploy/` of the workspace.
pub fn deploy_dir() -> PathBuf {
    repo_root().join("deploy")
}

/// A file's text; a missing or unreadable file fails the test.
pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// All YAML documents of a (possibly multi-document) text.
pub fn yaml_documents(text: &str, origin: &str) -> Vec<Value> {
    use serde::Deserialize;
    serde_yaml::Deserializer::from_str(text)
        .map(|doc| {
            Value::deserialize(doc).unwrap_or_else(|e| panic!("{origin} is not valid YAML: {e}"))
        })
        .filter(|v| !v.is_null())
        .collect()
}

/// All YAML documents of a file.
pub fn yaml_file(path: &Path) -> Vec<Value> {
    yaml_documents(&read(path), &path.display().to_string())
}

/// A string value, or the test fails naming `what`.
pub fn str_of<'a>(v: &'a Value, what: &str) -> &'a str {
    v.as_str()
        .unwrap_or_else(|| panic!("{what} should be a string, found {v:?}"))
}

/// A list value, or the test fails naming `what`.
pub fn seq_of<'a>(v: &'a Value, what: &str) -> &'a [Value] {
    v.as_sequence()
        .map(Vec::as_slice)
        .unwrap_or_else(|| panic!("{what} should be a list, found {v:?}"))
}

/// A list of strings (numbers written as strings), or the test fails naming `what`.
pub fn strings(v: &Value, what: &str) -> Vec<String> {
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
pub fn flag_value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

/// The value of the environment variable `name` a container sets literally (`env[].value`), if it does.
pub fn env_value<'a>(container: &'a Value, name: &str) -> Option<&'a str> {
    container["env"]
        .as_sequence()?
        .iter()
        .find(|e| e["name"].as_str() == Some(name))
        .and_then(|e| e["value"].as_str())
}

/// The port of a `HOST:PORT` listen address or of an `http://HOST:PORT[/...]` URL.
pub fn port_of(addr: &str) -> u16 {
    let rest = addr.split_once("://").map_or(addr, |(_, r)| r);
    let host_port = rest.split('/').next().unwrap_or(rest);
    let (_, port) = host_port
        .rsplit_once(':')
        .unwrap_or_else(|| panic!("{addr} has no port"));
    port.parse()
        .unwrap_or_else(|e| panic!("{addr}: port is not a number: {e}"))
}

/// The host of an `http://HOST:PORT[/...]` URL.
pub fn host_of(url: &str) -> &str {
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    rest.split([':', '/']).next().unwrap_or(rest)
}

/// The path of an `http://HOST:PORT[/...]` URL (`/` when it has none).
pub fn path_of(url: &str) -> String {
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    rest.find('/')
        .map_or("/".to_string(), |i| rest[i..].to_string())
}

// ---------------------------------------------------------------------------------------------------------
// External tools

/// Whether missing tools must fail the run rather than skip their checks.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

/// A tool from the virtual environment of `deploy/ci-tools.sh`, else from `PATH`.
///
/// The external tools (`kubectl` for `kubectl kustomize`, `kubernetes-validate`, `hadolint`) are looked up in
/// the virtual environment `deploy/ci-tools.sh` creates (`target/ci-tools/venv`), then on `PATH`. When one is
/// missing, the checks that need it fail if `CI` is set and are skipped with a notice otherwise; the checks
/// that need no tool always run.
pub fn find_tool(name: &str) -> Option<PathBuf> {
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
pub fn tool_or_skip(name: &str, checks: &str) -> Option<PathBuf> {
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
pub fn run_tool(tool: &Path, args: &[&str], what: &str) -> String {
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

/// `deploy/k8s/`.
pub fn k8s_dir() -> PathBuf {
    deploy_dir().join("k8s")
}

/// The resource files a kustomization lists, as paths.
pub fn kustomization_resources(dir: &Path) -> Vec<PathBuf> {
    let docs = yaml_file(&dir.join("kustomization.yaml"));
    strings(&docs[0]["resources"], "resources")
        .into_iter()
        .map(|r| dir.join(r))
        .collect()
}

/// The manifests of the base, as written: (file, document).
pub fn base_manifests() -> Vec<(PathBuf, Value)> {
    kustomization_resources(&k8s_dir().join("base"))
        .into_iter()
        .flat_map(|file| {
            yaml_file(&file)
                .into_iter()
                .map(move |doc| (file.clone(), doc))
        })
        .collect()
}

/// `Kind/name` of a manifest.
pub fn name_of(doc: &Value) -> String {
    format!(
        "{}/{}",
        str_of(&doc["kind"], "kind"),
        str_of(&doc["metadata"]["name"], "metadata.name")
    )
}

/// The manifest of that kind and name; the test fails without it.
pub fn find<'a>(docs: &'a [Value], kind: &str, name: &str) -> &'a Value {
    docs.iter()
        .find(|d| d["kind"].as_str() == Some(kind) && d["metadata"]["name"].as_str() == Some(name))
        .unwrap_or_else(|| panic!("no {kind}/{name} among the manifests"))
}

/// The containers of a workload's pod template.
pub fn containers(workload: &Value) -> &[Value] {
    seq_of(
        &workload["spec"]["template"]["spec"]["containers"],
        "spec.template.spec.containers",
    )
}

/// Whether a manifest is a Deployment or a StatefulSet.
pub fn is_workload(doc: &Value) -> bool {
    matches!(doc["kind"].as_str(), Some("Deployment" | "StatefulSet"))
}

/// The port of a container port named `name`.
pub fn container_port(container: &Value, name: &str) -> u16 {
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
pub fn http_get_paths(v: &Value, out: &mut BTreeSet<String>) {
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
pub fn health_listen_addr(args: &[String]) -> &str {
    flag_value(args, "--http-addr")
        .or_else(|| flag_value(args, "--health-addr"))
        .unwrap_or_else(|| panic!("{args:?} gives neither --http-addr nor --health-addr"))
}
