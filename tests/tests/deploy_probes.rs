//! The HTTP paths the Kubernetes probes of `deploy/k8s/base` name, requested from a running coordinator and
//! one worker per branch: each must answer 200.

use mdd_e2e::deploy::{
    base_manifests, containers, flag_value, http_get_paths, is_workload, name_of, strings,
};
use serde_yaml::Value;
use std::collections::BTreeSet;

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
