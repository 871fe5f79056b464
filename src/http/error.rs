//! API errors: `{"error": {"code": "...", "message": "..."}}` with the right status.
//! User errors (bad input) are 4xx and say what was wrong; internal errors are 500, answered
//! with a generic message naming the request id, and logged with that id and what went wrong
//! ([`InternalDetail`], read by the router's `log_internal` middleware): no internals (paths,
//! store or codec errors) are echoed to the client.

use axum::extract::rejection::JsonRejection;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

/// An error answer: its status and the body's `code` and `message`.
#[derive(Debug)]
pub struct ApiError {
    /// The HTTP status answered.
    pub status: StatusCode,
    /// Machine-readable `snake_case` code (`bad_request`, `not_found`, ...).
    pub code: &'static str,
    /// What was wrong, for a person.
    pub message: String,
}

impl ApiError {
    /// An error of `status` with `code` and `message`.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code,
            message: message.into(),
        }
    }
    /// A 400 `bad_request`.
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }
    /// A 422 with `code`.
    pub fn unprocessable(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, code, message)
    }
    /// A 404 `not_found`.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }
    /// A 401 `unauthorized`: the write needs a configured bearer token.
    pub fn unauthorized() -> Self {
        Self::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this endpoint needs an `Authorization: Bearer <token>` header with a configured token",
        )
    }
    /// A 500 `internal`.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }
}

/// What a 500 said, kept off the wire: a response extension the router's `log_internal`
/// middleware logs with the request id (and removes).
#[derive(Debug, Clone)]
pub struct InternalDetail(pub String);

/// The message a client gets for an internal error.
pub fn internal_message(request_id: &str) -> String {
    format!(
        "internal error; the service's log has what went wrong under request id {request_id} \
         (the x-request-id header of this answer)"
    )
}

/// Seconds a client is asked to wait before retrying a 503 (`Retry-After`): the service was
/// busy (every heavy slot taken until the request timed out) or not ready yet.
pub const RETRY_AFTER_SECS: u32 = 2;

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let internal = self.status == StatusCode::INTERNAL_SERVER_ERROR;
        let message = if internal {
            // Replaced by `log_internal`, which knows the request id.
            internal_message("-")
        } else {
            self.message.clone()
        };
        let body = ErrorBody::new(self.code, message);
        let mut resp = (self.status, Json(body)).into_response();
        if internal {
            resp.extensions_mut().insert(InternalDetail(self.message));
        }
        if self.status == StatusCode::SERVICE_UNAVAILABLE {
            resp.headers_mut().insert(
                axum::http::header::RETRY_AFTER,
                axum::http::HeaderValue::from(RETRY_AFTER_SECS),
            );
        }
        resp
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

impl From<crate::fill::FillError> for ApiError {
    fn from(e: crate::fill::FillError) -> Self {
        match e {
            crate::fill::FillError::Model(m) => m.into(),
            e @ crate::fill::FillError::Impossible { .. } => ApiError::unprocessable(
                "impossible_samples",
                format!("{e}; send allow_jumps=true to fill the take anyway"),
            ),
        }
    }
}

impl From<super::served::NoBody> for ApiError {
    fn from(e: super::served::NoBody) -> Self {
        match e {
            super::served::NoBody::Unknown { asked, held } => ApiError::unprocessable(
                "unknown_body",
                format!("no body named {asked:?}: this service holds {held} (GET /v1/bodies)"),
            ),
            super::served::NoBody::Untrained { body, takes } => ApiError::new(
                StatusCode::CONFLICT,
                "no_model",
                format!(
                    "body {body:?} holds {takes} take(s) and no model yet: its takes' frames, originals and tags \
                     are served, but this needs a model; POST /v1/model/retrain?body={body} trains one (it needs \
                     at least {} takes)",
                    super::jobs::MIN_TAKES_TO_TRAIN
                ),
            ),
        }
    }
}

impl From<super::served::TakeBody> for ApiError {
    fn from(e: super::served::TakeBody) -> Self {
        match e {
            super::served::TakeBody::Untrained(n) => n.into(),
            super::served::TakeBody::Store(s) => s.into(),
        }
    }
}

impl From<super::served::BodyMismatch> for ApiError {
    fn from(e: super::served::BodyMismatch) -> Self {
        use super::served::BodyMismatch;
        match e {
            BodyMismatch::None {
                detected,
                labels,
                held,
                nearest,
            } => {
                let mut seen = match detected {
                    Some(p) => format!("its labels read as the body {p:?}"),
                    None => "its labels are neither a known marker set nor a skeleton a rig profile maps".into(),
                };
                if let Some((body, lacking)) = nearest {
                    seen.push_str(&format!(
                        "; the nearest body, {body}, lacks {}",
                        lacking.join(" ")
                    ));
                }
                ApiError::unprocessable(
                    "unknown_body",
                    format!(
                        "no body of this service takes these points ({labels}): {seen}; this service holds {held}. \
                         Name the body (?body=), read the file with a profile (?profile=, or a profile file in the settings), \
                         or, for a marker set the service has no model of, upload it to a service that makes bodies (`mocapdb serve`)"
                    ),
                )
            }
            BodyMismatch::Several(names) => ApiError::unprocessable(
                "ambiguous_body",
                format!(
                    "the points hold the markers of several bodies ({}): name one with ?body=",
                    names.join(", ")
                ),
            ),
        }
    }
}

impl From<crate::formats::FormatError> for ApiError {
    fn from(e: crate::formats::FormatError) -> Self {
        match e {
            crate::formats::FormatError::Units { .. } => {
                ApiError::unprocessable("undecided_unit", e.to_string())
            }
            crate::formats::FormatError::ImplausibleUnit { .. } => {
                ApiError::unprocessable("implausible_unit", e.to_string())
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

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        match e {
            crate::store::StoreError::IdempotencyKeyTaken(..) => {
                ApiError::unprocessable("idempotency_key_reused", e.to_string())
            }
            // A write the disk cannot hold: refused before anything was written (issue 27).
            crate::store::StoreError::Full { .. }
            | crate::store::StoreError::Unwritable(_)
            | crate::store::StoreError::NoSpaceToOpen { .. } => ApiError::new(
                StatusCode::INSUFFICIENT_STORAGE,
                "insufficient_storage",
                e.to_string(),
            ),
            // A body's first model switched in while the write waited: sending it again
            // goes to the model.
            crate::store::StoreError::Bound => {
                ApiError::new(StatusCode::CONFLICT, "retry", e.to_string())
            }
            other => ApiError::internal(other.to_string()),
        }
    }
}

impl From<crate::search::SearchError> for ApiError {
    fn from(e: crate::search::SearchError) -> Self {
        match e {
            crate::search::SearchError::Model(m) => m.into(),
            crate::search::SearchError::Range { .. } | crate::search::SearchError::Level(_) => {
                ApiError::unprocessable("invalid_range", e.to_string())
            }
            crate::search::SearchError::Store(s) => s.into(),
            // The service has started and is still loading what the search reads: 503 with
            // Retry-After (GET /readyz shows the load's progress).
            e @ crate::search::SearchError::Loading { .. } => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "loading", e.to_string())
            }
            other => ApiError::internal(other.to_string()),
        }
    }
}

impl From<crate::ingest::IngestError> for ApiError {
    fn from(e: crate::ingest::IngestError) -> Self {
        match e {
            crate::ingest::IngestError::Search(s) => s.into(),
            crate::ingest::IngestError::Codec(c) => c.into(),
            e @ crate::ingest::IngestError::Lacking { .. } => {
                ApiError::unprocessable("missing_markers", e.to_string())
            }
        }
    }
}

impl From<crate::codec::CodecError> for ApiError {
    fn from(e: crate::codec::CodecError) -> Self {
        match e {
            crate::codec::CodecError::MissingMarkers { .. } => {
                ApiError::unprocessable("missing_markers", e.to_string())
            }
            // Options or a take the stream cannot represent (a tolerance too fine for the
            // quantisers, coordinates beyond f32 at that step): the request's fault.
            crate::codec::CodecError::InvalidOptions(_)
            | crate::codec::CodecError::Unrepresentable(_) => {
                ApiError::unprocessable("invalid_parameter", e.to_string())
            }
            other => ApiError::internal(other.to_string()),
        }
    }
}

/// An error as the wire has it: the `error` member of every error body, and a failed job's
/// `error`.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorDetail {
    /// Machine-readable `snake_case` code.
    pub code: &'static str,
    /// What was wrong, for a person.
    pub message: String,
}

/// `{"error": {code, message}}`.
#[derive(Debug, Serialize)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

impl ErrorBody {
    /// A body with `code` and `message`.
    pub fn new(code: &'static str, message: impl Into<String>) -> ErrorBody {
        ErrorBody {
            error: ErrorDetail {
                code,
                message: message.into(),
            },
        }
    }
}

/// A JSON request body as `T` (axum's `Json`, whose rejections become an [`ApiError`] through
/// `From<JsonRejection>`, so they answer the error body every other error does), and a `T`
/// answered as JSON.
pub struct AppJson<T>(pub T);

impl<T, S> axum::extract::FromRequest<S> for AppJson<T>
where
    Json<T>: axum::extract::FromRequest<S, Rejection = JsonRejection>,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: axum::extract::Request, state: &S) -> Result<Self, ApiError> {
        let Json(value) = Json::<T>::from_request(req, state).await?;
        Ok(AppJson(value))
    }
}

impl<T: Serialize> IntoResponse for AppJson<T> {
    fn into_response(self) -> Response {
        Json(self.0).into_response()
    }
}

/// The answer to a JSON body of another content type (415).
pub fn not_json() -> ApiError {
    ApiError::new(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
        "send the body as JSON with `Content-Type: application/json`",
    )
}

/// An [`AppJson`] body refused: 415 for another content type, 413 `body_too_large` over the
/// route's body limit, 422 `invalid_body` for a body that is not JSON of the expected shape.
impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        match r {
            JsonRejection::MissingJsonContentType(_) => not_json(),
            JsonRejection::JsonDataError(_) | JsonRejection::JsonSyntaxError(_) => {
                ApiError::unprocessable("invalid_body", r.body_text())
            }
            r if r.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                ApiError::new(r.status(), "body_too_large", r.body_text())
            }
            r => ApiError::bad_request(r.body_text()),
        }
    }
}

/// The connection's stream, with the responses hyper writes by itself for requests it cannot
/// parse (400 for a malformed request line or header, 414 for a URI too long, 431 for a head
/// over its buffer) given the JSON error body every other error has. hyper 1 has no hook for
/// those responses: it writes a bodiless head (`content-length: 0`) and closes. This stream
/// recognises such a head as it is written (every response the router makes for a 4xx has a
/// JSON body, so a bodiless 400/414/431 head comes from hyper) and writes the head with the
/// body instead.
pub struct ParseErrorBodies<T> {
    inner: T,
    /// The rewritten response still to be written, and how much of it is.
    pending: Vec<u8>,
    sent: usize,
}

impl<T> ParseErrorBodies<T> {
    /// `inner` with hyper's bodiless error heads rewritten.
    pub fn new(inner: T) -> ParseErrorBodies<T> {
        ParseErrorBodies {
            inner,
            pending: Vec::new(),
            sent: 0,
        }
    }
}

/// The response hyper's bodiless error head `head` stands for, with a JSON body; `None` for
/// anything else.
fn with_json_body(head: &[u8]) -> Option<Vec<u8>> {
    if head.len() > 1024 || !head.starts_with(b"HTTP/1.1 4") || !head.ends_with(b"\r\n\r\n") {
        return None;
    }
    let text = std::str::from_utf8(head).ok()?;
    let status: u16 = text.get(9..12)?.parse().ok()?;
    let (code, message) = match status {
        400 => (
            "bad_request",
            "the request line or a header could not be parsed",
        ),
        414 => ("uri_too_long", "the request's URI is too long"),
        431 => (
            "headers_too_large",
            "the request's head (request line and headers) is too large",
        ),
        _ => return None,
    };
    let lower = text.to_ascii_lowercase();
    let at = lower.find("\r\ncontent-length: 0\r\n")?;
    let body = serde_json::to_string(&ErrorBody::new(code, message)).ok()?;
    let mut out = String::with_capacity(head.len() + body.len() + 64);
    out.push_str(&text[..at]);
    out.push_str(&format!(
        "\r\ncontent-type: application/json\r\ncontent-length: {}\r\n",
        body.len()
    ));
    out.push_str(&text[at + "\r\ncontent-length: 0\r\n".len()..]);
    out.push_str(&body);
    Some(out.into_bytes())
}

impl<T: tokio::io::AsyncWrite + Unpin> ParseErrorBodies<T> {
    /// Writes what is pending of a rewritten response.
    fn drive(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<std::io::Result<()>> {
        use std::task::Poll;
        while self.sent < self.pending.len() {
            match std::pin::Pin::new(&mut self.inner).poll_write(cx, &self.pending[self.sent..]) {
                Poll::Ready(Ok(0)) => {
                    return Poll::Ready(Err(std::io::ErrorKind::WriteZero.into()));
                }
                Poll::Ready(Ok(n)) => self.sent += n,
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => return Poll::Pending,
            }
        }
        self.pending.clear();
        self.sent = 0;
        Poll::Ready(Ok(()))
    }

    /// Takes `buf` as written when it is hyper's error head, queueing its rewrite instead.
    fn rewrite(
        &mut self,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> Option<std::task::Poll<std::io::Result<usize>>> {
        use std::task::Poll;
        let out = with_json_body(buf)?;
        self.pending = out;
        self.sent = 0;
        Some(match self.drive(cx) {
            Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
            // The rest is written by the flush that follows.
            _ => Poll::Ready(Ok(buf.len())),
        })
    }
}

impl<T: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for ParseErrorBodies<T> {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<T: tokio::io::AsyncWrite + Unpin> tokio::io::AsyncWrite for ParseErrorBodies<T> {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::task::ready!(self.drive(cx))?;
        if let Some(r) = self.rewrite(cx, buf) {
            return r;
        }
        std::pin::Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::task::ready!(self.drive(cx))?;
        let filled: Vec<&std::io::IoSlice<'_>> = bufs.iter().filter(|b| !b.is_empty()).collect();
        if let [only] = filled[..] {
            if let Some(r) = self.rewrite(cx, only) {
                return r;
            }
        }
        std::pin::Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::task::ready!(self.drive(cx))?;
        std::pin::Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::task::ready!(self.drive(cx))?;
        std::pin::Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::with_json_body;

    #[test]
    fn hypers_bodiless_error_heads_get_the_json_body() {
        let head =
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        let out = String::from_utf8(with_json_body(head).unwrap()).unwrap();
        let (h, body) = out.split_once("\r\n\r\n").unwrap();
        assert!(h.contains("content-type: application/json"), "{h}");
        assert!(
            h.contains(&format!("content-length: {}", body.len())),
            "{h}"
        );
        assert!(
            h.contains("date: x") && !h.contains("content-length: 0"),
            "{h}"
        );
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["error"]["code"], "headers_too_large");
        // Responses with a body, other statuses and partial heads pass unchanged.
        for other in [
            &b"HTTP/1.1 400 Bad Request\r\ncontent-length: 12\r\n\r\n"[..],
            b"HTTP/1.1 404 Not Found\r\ncontent-length: 0\r\n\r\n",
            b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n",
            b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n",
        ] {
            assert!(with_json_body(other).is_none());
        }
    }
}
