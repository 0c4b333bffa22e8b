//! The coordinator's HTTP side (axum): liveness and readiness probes, and the dashboard's pages, JSON API and
//! Prometheus metrics ([`crate::dashboard`]).

use crate::dashboard::Dashboard;
use crate::dashboard_access::{protect, security_headers, DashboardAccess};
use crate::state::Coordinator;
use axum::extract::State;
use axum::http::StatusCode;
use axum::middleware::map_response;
use axum::routing::get;
use axum::Router;
use std::sync::Arc;

/// `GET /healthz`: the process answers. `GET /readyz`: the store is open and the gRPC server is serving.
/// Both stay open; everything else is the dashboard's, served as `access` says. Every response, a 404
/// included, carries the security headers.
pub fn router(
    core: Arc<Coordinator>,
    dashboard: &Arc<Dashboard>,
    access: &DashboardAccess,
) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(readyz))
        .with_state(core)
        .merge(protect(dashboard.router(), access))
        .fallback(|| async { (StatusCode::NOT_FOUND, "not found\n") })
        .layer(map_response(security_headers::add))
}

async fn readyz(State(core): State<Arc<Coordinator>>) -> (StatusCode, String) {
    match core.readiness() {
        Ok(()) => (StatusCode::OK, "ready\n".to_string()),
        Err(why) => (
            StatusCode::SERVICE_UNAVAILABLE,
            format!("not ready: {why}\n"),
        ),
    }
}
