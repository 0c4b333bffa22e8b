//! The headers every HTTP response of the coordinator carries (pages, JSON, images, probes, errors): a
//! Content-Security-Policy that allows only the coordinator's own scripts, styles, images and connections
//! and no framing, and the `nosniff`, `X-Frame-Options` and referrer settings that go with it.

use axum::http::{header, HeaderValue};
use axum::response::Response;

/// The pages load their scripts and style sheet from `/assets/` (no inline script anywhere); the scripts
/// set a few `style` attributes (bar widths, colour swatches), which `style-src-attr` allows.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
     style-src-attr 'unsafe-inline'; img-src 'self' data: blob:; connect-src 'self'; form-action 'self'; \
     base-uri 'none'; frame-ancestors 'none'";

/// Adds the headers to a response (as `axum::middleware::map_response`).
pub async fn add(mut res: Response) -> Response {
    let h = res.headers_mut();
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    res
}
