//! The coordinator's HTTP side (axum): liveness and readiness probes now; the dashboard adds its routes to
//! [`router`].

use crate::state::Coordinator;
use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::get;
use axum::Router;
use std::sync::Arc;

/// `GET /healthz`: the process answers. `GET /readyz`: the store is open and the gRPC server is serving.
pub fn router(core: Arc<Coordinator>) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(readyz))
        .with_state(core)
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
