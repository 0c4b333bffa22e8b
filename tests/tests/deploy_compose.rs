//! Checks of `deploy/compose.yaml`: parsed strictly against the compose specification, and its secret, store
//! volume, published ports, worker URLs and healthchecks wired to what the binaries serve.

use mdd_e2e::deploy::{
    deploy_dir, flag_value, health_listen_addr, host_of, path_of, port_of, read, strings,
    yaml_documents, COMPOSE_TOKEN_FILE, HEALTH_PATHS,
};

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
        // Every process confines job paths to the read-only data mount; the dashboard is not anonymous.
        let root = flag_value(&args, "--data-root")
            .unwrap_or_else(|| panic!("{name} has no --data-root: a job could name any file"));
        let mounts = strings(&service["volumes"], "volumes");
        assert!(
            mounts.iter().any(|m| m.ends_with(&format!(":{root}:ro"))),
            "{name}: --data-root {root} is not a read-only mount: {mounts:?}"
        );
        for open in ["--dashboard-anonymous", "--no-auth", "--any-data-path"] {
            assert!(!args.iter().any(|a| a == open), "{name} runs with {open}");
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
