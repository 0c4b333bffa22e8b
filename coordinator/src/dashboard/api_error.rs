//! How the dashboard's JSON endpoints fail: a status code and `{"error": "..."}` naming what was wrong.

use crate::error::CoordError;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
}

impl ApiError {
    pub fn bad_request(message: impl Into<String>) -> ApiError {
        ApiError {
            status: StatusCode::BAD_REQUEST,
            message: message.into(),
        }
    }

    pub fn unavailable(message: impl Into<String>) -> ApiError {
        ApiError {
            status: StatusCode::SERVICE_UNAVAILABLE,
            message: message.into(),
        }
    }

    pub fn not_found(message: impl Into<String>) -> ApiError {
        ApiError {
            status: StatusCode::NOT_FOUND,
            message: message.into(),
        }
    }
}

impl From<CoordError> for ApiError {
    fn from(e: CoordError) -> ApiError {
        let status = match &e {
            CoordError::NotFound(_) => StatusCode::NOT_FOUND,
            CoordError::Invalid(_) | CoordError::InvalidSpec(_) => StatusCode::BAD_REQUEST,
            CoordError::Stale(_) => StatusCode::CONFLICT,
            CoordError::Quota(_) => StatusCode::SERVICE_UNAVAILABLE,
            CoordError::Exchange(_) | CoordError::Store(_) | CoordError::Blob(_) => {
                tracing::error!(error = %e, "dashboard request failed");
                StatusCode::INTERNAL_SERVER_ERROR
            }
        };
        ApiError {
            status,
            message: e.to_string(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (
            self.status,
            Json(serde_json::json!({ "error": self.message })),
        )
            .into_response()
    }
}
