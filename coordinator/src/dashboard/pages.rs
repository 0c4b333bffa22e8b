//! The dashboard's pages and their static assets (hand-written HTML, CSS and JS in `coordinator/assets/`, and
//! the charting library uPlot with its licence in `coordinator/assets/vendor/`), embedded in the binary so that
//! the dashboard works on a cluster without internet access.
//!
//! - `/`: the overview (jobs and workers)
//! - `/jobs/{id}`: one job (curves, validation, the latest sample row, the gallery over training)
//! - `/compare?jobs=a,b`: final metrics of several jobs side by side

use super::Dashboard;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use std::sync::Arc;

const OVERVIEW_HTML: &str = include_str!("../../assets/overview.html");
const JOB_HTML: &str = include_str!("../../assets/job.html");
const COMPARE_HTML: &str = include_str!("../../assets/compare.html");

/// (name, content type, body) of each asset under `/assets/`.
const ASSETS: [(&str, &str, &str); 9] = [
    (
        "dashboard.css",
        "text/css; charset=utf-8",
        include_str!("../../assets/dashboard.css"),
    ),
    (
        "common.js",
        "text/javascript; charset=utf-8",
        include_str!("../../assets/common.js"),
    ),
    (
        "uPlot.min.js",
        "text/javascript; charset=utf-8",
        include_str!("../../assets/vendor/uPlot.iife.min.js"),
    ),
    (
        "uPlot.min.css",
        "text/css; charset=utf-8",
        include_str!("../../assets/vendor/uPlot.min.css"),
    ),
    (
        "uPlot.LICENSE.txt",
        "text/plain; charset=utf-8",
        include_str!("../../assets/vendor/uPlot.LICENSE"),
    ),
    (
        "chart.js",
        "text/javascript; charset=utf-8",
        include_str!("../../assets/chart.js"),
    ),
    (
        "overview.js",
        "text/javascript; charset=utf-8",
        include_str!("../../assets/overview.js"),
    ),
    (
        "job.js",
        "text/javascript; charset=utf-8",
        include_str!("../../assets/job.js"),
    ),
    (
        "compare.js",
        "text/javascript; charset=utf-8",
        include_str!("../../assets/compare.js"),
    ),
];

pub async fn overview() -> Html<&'static str> {
    Html(OVERVIEW_HTML)
}

pub async fn compare() -> Html<&'static str> {
    Html(COMPARE_HTML)
}

/// The job page; an unknown job is a 404 page that links back to the overview.
pub async fn job(State(dash): State<Arc<Dashboard>>, Path(id): Path<String>) -> Response {
    if dash.core.registry().job(&id).is_ok() {
        return Html(JOB_HTML).into_response();
    }
    let id = id.replace(['<', '>', '&', '"'], "");
    (
        StatusCode::NOT_FOUND,
        Html(format!(
            "<!doctype html><meta charset=utf-8><title>No such job</title>\
             <p>This coordinator has no job <code>{id}</code>. <a href=\"/\">All jobs</a></p>"
        )),
    )
        .into_response()
}

pub async fn asset(Path(name): Path<String>) -> Response {
    match ASSETS.iter().find(|(n, _, _)| *n == name) {
        Some((_, content_type, body)) => (
            [
                (header::CONTENT_TYPE, *content_type),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            *body,
        )
            .into_response(),
        None => (StatusCode::NOT_FOUND, format!("no asset '{name}'\n")).into_response(),
    }
}
