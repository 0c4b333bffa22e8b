//! Who may read the dashboard (pages, JSON API, images, live events, `/metrics`): anyone who reaches the HTTP
//! address (anonymous, read-only), or whoever logs in with the dashboard's token (a session cookie) or sends
//! it as `Authorization: Bearer` (Prometheus, scripts). The probes `/healthz` and `/readyz` and the static
//! assets stay open; every response carries the security headers of [`security_headers`].

pub mod login;
pub mod security_headers;
pub mod sessions;
pub mod throttle;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::{from_fn_with_state, Next};
use axum::response::{IntoResponse, Response};
use axum::Router;
use mdd_api::auth::Token;
use sessions::Sessions;
use std::sync::Arc;
use std::time::Instant;
use throttle::FailureThrottle;

/// How the dashboard is served.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum DashboardAccess {
    /// Read-only to anyone who reaches the HTTP address (`--dashboard-anonymous`; `coordinator demo` on
    /// loopback; in-process tests).
    #[default]
    Anonymous,
    /// Behind a login with a token.
    Login(LoginSettings),
}

/// The login's token and cookie settings.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoginSettings {
    /// The token that opens the dashboard: the dashboard's own, or the service token.
    pub token: Token,
    /// Mark the session cookie `Secure` (the dashboard is served over HTTPS by a proxy).
    pub secure_cookie: bool,
    /// Serve `/metrics` without credentials.
    pub metrics_anonymous: bool,
}

impl DashboardAccess {
    /// For logs and the serve banner.
    pub fn describe(&self) -> &'static str {
        match self {
            DashboardAccess::Anonymous => "anonymous",
            DashboardAccess::Login(s) if s.metrics_anonymous => "login (/metrics open)",
            DashboardAccess::Login(_) => "login",
        }
    }
}

/// The state of a login-protected dashboard.
pub(crate) struct Gate {
    settings: LoginSettings,
    sessions: Sessions,
    failures: FailureThrottle,
}

/// Why a request was let in or not.
enum Admission {
    In,
    /// Too many wrong tokens this second: not checked.
    Throttled,
    Out(&'static str),
}

impl Gate {
    fn admit(&self, headers: &HeaderMap, now: Instant) -> Admission {
        if let Some(v) = headers.get(header::AUTHORIZATION) {
            let presented = v.to_str().ok().and_then(|v| {
                v.strip_prefix("Bearer ")
                    .or_else(|| v.strip_prefix("bearer "))
            });
            let Some(presented) = presented else {
                return Admission::Out("the authorization header is not `Bearer <token>`");
            };
            if !self.failures.allow(now) {
                return Admission::Throttled;
            }
            if self.settings.token.matches(presented.trim()) {
                return Admission::In;
            }
            self.failures.record(now);
            return Admission::Out("wrong token");
        }
        match login::session_cookie(headers) {
            Some(id) if self.sessions.is_valid(id, now) => Admission::In,
            Some(_) => Admission::Out("the session has ended or expired"),
            None => Admission::Out("not logged in"),
        }
    }
}

/// `dashboard` served as `access` says: unchanged when anonymous; else every route but `/assets/` (and
/// `/metrics` when configured) answers only a valid session cookie or the token as a bearer header, and
/// `/login` and `/logout` are added.
pub fn protect(dashboard: Router, access: &DashboardAccess) -> Router {
    match access {
        DashboardAccess::Anonymous => dashboard,
        DashboardAccess::Login(settings) => {
            let gate = Arc::new(Gate {
                settings: settings.clone(),
                sessions: Sessions::default(),
                failures: FailureThrottle::default(),
            });
            dashboard
                .layer(from_fn_with_state(gate.clone(), guard))
                .merge(login::routes(gate))
        }
    }
}

async fn guard(State(gate): State<Arc<Gate>>, req: Request, next: Next) -> Response {
    let path = req.uri().path();
    if path.starts_with("/assets/") || (path == "/metrics" && gate.settings.metrics_anonymous) {
        return next.run(req).await;
    }
    match gate.admit(req.headers(), Instant::now()) {
        Admission::In => next.run(req).await,
        Admission::Throttled => (
            StatusCode::TOO_MANY_REQUESTS,
            "too many wrong tokens in the last second; try again in a moment\n",
        )
            .into_response(),
        Admission::Out(why) => refuse(&req, why),
    }
}

/// A page is sent to the login (and back afterwards); the API and `/metrics` answer 401 with the reason.
fn refuse(req: &Request, why: &str) -> Response {
    let path = req.uri().path();
    let is_page = matches!(*req.method(), Method::GET | Method::HEAD)
        && !path.starts_with("/api/")
        && path != "/metrics";
    if is_page {
        let wanted = req
            .uri()
            .path_and_query()
            .map(|p| p.as_str())
            .unwrap_or("/");
        let location = login::login_location(wanted);
        let location =
            HeaderValue::from_str(&location).unwrap_or(HeaderValue::from_static("/login"));
        return (StatusCode::SEE_OTHER, [(header::LOCATION, location)]).into_response();
    }
    let message = format!(
        "{why}: log in at /login, or send the dashboard token as `Authorization: Bearer <token>`"
    );
    let challenge = [(
        header::WWW_AUTHENTICATE,
        HeaderValue::from_static("Bearer realm=\"mdd dashboard\""),
    )];
    if path.starts_with("/api/") {
        (
            StatusCode::UNAUTHORIZED,
            challenge,
            axum::Json(serde_json::json!({ "error": message })),
        )
            .into_response()
    } else {
        (StatusCode::UNAUTHORIZED, challenge, format!("{message}\n")).into_response()
    }
}
