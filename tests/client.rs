//! The HTTP client the tests use: the subset of `reqwest`'s API they call, over hyper's own
//! client connection (one connection a request, HTTP/1.1, no pool, no redirects, no proxies).
//!
//! It replaced `reqwest` as a dev-dependency (issue 26): reqwest and jsonschema pulled about 75
//! crates into every `cargo test` (url, idna and the ICU tables, their derive macros), a third
//! of what the dependencies cost to build, for the handful of calls below. The server under
//! test is ours and speaks HTTP/1.1 on loopback, so nothing here needs more than hyper, which
//! the service already builds.
//!
//! What it does as reqwest did for these tests: `Host`, `Content-Length` on every body, `json`
//! sets `Content-Type: application/json`, `multipart` writes a `multipart/form-data` body, a
//! client's `timeout` bounds the whole request (connect, headers and body); a body is never
//! decompressed (reqwest's `gzip` feature was off). What it does not do: TLS, redirects,
//! cookies, connection reuse.

// Each test binary that includes this file calls a different part of it.
#![allow(dead_code)]

use http_body_util::{BodyExt, Full};
use hyper::body::{Bytes, Incoming};
pub use hyper::header;
use hyper::header::{HeaderMap, HeaderName, HeaderValue};
pub use hyper::{Method, StatusCode};
use std::time::Duration;
use tokio::time::Instant;

/// What a request failed with: the connection, the timeout or a body that is not the JSON asked
/// for (reqwest's `Error`, as the tests `unwrap` it).
#[derive(Debug)]
pub struct Error(String);

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Error {}

fn error(what: &str, e: impl std::fmt::Display) -> Error {
    Error(format!("{what}: {e}"))
}

#[derive(Clone, Default)]
pub struct Client {
    timeout: Option<Duration>,
}

pub struct ClientBuilder(Client);

impl ClientBuilder {
    pub fn timeout(mut self, d: Duration) -> ClientBuilder {
        self.0.timeout = Some(d);
        self
    }

    pub fn build(self) -> Result<Client, Error> {
        Ok(self.0)
    }
}

impl Client {
    pub fn new() -> Client {
        Client::default()
    }

    pub fn builder() -> ClientBuilder {
        ClientBuilder(Client::default())
    }

    pub fn request(&self, method: Method, url: impl AsRef<str>) -> RequestBuilder {
        RequestBuilder {
            method,
            url: url.as_ref().to_string(),
            headers: HeaderMap::new(),
            body: Vec::new(),
            timeout: self.timeout,
            bad_header: None,
        }
    }

    pub fn get(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::GET, url)
    }

    pub fn post(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::POST, url)
    }

    pub fn put(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::PUT, url)
    }

    pub fn patch(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::PATCH, url)
    }

    pub fn delete(&self, url: impl AsRef<str>) -> RequestBuilder {
        self.request(Method::DELETE, url)
    }
}

pub struct RequestBuilder {
    method: Method,
    url: String,
    headers: HeaderMap,
    body: Vec<u8>,
    timeout: Option<Duration>,
    /// A header name or value that did not parse, reported by `send` (as reqwest does).
    bad_header: Option<String>,
}

impl RequestBuilder {
    pub fn header(mut self, name: impl AsRef<str>, value: impl AsRef<[u8]>) -> RequestBuilder {
        let (n, v) = (name.as_ref(), value.as_ref());
        match (
            HeaderName::from_bytes(n.as_bytes()),
            HeaderValue::from_bytes(v),
        ) {
            (Ok(n), Ok(v)) => {
                self.headers.append(n, v);
            }
            _ => self.bad_header = Some(format!("{n}: {}", String::from_utf8_lossy(v))),
        }
        self
    }

    pub fn bearer_auth(self, token: impl std::fmt::Display) -> RequestBuilder {
        self.header("authorization", format!("Bearer {token}"))
    }

    pub fn timeout(mut self, d: Duration) -> RequestBuilder {
        self.timeout = Some(d);
        self
    }

    pub fn body(mut self, body: impl Into<Vec<u8>>) -> RequestBuilder {
        self.body = body.into();
        self
    }

    pub fn json<T: serde::Serialize + ?Sized>(mut self, value: &T) -> RequestBuilder {
        self.body = serde_json::to_vec(value).expect("a JSON body");
        if !self.headers.contains_key(header::CONTENT_TYPE) {
            self = self.header("content-type", "application/json");
        }
        self
    }

    pub fn multipart(mut self, form: multipart::Form) -> RequestBuilder {
        let (content_type, body) = form.encode();
        self.body = body;
        self.header("content-type", content_type)
    }

    pub async fn send(self) -> Result<Response, Error> {
        let deadline = self.timeout.map(|d| Instant::now() + d);
        match deadline {
            Some(at) => tokio::time::timeout_at(at, self.exchange())
                .await
                .map_err(|_| Error("timed out".into()))?
                .map(|r| r.until(deadline)),
            None => self.exchange().await,
        }
    }

    async fn exchange(self) -> Result<Response, Error> {
        if let Some(h) = self.bad_header {
            return Err(Error(format!("a header that is not valid: {h}")));
        }
        let (authority, path) = split_url(&self.url)?;
        let stream = tokio::net::TcpStream::connect(&authority)
            .await
            .map_err(|e| error(&format!("connecting to {authority}"), e))?;
        let io = hyper_util::rt::TokioIo::new(stream);
        let (mut sender, conn) = hyper::client::conn::http1::handshake(io)
            .await
            .map_err(|e| error("handshake", e))?;
        // The connection runs beside the request and ends with it (no keep-alive pool).
        tokio::spawn(async move {
            let _ = conn.await;
        });
        let mut request = hyper::Request::builder()
            .method(self.method)
            .uri(path)
            .header(header::HOST, &authority);
        for (n, v) in &self.headers {
            request = request.header(n, v);
        }
        let request = request
            .body(Full::new(Bytes::from(self.body)))
            .map_err(|e| error("request", e))?;
        let response = sender
            .send_request(request)
            .await
            .map_err(|e| error("request", e))?;
        let (parts, body) = response.into_parts();
        Ok(Response {
            status: parts.status,
            headers: parts.headers,
            body,
            deadline: None,
        })
    }
}

/// `http://host:port/path?query` → (`host:port`, `/path?query`).
fn split_url(url: &str) -> Result<(String, String), Error> {
    let rest = url
        .strip_prefix("http://")
        .ok_or_else(|| Error(format!("{url}: only http:// URLs")))?;
    let (authority, path) = match rest.find('/') {
        Some(i) => (&rest[..i], &rest[i..]),
        None => (rest, "/"),
    };
    Ok((authority.to_string(), path.to_string()))
}

pub struct Response {
    status: StatusCode,
    headers: HeaderMap,
    body: Incoming,
    deadline: Option<Instant>,
}

impl Response {
    fn until(mut self, deadline: Option<Instant>) -> Response {
        self.deadline = deadline;
        self
    }

    pub fn status(&self) -> StatusCode {
        self.status
    }

    pub fn headers(&self) -> &HeaderMap {
        &self.headers
    }

    async fn within<T>(
        deadline: Option<Instant>,
        f: impl std::future::Future<Output = Result<T, Error>>,
    ) -> Result<T, Error> {
        match deadline {
            Some(at) => tokio::time::timeout_at(at, f)
                .await
                .map_err(|_| Error("timed out reading the body".into()))?,
            None => f.await,
        }
    }

    pub async fn bytes(self) -> Result<Bytes, Error> {
        let body = self.body;
        Self::within(self.deadline, async move {
            Ok(body
                .collect()
                .await
                .map_err(|e| error("reading the body", e))?
                .to_bytes())
        })
        .await
    }

    pub async fn text(self) -> Result<String, Error> {
        let bytes = self.bytes().await?;
        Ok(String::from_utf8_lossy(&bytes).into_owned())
    }

    pub async fn json<T: serde::de::DeserializeOwned>(self) -> Result<T, Error> {
        let bytes = self.bytes().await?;
        serde_json::from_slice(&bytes).map_err(|e| {
            error(
                &format!(
                    "a body that is not the JSON asked for ({} bytes)",
                    bytes.len()
                ),
                e,
            )
        })
    }

    /// The next piece of the body as it arrives; `None` at its end.
    pub async fn chunk(&mut self) -> Result<Option<Bytes>, Error> {
        let deadline = self.deadline;
        let body = &mut self.body;
        Self::within(deadline, async move {
            while let Some(frame) = body.frame().await {
                let frame = frame.map_err(|e| error("reading the body", e))?;
                if let Ok(data) = frame.into_data() {
                    return Ok(Some(data));
                }
            }
            Ok(None)
        })
        .await
    }
}

pub mod multipart {
    //! `multipart/form-data` bodies (RFC 7578), as reqwest's `multipart` writes them.

    pub struct Part {
        bytes: Vec<u8>,
        file_name: Option<String>,
        mime: Option<String>,
    }

    impl Part {
        pub fn bytes(bytes: impl Into<Vec<u8>>) -> Part {
            Part {
                bytes: bytes.into(),
                file_name: None,
                mime: None,
            }
        }

        pub fn text(text: impl Into<String>) -> Part {
            Part::bytes(text.into().into_bytes())
        }

        pub fn file_name(mut self, name: impl Into<String>) -> Part {
            self.file_name = Some(name.into());
            self
        }

        pub fn mime_str(mut self, mime: &str) -> Result<Part, super::Error> {
            self.mime = Some(mime.to_string());
            Ok(self)
        }
    }

    #[derive(Default)]
    pub struct Form {
        parts: Vec<(String, Part)>,
    }

    impl Form {
        pub fn new() -> Form {
            Form::default()
        }

        pub fn part(mut self, name: impl Into<String>, part: Part) -> Form {
            self.parts.push((name.into(), part));
            self
        }

        pub fn text(self, name: impl Into<String>, value: impl Into<String>) -> Form {
            self.part(name, Part::text(value))
        }

        /// The `Content-Type` (with its boundary) and the body.
        pub(super) fn encode(self) -> (String, Vec<u8>) {
            let boundary = boundary(&self.parts);
            let mut body = Vec::new();
            for (name, part) in self.parts {
                body.extend_from_slice(format!("--{boundary}\r\n").as_bytes());
                let mut disposition = format!("Content-Disposition: form-data; name=\"{name}\"");
                if let Some(f) = &part.file_name {
                    disposition.push_str(&format!("; filename=\"{f}\""));
                }
                body.extend_from_slice(disposition.as_bytes());
                body.extend_from_slice(b"\r\n");
                if let Some(m) = &part.mime {
                    body.extend_from_slice(format!("Content-Type: {m}\r\n").as_bytes());
                }
                body.extend_from_slice(b"\r\n");
                body.extend_from_slice(&part.bytes);
                body.extend_from_slice(b"\r\n");
            }
            body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
            (format!("multipart/form-data; boundary={boundary}"), body)
        }
    }

    /// A boundary no part contains (a counter until one fits; the parts are test files).
    fn boundary(parts: &[(String, Part)]) -> String {
        (0u64..)
            .map(|i| format!("mocapdb-test-boundary-{i:016x}"))
            .find(|b| {
                !parts
                    .iter()
                    .any(|(_, p)| p.bytes.windows(b.len()).any(|w| w == b.as_bytes()))
            })
            .unwrap()
    }
}
