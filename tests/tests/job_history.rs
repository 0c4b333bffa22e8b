//! A finished job's history and pictures, read back: `coordinator history --csv` and the dashboard's CSV
//! downloads parse (with an independent CSV reader) into one row per branch and step holding the values the
//! gRPC history has; then the coordinator is killed and started again on the same data dir, and the dashboard
//! serves the same gallery and the latest row's five pictures, byte for byte.

use mdd_e2e::{get_bytes, http_get, tiny_spec, Cluster};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

const STEPS: u64 = 6;

/// RFC 4180 records, read here independently of the coordinator's writer: fields split at commas outside
/// quotes, `""` inside quotes is a quote, records end at CRLF.
fn csv_records(text: &[u8]) -> Vec<Vec<String>> {
    let text = std::str::from_utf8(text).expect("CSV is UTF-8");
    let (mut records, mut record, mut field) = (Vec::new(), Vec::new(), String::new());
    let (mut quoted, mut chars) = (false, text.chars().peekable());
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                chars.next();
                field.push('"');
            }
            (true, '"') => quoted = false,
            (true, c) => field.push(c),
            (false, '"') => {
                assert!(field.is_empty(), "a quote inside a bare field: {field}");
                quoted = true;
            }
            (false, ',') => record.push(std::mem::take(&mut field)),
            (false, '\r') => {
                assert_eq!(chars.next(), Some('\n'), "CR without LF");
                record.push(std::mem::take(&mut field));
                records.push(std::mem::take(&mut record));
            }
            (false, c) => field.push(c),
        }
    }
    assert!(
        !quoted && field.is_empty() && record.is_empty(),
        "the last record has no CRLF"
    );
    records
}

/// A CSV document as its header and rows of named fields.
fn parse_csv(text: &[u8]) -> (Vec<String>, Vec<BTreeMap<String, String>>) {
    let mut records = csv_records(text).into_iter();
    let header = records.next().expect("a header row");
    let rows = records
        .map(|rec| {
            assert_eq!(rec.len(), header.len(), "{rec:?}");
            header.iter().cloned().zip(rec).collect()
        })
        .collect();
    (header, rows)
}

fn cli_ok(cluster: &Cluster, args: &[&str]) -> Vec<u8> {
    let out = cluster.cli(args).unwrap();
    assert!(
        out.status.success(),
        "coordinator {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// The samples view: latest step, gallery steps, and every picture URL of the latest row with its bytes.
type Pictures = (u64, Vec<u64>, Vec<(String, Vec<u8>)>);

fn pictures(cluster: &Cluster, id: &str) -> Pictures {
    let (code, body) = http_get(cluster.http, &format!("/api/jobs/{id}/samples")).unwrap();
    assert_eq!(code, 200, "{body}");
    let v: Value = serde_json::from_str(&body).unwrap();
    let latest = v["latest"]["step"].as_u64().expect("a latest row");
    let gallery = v["gallery"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["step"].as_u64().unwrap())
        .collect();
    let images = v["latest"]["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|im| {
            let url = im["url"].as_str().unwrap().to_string();
            let (head, png) = get_bytes(cluster, &url);
            assert!(head.contains(" 200 "), "{url}: {head}");
            assert_eq!(&png[1..4], b"PNG", "{url}");
            (im["kind"].as_str().unwrap().to_string(), png)
        })
        .collect();
    (latest, gallery, images)
}

#[test]
fn the_history_downloads_as_csv_and_the_gallery_survives_a_restart() {
    let mut cluster = Cluster::start("10s").unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let id = cluster.submit(&tiny_spec("history", STEPS, STEPS)).unwrap();
    cluster
        .wait_state(
            &id,
            &[mdd_api::pb::JobState::Succeeded],
            Duration::from_secs(600),
        )
        .unwrap();
    let history = cluster.history(&id).unwrap();

    // Training points: one row per (branch, step), every loss term a column, the values the gRPC history has.
    let csv = cli_ok(&cluster, &["history", &id, "--csv"]);
    let (header, rows) = parse_csv(&csv);
    for col in [
        "branch",
        "step",
        "total",
        "L_S,u",
        "L_U,u",
        "L_smooth",
        "lr",
        "step_ms",
        "exchange_ms",
    ] {
        assert!(
            header.iter().any(|h| h == col),
            "no column {col}: {header:?}"
        );
    }
    assert_eq!(rows.len() as u64, 2 * STEPS);
    let keys: BTreeSet<(String, u64)> = rows
        .iter()
        .map(|r| (r["branch"].clone(), r["step"].parse().unwrap()))
        .collect();
    assert_eq!(keys.len(), rows.len(), "a (branch, step) row twice");
    for m in &history.metrics {
        let branch = if m.branch == mdd_api::pb::Branch::Sup as i32 {
            "sup"
        } else {
            "unsup"
        };
        let row = rows
            .iter()
            .find(|r| r["branch"] == branch && r["step"] == m.step.to_string())
            .unwrap_or_else(|| panic!("no row of {branch} step {}", m.step));
        for (term, v) in &m.losses {
            assert_eq!(row[term].parse::<f64>().unwrap(), *v, "{branch} {term}");
        }
        // A term the other branch reports is empty here.
        let other = if branch == "sup" { "L_U,u" } else { "L_S,u" };
        assert_eq!(row[other], "", "{branch}: {row:?}");
        assert_eq!(row["lr"].parse::<f64>().unwrap(), m.lr);
        assert_eq!(row["step_ms"].parse::<f64>().unwrap(), m.step_ms);
        assert_eq!(row["exchange_ms"].parse::<f64>().unwrap(), m.exchange_ms);
    }

    // Evaluations: validation at steps 0 and STEPS and the test, per branch.
    let evals = cli_ok(&cluster, &["history", &id, "--evals", "--csv"]);
    let (eval_header, eval_rows) = parse_csv(&evals);
    assert_eq!(eval_header[..4], ["split", "step", "branch", "abs_rel"]);
    assert_eq!(eval_rows.len(), history.evals.len());
    assert_eq!(eval_rows.len(), 6, "{eval_rows:?}");
    assert!(eval_rows
        .iter()
        .all(|r| r["abs_rel"].parse::<f64>().unwrap() > 0.0));

    // The text form: a header line and a line per point.
    let text = String::from_utf8(cli_ok(&cluster, &["history", &id])).unwrap();
    assert_eq!(text.lines().count() as u64, 1 + 2 * STEPS, "{text}");
    assert!(text.starts_with("branch"), "{text}");

    // The dashboard's downloads hold the same tables as the command.
    for (path, want) in [("metrics.csv", &csv), ("evals.csv", &evals)] {
        let (head, body) = get_bytes(&cluster, &format!("/api/jobs/{id}/{path}"));
        let lower = head.to_ascii_lowercase();
        assert!(
            lower.contains("content-type: text/csv")
                && lower.contains(&format!("filename=\"{id}-{path}\"")),
            "{head}"
        );
        assert_eq!(&body, want, "{path}");
    }
    assert_eq!(
        http_get(cluster.http, "/api/jobs/job-404/metrics.csv")
            .unwrap()
            .0,
        404
    );

    // The pictures before and after a crash of the coordinator.
    let before = pictures(&cluster, &id);
    assert_eq!(before.0, STEPS - 1);
    assert!(
        before.1.len() >= 2 && before.1.contains(&(STEPS - 1)),
        "{:?}",
        before.1
    );
    let kinds: Vec<&str> = before.2.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        kinds,
        [
            "input",
            "sup_depth",
            "sup_sigma",
            "unsup_depth",
            "unsup_sigma"
        ],
        "the latest row (of the last exchange) has its input picture"
    );
    cluster.restart_coordinator().unwrap();
    let after = pictures(&cluster, &id);
    assert_eq!((after.0, &after.1), (before.0, &before.1));
    for ((kind, a), (_, b)) in after.2.iter().zip(&before.2) {
        assert!(a == b, "{kind} differs after the restart");
    }
    assert_eq!(after.2.len(), 5);
    // Every gallery row's pictures are served again.
    for step in &after.1 {
        let (head, png) = get_bytes(
            &cluster,
            &format!("/api/jobs/{id}/samples/{step}/sup_depth.png"),
        );
        assert!(
            head.contains(" 200 ") && &png[1..4] == b"PNG",
            "step {step}: {head}"
        );
    }
    // And the CSV is unchanged by the restart.
    assert_eq!(cli_ok(&cluster, &["history", &id, "--csv"]), csv);
}
