//! The dashboard behind its login, on real `coordinator serve` processes: without credentials a page is
//! sent to the login and the API, images, live events and `/metrics` answer 401, while the probes and the
//! static assets stay open; a wrong token is refused; a login sets an HttpOnly, SameSite=Strict session
//! cookie with which the API answers, and a logout ends it; the token also works as a bearer header
//! (Prometheus). Every response carries the security headers. The switches: `--dashboard-anonymous`, a
//! separate `--dashboard-token-file`, `--dashboard-secure-cookie` and `--metrics-anonymous`.

use mdd_e2e::{http_request, Cluster, HttpResponse, Setup, TEST_TOKEN};
use std::net::SocketAddr;

const DASHBOARD_TOKEN: &str = "dashboard-only-token-0123456789";

fn get(http: SocketAddr, path: &str, headers: &[(&str, &str)]) -> HttpResponse {
    http_request(http, "GET", path, headers, "").unwrap()
}

fn post_form(http: SocketAddr, path: &str, body: &str, cookie: Option<&str>) -> HttpResponse {
    let mut headers = vec![("Content-Type", "application/x-www-form-urlencoded")];
    let cookie = cookie.map(|c| format!("mdd_session={c}"));
    if let Some(c) = &cookie {
        headers.push(("Cookie", c.as_str()));
    }
    http_request(http, "POST", path, &headers, body).unwrap()
}

fn assert_security_headers(r: &HttpResponse, what: &str) {
    let csp = r
        .header("content-security-policy")
        .unwrap_or_else(|| panic!("{what}: no Content-Security-Policy: {r:?}"));
    for directive in [
        "default-src 'none'",
        "script-src 'self'",
        "frame-ancestors 'none'",
    ] {
        assert!(csp.contains(directive), "{what}: {csp}");
    }
    assert!(
        !csp.contains("script-src 'self' 'unsafe-inline'"),
        "{what}: {csp}"
    );
    assert_eq!(
        r.header("x-content-type-options"),
        Some("nosniff"),
        "{what}"
    );
    assert_eq!(r.header("x-frame-options"), Some("DENY"), "{what}");
}

/// Log in with `token`: the session id from the cookie the answer sets.
fn log_in(http: SocketAddr, token: &str, next: &str) -> (HttpResponse, Option<String>) {
    let r = post_form(http, "/login", &format!("token={token}&next={next}"), None);
    let id = r
        .header("set-cookie")
        .and_then(|c| c.strip_prefix("mdd_session="))
        .and_then(|c| c.split(';').next())
        .map(str::to_string);
    (r, id)
}

#[test]
fn the_dashboard_asks_for_the_token_and_serves_a_logged_in_browser() {
    let cluster = Cluster::start("10s").unwrap();
    let http = cluster.http;

    // Without credentials: pages go to the login, data answers 401; probes and assets stay open.
    for page in ["/", "/jobs/job-000001", "/compare?jobs=a,b"] {
        let r = get(http, page, &[]);
        assert_eq!(r.code, 303, "{page}: {r:?}");
        let location = r.header("location").unwrap();
        assert!(location.starts_with("/login?next=/"), "{page}: {location}");
        assert_security_headers(&r, page);
    }
    for data in [
        "/api/overview",
        "/api/jobs",
        "/api/workers",
        "/api/jobs/job-000001/samples/0/input.png",
        "/api/jobs/job-000001/events",
        "/metrics",
    ] {
        let r = get(http, data, &[]);
        assert_eq!(r.code, 401, "{data}: {r:?}");
        assert!(
            r.header("www-authenticate")
                .is_some_and(|v| v.starts_with("Bearer")),
            "{data}: {r:?}"
        );
        assert!(r.body.contains("log in"), "{data}: {}", r.body);
        assert_security_headers(&r, data);
    }
    for open in ["/healthz", "/readyz", "/assets/dashboard.css", "/login"] {
        let r = get(http, open, &[]);
        assert_eq!(r.code, 200, "{open}: {r:?}");
        assert_security_headers(&r, open);
    }
    let r = get(
        http,
        "/no-such-page-anywhere",
        &[("Authorization", &format!("Bearer {TEST_TOKEN}"))],
    );
    assert_eq!(r.code, 404);
    assert_security_headers(&r, "a 404");
    let login_page = get(http, "/login?next=/jobs/job-000001", &[]);
    assert!(
        login_page.body.contains("name=\"token\"")
            && login_page.body.contains("value=\"/jobs/job-000001\""),
        "{}",
        login_page.body
    );
    assert!(
        !login_page.body.contains("<script"),
        "the login page runs no script"
    );

    // A wrong token: refused, no cookie; as a bearer header too.
    let (r, id) = log_in(http, "not-the-token-at-all-0000", "/");
    assert_eq!(r.code, 401, "{r:?}");
    assert!(id.is_none() && r.body.contains("Wrong token"), "{r:?}");
    let r = get(
        http,
        "/api/overview",
        &[("Authorization", "Bearer not-the-token-at-all-0000")],
    );
    assert_eq!(r.code, 401, "{r:?}");
    let r = get(http, "/api/overview", &[("Cookie", "mdd_session=made-up")]);
    assert_eq!(r.code, 401, "{r:?}");

    // The right token: a session cookie, and back to the page first asked for.
    let (r, id) = log_in(http, TEST_TOKEN, "/jobs/job-000001");
    assert_eq!(r.code, 303, "{r:?}");
    assert_eq!(r.header("location"), Some("/jobs/job-000001"));
    let cookie = r.header("set-cookie").unwrap();
    for attr in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(cookie.contains(attr), "{cookie}");
    }
    assert!(
        !cookie.contains("Secure"),
        "plain HTTP by default: {cookie}"
    );
    assert!(
        !cookie.contains(TEST_TOKEN),
        "the cookie is not the token: {cookie}"
    );
    let id = id.unwrap();
    let session = format!("mdd_session={id}");
    let r = get(http, "/api/overview", &[("Cookie", &session)]);
    assert_eq!(r.code, 200, "{r:?}");
    assert!(r.body.contains("\"jobs\""), "{}", r.body);
    assert_security_headers(&r, "/api/overview logged in");
    let r = get(http, "/", &[("Cookie", &session)]);
    assert_eq!(r.code, 200);
    assert!(r.body.contains("mdd dashboard"));

    // Prometheus sends the token as a bearer header.
    let r = get(
        http,
        "/metrics",
        &[("Authorization", &format!("Bearer {TEST_TOKEN}"))],
    );
    assert_eq!(r.code, 200, "{r:?}");
    assert!(r.body.contains("mdd_jobs"), "{}", r.body);

    // A login never sends the browser elsewhere.
    let (r, _) = log_in(http, TEST_TOKEN, "//evil.example/");
    assert_eq!(r.header("location"), Some("/"));

    // Logging out ends the session.
    let r = post_form(http, "/logout", "", Some(&id));
    assert_eq!(r.code, 303);
    assert!(r.header("set-cookie").unwrap().contains("Max-Age=0"));
    let r = get(http, "/api/overview", &[("Cookie", &session)]);
    assert_eq!(r.code, 401, "{r:?}");
}

#[test]
fn the_switches_open_the_dashboard_or_give_it_a_token_of_its_own() {
    // Anonymous, read-only: no login asked.
    let anonymous = Cluster::start_with(
        "10s",
        Setup {
            serve_args: vec!["--dashboard-anonymous".into()],
            ..Setup::default()
        },
    )
    .unwrap();
    let r = get(anonymous.http, "/api/overview", &[]);
    assert_eq!(r.code, 200, "{r:?}");
    assert_security_headers(&r, "anonymous /api/overview");
    assert_eq!(get(anonymous.http, "/", &[]).code, 200);
    assert_eq!(get(anonymous.http, "/login", &[]).code, 404);

    // A separate dashboard token: it opens the dashboard, the service token does not; the cookie is
    // Secure; /metrics is open.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("dashboard-token");
    std::fs::write(&file, format!("{DASHBOARD_TOKEN}\n")).unwrap();
    let own = Cluster::start_with(
        "10s",
        Setup {
            serve_args: vec![
                "--dashboard-token-file".into(),
                file.display().to_string(),
                "--dashboard-secure-cookie".into(),
                "--metrics-anonymous".into(),
            ],
            ..Setup::default()
        },
    )
    .unwrap();
    let (r, id) = log_in(own.http, TEST_TOKEN, "/");
    assert_eq!(
        r.code, 401,
        "the service token opened a dashboard with its own token: {r:?}"
    );
    assert!(id.is_none());
    let (r, id) = log_in(own.http, DASHBOARD_TOKEN, "/");
    assert_eq!(r.code, 303, "{r:?}");
    assert!(r.header("set-cookie").unwrap().contains("Secure"), "{r:?}");
    let session = format!("mdd_session={}", id.unwrap());
    assert_eq!(
        get(own.http, "/api/jobs", &[("Cookie", &session)]).code,
        200
    );
    assert_eq!(get(own.http, "/metrics", &[]).code, 200);
    assert_eq!(get(own.http, "/api/jobs", &[]).code, 401);
    // The dashboard token is read-only: it opens no gRPC call.
    let mut c = own
        .jobs_with(Some(
            mdd_api::auth::Token::new(DASHBOARD_TOKEN, "test").unwrap(),
        ))
        .unwrap();
    let e = own
        .rt
        .block_on(c.get_job(mdd_api::pb::GetJobRequest {
            job_id: "job-000001".into(),
        }))
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
}
