//! `/login` and `/logout`: the login page (a plain form, no script), the check of the token it posts, the
//! session cookie it sets (HttpOnly, SameSite=Strict, Secure when configured) and the way back to the page
//! the user first asked for.

use super::Gate;
use axum::extract::{DefaultBodyLimit, Form, Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use serde::Deserialize;
use std::sync::Arc;
use std::time::Instant;

const LOGIN_HTML: &str = include_str!("../../assets/login.html");
/// The session cookie's name.
pub const COOKIE: &str = "mdd_session";
/// Largest login form accepted.
const MAX_FORM_BYTES: usize = 8 * 1024;
/// Longest `next` path kept.
const MAX_NEXT_LEN: usize = 2048;

/// The login and logout routes.
pub(super) fn routes(gate: Arc<Gate>) -> Router {
    Router::new()
        .route("/login", get(page).post(login))
        .route("/logout", get(logout).post(logout))
        .layer(DefaultBodyLimit::max(MAX_FORM_BYTES))
        .with_state(gate)
}

#[derive(Deserialize)]
pub(super) struct NextQuery {
    next: Option<String>,
}

#[derive(Deserialize)]
pub(super) struct LoginForm {
    token: String,
    next: Option<String>,
}

/// `next` if it is a path on this server (`/...`, not `//host` or `/\host`, printable ASCII), else `/`: a
/// login never redirects elsewhere.
pub fn safe_next(next: Option<&str>) -> String {
    match next {
        Some(n)
            if n.starts_with('/')
                && !n.starts_with("//")
                && !n.contains('\\')
                && n.len() <= MAX_NEXT_LEN
                && n.bytes().all(|b| b.is_ascii_graphic()) =>
        {
            n.to_string()
        }
        _ => "/".to_string(),
    }
}

/// `/login?next=...` for a request of `path_and_query`.
pub fn login_location(path_and_query: &str) -> String {
    let mut out = String::from("/login?next=");
    for b in path_and_query.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

fn escape_html(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

fn render(next: &str, message: Option<&str>) -> Html<String> {
    let message = message
        .map(|m| format!("<p class=\"error\" id=\"message\">{}</p>", escape_html(m)))
        .unwrap_or_default();
    Html(
        LOGIN_HTML
            .replace("{{message}}", &message)
            .replace("{{next}}", &escape_html(next)),
    )
}

/// The value of this request's session cookie, if it has one.
pub fn session_cookie(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == COOKIE)
        .map(|(_, value)| value.trim())
}

fn cookie(value: &str, max_age_s: u64, secure: bool) -> HeaderValue {
    let secure = if secure { "; Secure" } else { "" };
    HeaderValue::from_str(&format!(
        "{COOKIE}={value}; Path=/; HttpOnly; SameSite=Strict; Max-Age={max_age_s}{secure}"
    ))
    .expect("session ids are hex digits")
}

fn see_other(location: &str) -> Response {
    let location = HeaderValue::from_str(location).unwrap_or(HeaderValue::from_static("/"));
    (StatusCode::SEE_OTHER, [(header::LOCATION, location)]).into_response()
}

async fn page(Query(q): Query<NextQuery>) -> Html<String> {
    render(&safe_next(q.next.as_deref()), None)
}

async fn login(State(gate): State<Arc<Gate>>, Form(form): Form<LoginForm>) -> Response {
    let now = Instant::now();
    let next = safe_next(form.next.as_deref());
    if !gate.failures.allow(now) {
        return (
            StatusCode::TOO_MANY_REQUESTS,
            render(
                &next,
                Some("Too many wrong tokens in the last second: wait a moment and try again."),
            ),
        )
            .into_response();
    }
    if !gate.settings.token.matches(form.token.trim()) {
        gate.failures.record(now);
        return (
            StatusCode::UNAUTHORIZED,
            render(&next, Some("Wrong token.")),
        )
            .into_response();
    }
    let id = gate.sessions.create(now);
    let mut res = see_other(&next);
    res.headers_mut().insert(
        header::SET_COOKIE,
        cookie(
            &id,
            super::sessions::SESSION_TTL.as_secs(),
            gate.settings.secure_cookie,
        ),
    );
    res
}

async fn logout(State(gate): State<Arc<Gate>>, headers: HeaderMap) -> Response {
    if let Some(id) = session_cookie(&headers) {
        gate.sessions.end(id);
    }
    let mut res = see_other("/login");
    res.headers_mut().insert(
        header::SET_COOKIE,
        cookie("", 0, gate.settings.secure_cookie),
    );
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_paths_on_this_server_are_followed_after_a_login() {
        assert_eq!(safe_next(Some("/jobs/job-000001")), "/jobs/job-000001");
        assert_eq!(safe_next(Some("/compare?jobs=a,b")), "/compare?jobs=a,b");
        for bad in [
            "//evil.example/",
            "/\\evil.example",
            "https://evil.example/",
            "evil",
            "/a b",
            "",
        ] {
            assert_eq!(safe_next(Some(bad)), "/", "{bad}");
        }
        assert_eq!(safe_next(None), "/");
        assert_eq!(safe_next(Some(&format!("/{}", "a".repeat(5000)))), "/");
    }

    #[test]
    fn the_login_location_encodes_the_path_and_query() {
        assert_eq!(login_location("/"), "/login?next=/");
        assert_eq!(
            login_location("/compare?jobs=a,b&branch=sup"),
            "/login?next=/compare%3Fjobs%3Da%2Cb%26branch%3Dsup"
        );
    }

    #[test]
    fn the_page_escapes_what_it_echoes() {
        let Html(page) = render("/x\"><script>", Some("<b>"));
        assert!(
            !page.contains("<script>") && !page.contains("<b>"),
            "{page}"
        );
        assert!(page.contains("&quot;&gt;&lt;script&gt;"), "{page}");
    }

    #[test]
    fn the_session_cookie_is_found_among_others() {
        let mut h = HeaderMap::new();
        h.insert(
            header::COOKIE,
            HeaderValue::from_static("a=1; mdd_session=abc ; b=2"),
        );
        assert_eq!(session_cookie(&h), Some("abc"));
        assert_eq!(session_cookie(&HeaderMap::new()), None);
        let c = cookie("abc", 60, true);
        let c = c.to_str().unwrap();
        for part in [
            "HttpOnly",
            "SameSite=Strict",
            "Secure",
            "Path=/",
            "Max-Age=60",
        ] {
            assert!(c.contains(part), "{c}");
        }
        assert!(!cookie("abc", 60, false)
            .to_str()
            .unwrap()
            .contains("Secure"));
    }
}
