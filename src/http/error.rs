//! API errors: `{"error": {"code": "...", "message": "..."}}` with the right status.
//! User errors (bad input) are 4xx and say what was wrong; internal errors are 500 and logged.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code,
            message: message.into(),
        }
    }
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }
    pub fn unprocessable(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, code, message)
    }
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }
    pub fn unauthorized() -> Self {
        Self::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this endpoint needs an `Authorization: Bearer <token>` header with a configured token",
        )
    }
    pub fn internal(message: impl Into<String>) -> Self {
        let message = message.into();
        tracing::error!(%message, "internal error");
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({
            "error": {"code": self.code, "message": self.message}
        });
        (self.status, Json(body)).into_response()
    }
}

impl From<crate::model::ModelError> for ApiError {
    fn from(e: crate::model::ModelError) -> Self {
        use crate::model::ModelError as E;
        match e {
            E::MissingMarkers { .. } => ApiError::unprocessable("missing_markers", e.to_string()),
            other => ApiError::unprocessable("invalid_take", other.to_string()),
        }
    }
}

impl From<crate::formats::FormatError> for ApiError {
    fn from(e: crate::formats::FormatError) -> Self {
        match e {
            crate::formats::FormatError::Units { .. } => {
                ApiError::unprocessable("undecided_unit", e.to_string())
            }
            e => ApiError::unprocessable("malformed_file", e.to_string()),
        }
    }
}

impl From<crate::import::ImportError> for ApiError {
    fn from(e: crate::import::ImportError) -> Self {
        match e {
            crate::import::ImportError::Format(f) => f.into(),
            e @ crate::import::ImportError::Profile { .. } => {
                ApiError::unprocessable("profile_mismatch", e.to_string())
            }
        }
    }
}
