//! The dashboard against a real coordinator training a small mutual job with two real workers:
//!
//! - `/metrics` parses as Prometheus text and holds the series the dashboard promises (while running and at
//!   the end), and the JSON API serves the job's rows and pictures;
//! - a headless Chromium (Debian's `chromium`, installed by `deploy/ci-tools.sh`) logs in on the login page
//!   and opens the job page while the job runs (no page trips the Content-Security-Policy): the loss curves are drawn in both branches' colours, the five pictures of the latest sample
//!   have the right sizes and content, new metric points arrive without a reload, and the final row arrives
//!   live; the charts' log scale and smoothing change what is drawn, a drag zooms and a double-click resets,
//!   and the CSV link downloads the history. Screenshots of every page on a laptop (1366×768) and a phone
//!   (390×844) go to `target/dashboard-screenshots/`.
//!
//! Without chromium the browser half is skipped with a notice, unless `CI` is set (then it fails).

use mdd_e2e::{get_bytes, http_get, tiny_spec, wait_for, Cluster};
use prom_text_format_parser::{Scrape, Type};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::Duration;

const STEPS: u64 = 16;
const BASELINE_STEPS: u64 = 4;
/// The tiny spec's maps are 96×64; the worker's thumbnail is half that.
const MAP_SIZE: (u64, u64) = (96, 64);
const THUMB_SIZE: (u64, u64) = (48, 32);
const KINDS: [&str; 5] = [
    "input",
    "sup_depth",
    "sup_sigma",
    "unsup_depth",
    "unsup_sigma",
];

fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

/// `target/dashboard-screenshots/` of this build (the test runs from `target/<profile>/deps/`).
fn screenshot_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    exe.ancestors()
        .nth(3)
        .expect("the test runs inside target/<profile>/deps")
        .join("dashboard-screenshots")
}

fn get_json(cluster: &Cluster, path: &str) -> Value {
    let (code, body) = http_get(cluster.http, path).unwrap();
    assert_eq!(code, 200, "{path}: {body}");
    serde_json::from_str(&body).unwrap_or_else(|e| panic!("{path}: {e}: {body}"))
}

/// (family, kind, labels, value) of every sample of a `/metrics` scrape.
type Series = Vec<(String, Type, Vec<(String, String)>, f64)>;

fn scrape(cluster: &Cluster) -> Series {
    let (code, text) = http_get(cluster.http, "/metrics").unwrap();
    assert_eq!(code, 200, "{text}");
    let scrape = Scrape::parse(&text).unwrap_or_else(|e| panic!("/metrics: {e:?}\n{text}"));
    scrape
        .metrics
        .iter()
        .flat_map(|m| {
            m.samples.iter().map(move |s| {
                let labels = s
                    .labels
                    .iter()
                    .map(|l| (l.key.clone(), l.value.clone()))
                    .collect();
                (m.name.clone(), m.kind, labels, s.value.value.as_f64())
            })
        })
        .collect()
}

fn values(series: &Series, name: &str, want: &[(&str, &str)]) -> Vec<f64> {
    series
        .iter()
        .filter(|(n, _, labels, _)| {
            n == name
                && want
                    .iter()
                    .all(|(k, v)| labels.iter().any(|(lk, lv)| lk == k && lv == v))
        })
        .map(|(_, _, _, v)| *v)
        .collect()
}

fn kind_of(series: &Series, name: &str) -> Option<Type> {
    series.iter().find(|(n, ..)| n == name).map(|(_, k, ..)| *k)
}

/// PNG width and height from the IHDR chunk.
fn png_size(png: &[u8]) -> (u32, u32) {
    assert_eq!(&png[1..4], b"PNG", "not a PNG");
    let be = |i: usize| u32::from_be_bytes([png[i], png[i + 1], png[i + 2], png[i + 3]]);
    (be(16), be(20))
}

/// Pixels of each chart's canvas in each branch's line colour.
const CHART_INK: &str = r"(() => {
  const rgb = (h) => [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16));
  const colours = { sup: rgb(MDD.BRANCH_COLOR.sup), unsup: rgb(MDD.BRANCH_COLOR.unsup) };
  const out = {};
  for (const c of document.querySelectorAll('canvas[data-chart]')) {
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    const ink = { sup: 0, unsup: 0, width: c.width, height: c.height };
    for (let i = 0; i < d.length; i += 4) {
      for (const [b, [r, g, bl]] of Object.entries(colours)) {
        if (Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - bl) < 40) ink[b] += 1;
      }
    }
    out[c.dataset.chart] = ink;
  }
  return out;
})()";

/// Each picture of the latest row: loaded, natural size, number of distinct colours.
const LATEST_IMAGES: &str = r"[...document.querySelectorAll('#latest img[data-kind]')].map((i) => {
  const r = { kind: i.dataset.kind, complete: i.complete, width: i.naturalWidth, height: i.naturalHeight, colours: 0, shown: i.clientWidth };
  if (!i.complete || i.naturalWidth === 0) return r;
  const c = document.createElement('canvas');
  c.width = i.naturalWidth; c.height = i.naturalHeight;
  const g = c.getContext('2d');
  g.drawImage(i, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height).data;
  const seen = new Set();
  for (let k = 0; k < d.length; k += 4) seen.add((d[k] << 16) | (d[k + 1] << 8) | d[k + 2]);
  r.colours = seen.size;
  return r;
})";

const ROW_LOADED: &str = "window.mddDashboard && mddDashboard.loaded && mddDashboard.metricPoints > 0 \
    && document.querySelectorAll('#latest img[data-kind]').length === 5 \
    && [...document.querySelectorAll('#latest img[data-kind]')].every((i) => i.complete && i.naturalWidth > 0)";

/// The page is no wider than the screen (tables and the gallery scroll inside their panels).
const NO_SIDEWAYS_SCROLL: &str = "document.documentElement.scrollWidth <= window.innerWidth + 1";

fn check_metrics_while_running(cluster: &Cluster, id: &str) {
    // Once both branches have reported a step.
    let s = wait_for(
        "both branches' first reports",
        Duration::from_secs(120),
        || {
            let s = scrape(cluster);
            ["sup", "unsup"]
                .iter()
                .all(|b| {
                    !values(
                        &s,
                        "mdd_job_loss",
                        &[("job", id), ("branch", b), ("term", "total")],
                    )
                    .is_empty()
                })
                .then_some(s)
        },
    )
    .unwrap();
    assert_eq!(kind_of(&s, "mdd_jobs"), Some(Type::Gauge));
    for state in [
        "queued",
        "running",
        "paused",
        "succeeded",
        "failed",
        "cancelled",
    ] {
        assert_eq!(
            values(&s, "mdd_jobs", &[("state", state)]).len(),
            1,
            "{state}"
        );
    }
    assert_eq!(values(&s, "mdd_jobs", &[("state", "running")]), vec![1.0]);
    assert_eq!(
        values(&s, "mdd_job_steps_planned", &[("job", id)]),
        vec![STEPS as f64]
    );
    for b in ["sup", "unsup"] {
        let step = values(&s, "mdd_job_step", &[("job", id), ("branch", b)]);
        assert!(step.len() == 1 && step[0] >= 1.0, "{b}: {step:?}");
        let total = values(
            &s,
            "mdd_job_loss",
            &[("job", id), ("branch", b), ("term", "total")],
        );
        assert!(total.len() == 1 && total[0].is_finite(), "{b}: {total:?}");
        for name in [
            "mdd_job_learning_rate",
            "mdd_job_step_seconds",
            "mdd_job_exchange_wait_seconds",
            "mdd_job_data_wait_seconds",
        ] {
            assert_eq!(
                values(&s, name, &[("job", id), ("branch", b)]).len(),
                1,
                "{name} {b}"
            );
        }
        assert_eq!(
            values(&s, "mdd_workers", &[("branch", b), ("state", "training")]),
            vec![1.0],
            "{b}"
        );
    }
    // The sup branch reports its LiDAR likelihood term, whose name holds a comma.
    assert_eq!(
        values(
            &s,
            "mdd_job_loss",
            &[("job", id), ("branch", "sup"), ("term", "L_S,u")]
        )
        .len(),
        1
    );
    assert_eq!(
        kind_of(&s, "mdd_exchange_latency_seconds"),
        Some(Type::Histogram)
    );
    let inf = values(&s, "mdd_exchange_latency_seconds", &[("le", "+Inf")]);
    assert!(inf.len() == 1 && inf[0] >= 2.0, "{inf:?}");
}

fn check_metrics_at_the_end(cluster: &Cluster, id: &str) {
    let s = scrape(cluster);
    assert_eq!(values(&s, "mdd_jobs", &[("state", "succeeded")]), vec![2.0]);
    assert_eq!(values(&s, "mdd_jobs", &[("state", "running")]), vec![0.0]);
    assert_eq!(
        values(&s, "mdd_job_exchanges_total", &[("job", id)]),
        vec![STEPS as f64]
    );
    // Both arrivals of every exchange waited in the rendezvous.
    assert_eq!(
        values(&s, "mdd_exchange_latency_seconds", &[("le", "+Inf")]),
        vec![2.0 * STEPS as f64]
    );
    for b in ["sup", "unsup"] {
        assert_eq!(
            values(&s, "mdd_job_step", &[("job", id), ("branch", b)]),
            vec![STEPS as f64]
        );
        assert_eq!(
            values(&s, "mdd_workers", &[("branch", b), ("state", "idle")]),
            vec![1.0]
        );
        let abs_rel = values(
            &s,
            "mdd_job_val_metric",
            &[("job", id), ("branch", b), ("metric", "abs_rel")],
        );
        assert!(abs_rel.len() == 1 && abs_rel[0] > 0.0, "{b}: {abs_rel:?}");
    }
}

/// The JSON API serves the newest row with its five pictures, each a PNG of the right size.
fn check_api_rows(cluster: &Cluster, id: &str) {
    let samples = wait_for(
        "a sample row with five pictures",
        Duration::from_secs(300),
        || {
            let v = get_json(cluster, &format!("/api/jobs/{id}/samples"));
            (v["latest"]["images"].as_array().map(Vec::len) == Some(5)).then_some(v)
        },
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", cluster.logs()));
    let images = samples["latest"]["images"].as_array().unwrap();
    for (im, kind) in images.iter().zip(KINDS) {
        assert_eq!(im["kind"], kind);
        let want = if kind == "input" {
            THUMB_SIZE
        } else {
            MAP_SIZE
        };
        assert_eq!(
            (im["width"].as_u64(), im["height"].as_u64()),
            (Some(want.0), Some(want.1)),
            "{im}"
        );
        let url = im["url"].as_str().unwrap();
        let (head, png) = get_bytes(cluster, url);
        assert!(
            head.starts_with("HTTP/1.1 200") || head.starts_with("HTTP/1.0 200"),
            "{url}: {head}"
        );
        let head = head.to_ascii_lowercase();
        assert!(head.contains("content-type: image/png"), "{url}: {head}");
        for h in [
            "content-security-policy: default-src 'none'",
            "x-content-type-options: nosniff",
            "x-frame-options: deny",
        ] {
            assert!(head.contains(h), "{url}: no {h}: {head}");
        }
        assert_eq!(png_size(&png), (want.0 as u32, want.1 as u32), "{url}");
    }
    let (code, body) = http_get(
        cluster.http,
        &format!("/api/jobs/{id}/samples/9999/input.png"),
    )
    .unwrap();
    assert_eq!(code, 404);
    assert!(body.contains("step 9999"), "{body}");
    assert_eq!(http_get(cluster.http, "/api/jobs/job-404").unwrap().0, 404);
    assert_eq!(http_get(cluster.http, "/jobs/job-404").unwrap().0, 404);
}

fn check_api_at_the_end(cluster: &Cluster, id: &str, baseline: &str) {
    let job = get_json(cluster, &format!("/api/jobs/{id}"));
    assert_eq!(job["state"], "succeeded");
    assert_eq!(job["step"], STEPS);
    assert!(job["best_val"]["abs_rel"].as_f64().unwrap() > 0.0, "{job}");
    let metrics = get_json(cluster, &format!("/api/jobs/{id}/metrics"));
    assert_eq!(metrics.as_array().unwrap().len() as u64, 2 * STEPS);
    let evals = get_json(cluster, &format!("/api/jobs/{id}/evals"));
    // Validation at steps 0 and 16 and the test, per branch.
    assert_eq!(evals.as_array().unwrap().len(), 6, "{evals}");
    // The job page's metric columns come from the API: the depth metrics first, one for every metric reported.
    let columns: Vec<(&str, bool)> = job["metric_columns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c[0].as_str().unwrap(), c[1].as_bool().unwrap()))
        .collect();
    let names: Vec<&str> = columns.iter().map(|c| c.0).collect();
    assert_eq!(names[..7], mdd_common::metrics::DEPTH_METRIC_NAMES, "{job}");
    assert_eq!(columns[0], ("abs_rel", true));
    assert_eq!(columns[4], ("a1", false));
    for e in evals.as_array().unwrap() {
        for k in e["metrics"].as_object().unwrap().keys() {
            assert!(names.contains(&k.as_str()), "no column for {k}: {job}");
        }
    }
    let samples = get_json(cluster, &format!("/api/jobs/{id}/samples"));
    assert_eq!(samples["latest"]["step"], STEPS - 1);
    let gallery: Vec<u64> = samples["gallery"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["step"].as_u64().unwrap())
        .collect();
    assert!(
        gallery.len() >= 2 && gallery.len() <= 12 && gallery.last() == Some(&(STEPS - 1)),
        "{gallery:?}"
    );
    let cmp = get_json(cluster, &format!("/api/compare?jobs={id},{baseline}"));
    let rows = cmp["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, job) in rows.iter().zip([id, baseline]) {
        assert_eq!(row["job_id"], job);
        assert_eq!(
            (&row["branch"], &row["split"]),
            (&Value::from("unsup"), &Value::from("test"))
        );
    }
    // Every column has its best in one row (or in both, when they tie).
    let marks: usize = rows
        .iter()
        .map(|r| r["best"].as_array().unwrap().len())
        .sum();
    assert!(marks >= 9, "{cmp}");
    // The baseline trains no sup branch; an unknown branch choice is refused.
    let sup = get_json(
        cluster,
        &format!("/api/compare?jobs={id},{baseline}&branch=sup"),
    );
    assert_eq!(sup["rows"][0]["branch"], "sup");
    assert_eq!(sup["rows"][1]["branch"], Value::Null);
    assert_eq!(
        http_get(cluster.http, "/api/compare?branch=both")
            .unwrap()
            .0,
        400
    );
    let overview = get_json(cluster, "/api/overview");
    assert_eq!(overview["workers"].as_array().unwrap().len(), 2);
}

/// Records the page's Content-Security-Policy violations in `window.__csp` (on every new document).
const CSP_LISTENER: &str = "window.__csp = []; document.addEventListener('securitypolicyviolation', \
    (e) => window.__csp.push(`${e.violatedDirective} ${e.blockedURI} ${e.sourceFile}:${e.lineNumber}`));";

fn shoot(b: &mut mdd_e2e::cdp::Browser, dir: &Path, name: &str, want: (u32, u32)) {
    // Nothing the page needs is blocked by the coordinator's Content-Security-Policy.
    let violations = b.eval("window.__csp").unwrap();
    assert_eq!(violations, serde_json::json!([]), "{name}: CSP violations");
    let png = b
        .screenshot(&dir.join(format!("{name}.png")), false)
        .unwrap();
    assert_eq!(png_size(&png), want, "{name}");
    b.screenshot(&dir.join(format!("{name}-full.png")), true)
        .unwrap();
}

/// The drawn state of a chart (`chart.js`'s `state()`), once its pending redraw has run.
fn chart_state(b: &mut mdd_e2e::cdp::Browser, key: &str) -> Value {
    std::thread::sleep(Duration::from_millis(300));
    b.eval(&format!("mddCharts.get('{key}').state()")).unwrap()
}

/// A checksum of a chart canvas's pixels: it changes when what is drawn changes.
fn chart_pixels(b: &mut mdd_e2e::cdp::Browser, key: &str) -> u64 {
    b.eval(&format!(
        "(() => {{ const c = document.querySelector('canvas[data-chart=\"{key}\"]'); \
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let h = 0; \
         for (let i = 0; i < d.length; i++) h = (h * 31 + d[i] * (i % 977 + 1)) % 2147483647; return h; }})()"
    ))
    .unwrap()
    .as_u64()
    .unwrap()
}

fn mouse(b: &mut mdd_e2e::cdp::Browser, kind: &str, x: f64, y: f64, clicks: u32) {
    b.call(
        "Input.dispatchMouseEvent",
        serde_json::json!({ "type": kind, "x": x, "y": y, "button": "left",
            "buttons": if kind == "mouseReleased" { 0 } else { 1 }, "clickCount": clicks }),
    )
    .unwrap();
}

/// The page's chart settings: log scale and smoothing redraw every chart, drag zooms, double-click resets.
fn chart_controls(b: &mut mdd_e2e::cdp::Browser) {
    const KEY: &str = "loss:total";
    b.eval(&format!(
        "document.querySelector('[data-chart-box=\"{KEY}\"]').scrollIntoView({{ block: 'center' }})"
    ))
    .unwrap();
    let linear = chart_state(b, KEY);
    assert_eq!(linear["drawn"], true, "{linear}");
    assert_eq!(linear["log"], false, "{linear}");
    let linear_ink = chart_pixels(b, KEY);

    // Log scale: every y axis of the chart becomes logarithmic (or asinh where values can be negative).
    b.eval("document.getElementById('log-y').click()").unwrap();
    let log = chart_state(b, KEY);
    assert_eq!(log["log"], true, "{log}");
    assert!(
        log["distr"]
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d.as_u64() >= Some(3)),
        "{log}"
    );
    assert_ne!(
        chart_pixels(b, KEY),
        linear_ink,
        "log scale drew the same chart"
    );
    // Every chart follows the page's setting.
    let lr = chart_state(b, "timing:lr");
    assert_eq!(lr["log"], true, "{lr}");
    b.eval("document.getElementById('log-y').click()").unwrap();
    assert_eq!(chart_state(b, KEY)["log"], false);

    // Smoothing off: one line per series, the values themselves.
    let set_smoothing = |b: &mut mdd_e2e::cdp::Browser, v: &str| {
        b.eval(&format!(
            "(() => {{ const s = document.getElementById('smoothing'); s.value = '{v}'; \
             s.dispatchEvent(new Event('input')); return document.getElementById('smoothing-value').textContent; }})()"
        ))
        .unwrap()
    };
    assert_eq!(set_smoothing(b, "0"), "0.00");
    let raw = chart_state(b, KEY);
    let raw_ink = chart_pixels(b, KEY);
    let names: Vec<&str> = raw["series"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(names, ["sup", "unsup"], "{raw}");
    // Smoothing 0.9: each series gets its debiased moving average (TensorBoard's), drawn over the raw line:
    // s₀ = y₀, s₁ = (0.9·0.1·y₀ + 0.1·y₁) / (1 − 0.9²).
    assert_eq!(set_smoothing(b, "0.9"), "0.90");
    let smooth = chart_state(b, KEY);
    assert_ne!(
        chart_pixels(b, KEY),
        raw_ink,
        "smoothing drew the same chart"
    );
    let series: Vec<&str> = smooth["series"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(
        series,
        ["sup", "sup (smoothed)", "unsup", "unsup (smoothed)"],
        "{smooth}"
    );
    let data = smooth["data"].as_array().unwrap();
    let ys: Vec<f64> = data[0]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let ss: Vec<f64> = data[1]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert!(ys.len() >= 3 && ss.len() == ys.len(), "{smooth}");
    assert_eq!(ss[0], ys[0]);
    let want = (0.9 * 0.1 * ys[0] + 0.1 * ys[1]) / (1.0 - 0.81);
    assert!(
        (ss[1] - want).abs() <= 1e-9 * want.abs(),
        "{} vs {want}",
        ss[1]
    );
    assert_eq!(set_smoothing(b, "0.6"), "0.60");

    // Drag across the middle of the plot: the x range narrows to the dragged steps; double-click resets it.
    let full = chart_state(b, KEY);
    let steps = (
        full["steps"][0].as_f64().unwrap(),
        full["steps"][1].as_f64().unwrap(),
    );
    assert_eq!(
        (full["x"][0].as_f64(), full["x"][1].as_f64()),
        (Some(steps.0), Some(steps.1)),
        "{full}"
    );
    let rect = b
        .eval(&format!(
            "(() => {{ const r = document.querySelector('[data-chart-box=\"{KEY}\"] .u-over').getBoundingClientRect(); \
             return [r.left, r.top, r.width, r.height]; }})()"
        ))
        .unwrap();
    let r: Vec<f64> = rect
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let y = r[1] + r[3] / 2.0;
    let (x0, x1) = (r[0] + r[2] * 0.3, r[0] + r[2] * 0.7);
    mouse(b, "mouseMoved", x0, y, 0);
    mouse(b, "mousePressed", x0, y, 1);
    for k in 1..=5 {
        mouse(b, "mouseMoved", x0 + (x1 - x0) * k as f64 / 5.0, y, 0);
    }
    mouse(b, "mouseReleased", x1, y, 1);
    let zoomed = chart_state(b, KEY);
    let (zmin, zmax) = (
        zoomed["x"][0].as_f64().unwrap(),
        zoomed["x"][1].as_f64().unwrap(),
    );
    let span = steps.1 - steps.0;
    assert!(
        zmin > steps.0 + 0.2 * span && zmax < steps.1 - 0.2 * span && zmin < zmax,
        "not zoomed to the dragged steps: {zoomed}"
    );
    for clicks in [1, 2] {
        mouse(b, "mousePressed", x0, y, clicks);
        mouse(b, "mouseReleased", x0, y, clicks);
    }
    let reset = chart_state(b, KEY);
    assert_eq!(
        (reset["x"][0].as_f64(), reset["x"][1].as_f64()),
        (Some(steps.0), Some(steps.1)),
        "double-click did not reset the zoom: {reset}"
    );
}

/// Check the job page (opened before the job started) while the job runs.
fn watch_the_job_page(b: &mut mdd_e2e::cdp::Browser, cluster: &Cluster, dir: &Path) {
    b.wait_until(
        "the latest row and the first points",
        Duration::from_secs(300),
        ROW_LOADED,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", cluster.logs()));

    // A newer sample row can replace the images between two evaluations (the job keeps training): read
    // them again until one reading finds all five loaded.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let images = loop {
        let v = b.eval(LATEST_IMAGES).unwrap();
        let all_loaded = v.as_array().is_some_and(|a| {
            a.len() == 5
                && a.iter()
                    .all(|i| i["complete"] == true && i["width"].as_u64() > Some(0))
        });
        if all_loaded || std::time::Instant::now() > deadline {
            break v;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let images = images.as_array().unwrap();
    assert_eq!(images.len(), 5, "{images:?}");
    for (im, kind) in images.iter().zip(KINDS) {
        assert_eq!(im["kind"], kind);
        let want = if kind == "input" {
            THUMB_SIZE
        } else {
            MAP_SIZE
        };
        assert_eq!(
            (im["width"].as_u64(), im["height"].as_u64()),
            (Some(want.0), Some(want.1)),
            "{im}"
        );
        assert!(
            im["colours"].as_u64().unwrap() > 1,
            "{kind} is one flat colour: {im}"
        );
        assert!(
            im["shown"].as_u64().unwrap() >= 150,
            "{kind} is drawn too small: {im}"
        );
    }

    // A new point arrives over the event stream, into the same document.
    let before = b
        .eval("mddDashboard.metricPoints")
        .unwrap()
        .as_u64()
        .unwrap();
    b.wait_until(
        "a new metric point without a reload",
        Duration::from_secs(120),
        &format!("mddDashboard.metricPoints > {before} && mddDashboard.liveMetricEvents > 0"),
    )
    .unwrap();
    assert_eq!(b.eval("window.__sameDocument === true && performance.getEntriesByType('navigation').length === 1").unwrap(), Value::Bool(true));

    // Every branch's line is drawn where it has points (three each, so that they are lines). Lines may
    // cross or coincide where both branches share a chart (their learning rates are equal, two networks that
    // start alike validate alike), so there either colour will do; single-branch charts need theirs.
    b.wait_until(
        "three points of each branch",
        Duration::from_secs(120),
        "(mddDashboard.pointsByBranch.sup || 0) >= 3 && (mddDashboard.pointsByBranch.unsup || 0) >= 3",
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let ink = b.eval(CHART_INK).unwrap();
    for (chart, branches) in [
        ("loss:total", &[][..]),
        ("loss:L_S,u", &["sup"][..]),
        ("loss:L_U,u", &["unsup"][..]),
        ("loss:L_S,d", &["sup"][..]),
        ("loss:L_U,d", &["unsup"][..]),
        ("loss:L_smooth", &["unsup"][..]),
        ("timing:step", &[][..]),
        ("timing:exchange", &[][..]),
        ("timing:data", &[][..]),
        ("timing:lr", &[][..]),
        ("val:abs_rel", &[][..]),
    ] {
        let c = &ink[chart];
        assert!(c.is_object(), "no chart {chart}: {ink}");
        assert!(c["width"].as_u64().unwrap() >= 250, "{chart}: {c}");
        let of = |br: &str| c[br].as_u64().unwrap();
        assert!(of("sup") + of("unsup") >= 10, "{chart} has no line: {c}");
        for br in branches {
            assert!(of(br) >= 10, "{chart} has no {br} line: {c}");
        }
    }
    shoot(b, dir, "job-laptop", (1366, 768));
}

/// The end of the job as the open page shows it, then the same page on a phone.
fn after_the_job(b: &mut mdd_e2e::cdp::Browser, cluster: &Cluster, id: &str, dir: &Path) {
    // The final row and the end of the job reach the open page live.
    b.wait_until(
        "the final row and state",
        Duration::from_secs(60),
        &format!(
            "mddDashboard.samplesStep === {} && document.querySelector('#title .badge').textContent === 'succeeded'",
            STEPS - 1
        ),
    )
    .unwrap();
    assert_eq!(
        b.eval("window.__sameDocument === true").unwrap(),
        Value::Bool(true)
    );
    b.wait_until(
        "the test rows",
        Duration::from_secs(30),
        "document.querySelectorAll('#val-table tr.test').length === 2",
    )
    .unwrap();
    // The final row is the last exchange's, which carries no input picture: the row takes the nearest
    // thumbnail, so all five pictures are there and none is flat.
    b.wait_until(
        "the final row's pictures",
        Duration::from_secs(30),
        ROW_LOADED,
    )
    .unwrap();
    let images = b.eval(LATEST_IMAGES).unwrap();
    let images = images.as_array().unwrap();
    assert_eq!(images.len(), 5, "{images:?}");
    for (im, kind) in images.iter().zip(KINDS) {
        assert_eq!(im["kind"], kind);
        assert!(
            im["colours"].as_u64().unwrap() > 1,
            "{kind} of the final row is flat: {im}"
        );
    }
    // The CSV link downloads the training points.
    let csv = b
        .eval(
            "(async () => { const a = document.getElementById('csv-metrics'); \
             const r = await fetch(a.href); return [a.getAttribute('href'), r.headers.get('content-type'), await r.text()]; })()",
        )
        .unwrap();
    assert_eq!(csv[0], format!("/api/jobs/{id}/metrics.csv"));
    assert_eq!(csv[1], "text/csv; charset=utf-8");
    let body = csv[2].as_str().unwrap();
    assert!(body.starts_with("branch,step,total,"), "{body}");
    assert_eq!(body.lines().count() as u64, 1 + 2 * STEPS, "{body}");
    let gallery = b
        .eval("document.querySelectorAll('#gallery img').length")
        .unwrap()
        .as_u64()
        .unwrap();
    assert!(gallery >= 10, "gallery pictures: {gallery}");
    shoot(b, dir, "job-laptop-finished", (1366, 768));
    chart_controls(b);
    b.eval("window.scrollTo(0, 0)").unwrap();

    b.set_viewport(390, 844, 2.0, true).unwrap();
    b.navigate(&format!("http://{}/jobs/{id}", cluster.http))
        .unwrap();
    b.wait_until(
        "the job page on a phone",
        Duration::from_secs(30),
        ROW_LOADED,
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        b.eval(NO_SIDEWAYS_SCROLL).unwrap(),
        Value::Bool(true),
        "the job page is wider than a phone"
    );
    let shown = b
        .eval(
            "Math.min(...[...document.querySelectorAll('#latest img')].map((i) => i.clientWidth))",
        )
        .unwrap();
    assert!(
        shown.as_f64().unwrap() >= 150.0,
        "pictures on a phone: {shown}"
    );
    shoot(b, dir, "job-phone", (780, 1688));
    // The sections below the fold, one screen each.
    for (section, name) in [
        ("loss-charts", "job-phone-losses"),
        ("val-charts", "job-phone-validation"),
        ("gallery", "job-phone-gallery"),
    ] {
        b.eval(&format!(
            "document.getElementById('{section}').closest('section').scrollIntoView()"
        ))
        .unwrap();
        std::thread::sleep(Duration::from_millis(300));
        b.screenshot(&dir.join(format!("{name}.png")), false)
            .unwrap();
    }
}

/// The overview and the comparison of both jobs, on a laptop and a phone.
fn other_pages(b: &mut mdd_e2e::cdp::Browser, cluster: &Cluster, ids: &[&str], dir: &Path) {
    for (viewport, scale, mobile, suffix, want) in [
        ((1366, 768), 1.0, false, "laptop", (1366, 768)),
        ((390, 844), 2.0, true, "phone", (780, 1688)),
    ] {
        b.set_viewport(viewport.0, viewport.1, scale, mobile)
            .unwrap();
        b.navigate(&format!("http://{}/", cluster.http)).unwrap();
        let rows = ids
            .iter()
            .map(|id| format!("!!document.querySelector('#jobs a[href=\"/jobs/{id}\"]')"))
            .collect::<Vec<_>>()
            .join(" && ");
        b.wait_until(
            "the overview's rows",
            Duration::from_secs(30),
            &format!("{rows} && document.querySelectorAll('#workers tbody tr').length === 2"),
        )
        .unwrap();
        assert_eq!(
            b.eval(NO_SIDEWAYS_SCROLL).unwrap(),
            Value::Bool(true),
            "overview on {suffix}"
        );
        shoot(b, dir, &format!("overview-{suffix}"), want);

        // Tick both jobs and follow the compare button, as a researcher would.
        for id in ids {
            b.eval(&format!(
                "document.querySelector('#jobs input[aria-label=\"select {id}\"]').click()"
            ))
            .unwrap();
        }
        b.eval("document.getElementById('compare').click()")
            .unwrap();
        b.wait_until(
            "the comparison's best marks",
            Duration::from_secs(30),
            "location.pathname === '/compare' && document.querySelectorAll('#table tbody tr').length === 2 \
             && document.querySelectorAll('#table td.best').length >= 9",
        )
        .unwrap();
        assert_eq!(
            b.eval(NO_SIDEWAYS_SCROLL).unwrap(),
            Value::Bool(true),
            "compare on {suffix}"
        );
        shoot(b, dir, &format!("compare-{suffix}"), want);
    }
    assert!(
        b.exceptions.is_empty(),
        "JavaScript exceptions: {:?}",
        b.exceptions
    );
}

#[test]
fn the_dashboard_follows_a_running_job_live() {
    let mut cluster = Cluster::start("10s").unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let chromium = mdd_e2e::cdp::find_chromium();
    assert!(
        chromium.is_some() || !in_ci(),
        "chromium is needed for the dashboard's browser test but is not on PATH; CI is set, so the check is \
         not skipped: run deploy/ci-tools.sh (apt-get install chromium) or set MDD_CHROMIUM"
    );
    if chromium.is_none() {
        eprintln!(
            "notice: chromium not found (PATH, MDD_CHROMIUM): skipping the browser half of the dashboard test; \
             run deploy/ci-tools.sh to install it"
        );
    }
    let mut browser = chromium.map(|c| mdd_e2e::cdp::Browser::launch(&c).unwrap());
    if let Some(b) = browser.as_mut() {
        b.call(
            "Page.addScriptToEvaluateOnNewDocument",
            serde_json::json!({ "source": CSP_LISTENER }),
        )
        .unwrap();
    }
    let dir = screenshot_dir();
    let id = cluster.submit(&tiny_spec("dash-live", STEPS, 8)).unwrap();
    // A Monodepth2-style baseline for the comparison: queued behind the mutual job, then on the unsup worker.
    let baseline_spec = tiny_spec("dash-baseline", BASELINE_STEPS, BASELINE_STEPS)
        .replace("kind = \"mutual\"", "kind = \"unsup_only\"");
    let baseline = cluster.submit(&baseline_spec).unwrap();

    // The page opens before the first step, so everything it shows later arrives live.
    if let Some(b) = browser.as_mut() {
        b.set_viewport(1366, 768, 1.0, false).unwrap();
        // The dashboard asks for a login; the token opens it.
        b.log_in(cluster.http, mdd_e2e::TEST_TOKEN, &format!("/jobs/{id}"))
            .unwrap();
        b.eval("window.__sameDocument = true").unwrap();
    }
    check_api_rows(&cluster, &id);
    check_metrics_while_running(&cluster, &id);
    if let Some(b) = browser.as_mut() {
        watch_the_job_page(b, &cluster, &dir);
    }

    cluster
        .wait_state(
            &id,
            &[mdd_api::pb::JobState::Succeeded],
            Duration::from_secs(600),
        )
        .unwrap();
    if let Some(b) = browser.as_mut() {
        after_the_job(b, &cluster, &id, &dir);
    }
    cluster
        .wait_state(
            &baseline,
            &[mdd_api::pb::JobState::Succeeded],
            Duration::from_secs(600),
        )
        .unwrap();
    check_metrics_at_the_end(&cluster, &id);
    check_api_at_the_end(&cluster, &id, &baseline);
    if let Some(b) = browser.as_mut() {
        other_pages(b, &cluster, &[&id, &baseline], &dir);
        eprintln!("screenshots in {}", dir.display());
    }
}
