//! A take's original, the bytes uploaded: `GET /v1/takes/{id}/original` serves them as they
//! came, and [`exact_take`] parses them again for `GET /v1/takes/{id}/frames?exact=true` (the
//! capture itself rather than the compressed frames, which are within ε of it).
//!
//! The principal function is [`load`]: the stored form of a take's original, read under the
//! request memory budget. A take without one is 404 `no_original`, saying why (uploaded
//! before the store kept originals, or stored with `store.keep_originals` off); one whose
//! recorded size (from the stored header, before anything is decompressed) would make the
//! request hold more than `server.max_request_memory_bytes` is 422 `original_too_large`.
//!
//! ASF/AMC originals (two files) are answered as `multipart/mixed` (RFC 2046): one request
//! gives both files, each a part with its own `Content-Disposition` file name and
//! `X-Content-SHA256`, readable by any MIME parser (Python's `email`); `?part=asf` or
//! `?part=amc` answers one file alone, for `curl -o`. A zip would need an archive dependency
//! and a second copy of the bytes for no gain: the parts are kept uncompressed-equal anyway.

use super::error::ApiError;
use super::takes::parse_id;
use super::work::blocking;
use super::AppState;
use crate::formats;
use crate::original::{Original, Summary};
use crate::search::Index;
use crate::store::{TakeId, TakeMeta};
use crate::take::Take;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderName, HeaderValue};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

/// The header carrying the hex SHA-256 of what is answered (see [`Original::sha256`]).
pub const SHA256_HEADER: &str = "x-content-sha256";

/// A take's original in its stored form, with what its header says.
pub(super) struct Stored {
    pub meta: TakeMeta,
    pub bytes: Vec<u8>,
    pub summary: Summary,
}

/// The stored original of take `id`: 404 `not_found` without the take, 404 `no_original`
/// (with the reason) without an original. `keeping` is the service's `store.keep_originals`.
pub(super) fn load(
    store: &crate::store::Store,
    id: TakeId,
    keeping: bool,
) -> Result<Stored, ApiError> {
    let Some(meta) = store.take(id)? else {
        return Err(ApiError::not_found(format!("no take with id {id}")));
    };
    let Some(bytes) = store.original(id)? else {
        let since = store.originals_since()?;
        let why = if id < since {
            format!(
                "take {id} was uploaded before this store kept originals (takes {since} and \
                 later have theirs): only its compressed frames are kept, within the model's \
                 tolerance of the capture (GET /v1/takes/{id}/frames)"
            )
        } else {
            format!(
                "take {id} was stored without its original: store.keep_originals was off when \
                 it was uploaded{} (or it was indexed with `mocapdb index --no-originals`); \
                 only its compressed frames are kept (GET /v1/takes/{id}/frames)",
                if keeping { "" } else { " (it is off now)" }
            )
        };
        return Err(ApiError::new(
            axum::http::StatusCode::NOT_FOUND,
            "no_original",
            why,
        ));
    };
    let summary =
        Summary::of_stored(&bytes).map_err(|e| ApiError::internal(format!("take {id}: {e}")))?;
    Ok(Stored {
        meta,
        bytes,
        summary,
    })
}

impl Stored {
    /// Bytes uploaded (the header's record).
    pub fn raw(&self) -> usize {
        usize::try_from(self.summary.bytes).unwrap_or(usize::MAX)
    }

    /// Decompresses the original, refusing first (422 `original_too_large`) when the stored
    /// form and `copies` times the uploaded bytes would be over `budget`.
    pub fn open(&self, id: TakeId, copies: usize, budget: usize) -> Result<Original, ApiError> {
        self.fits(id, copies, budget)?;
        Original::from_stored(&self.bytes, self.summary.bytes)
            .map_err(|e| ApiError::internal(format!("take {id}: {e}")))
    }

    /// 422 `original_too_large` unless the stored form and `copies` times the uploaded bytes
    /// fit `budget`.
    pub fn fits(&self, id: TakeId, copies: usize, budget: usize) -> Result<(), ApiError> {
        let raw = self.raw();
        let need = raw.saturating_mul(copies).saturating_add(self.bytes.len());
        if need > budget {
            return Err(too_large(
                id,
                format!(
                    "its original is {} bytes ({} stored); answering it would hold about {} MiB",
                    raw,
                    self.bytes.len(),
                    need >> 20
                ),
                budget,
            ));
        }
        Ok(())
    }
}

fn too_large(id: TakeId, what: String, budget: usize) -> ApiError {
    ApiError::unprocessable(
        "original_too_large",
        format!(
            "take {id}: {what}, over the memory budget of a request, {} MiB \
             (server.max_request_memory_bytes = {budget})",
            budget >> 20
        ),
    )
}

#[derive(Debug, Deserialize)]
pub struct OriginalQuery {
    /// One part of a several-file original (`asf` or `amc`), as it was uploaded.
    pub part: Option<String>,
}

/// `GET /v1/takes/{id}/original?part=`: the bytes as uploaded, with their content type, a
/// download file name and `X-Content-SHA256`; ASF/AMC as `multipart/mixed` (module doc).
pub async fn original(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<OriginalQuery>,
) -> Result<Response, ApiError> {
    let id = parse_id(&id)?;
    let (budget, keeping) = (state.request_memory, state.keep_originals);
    blocking(move || {
        let holder = super::takes::holder_of(&state, id)?;
        let stored = load(holder.store(), id, keeping)?;
        let whole_multipart = q.part.is_none() && stored.summary.format == "amc";
        // A multipart answer copies the parts into its body.
        let o = stored.open(id, if whole_multipart { 2 } else { 1 }, budget)?;
        let name = file_stem(&stored.meta.name);
        drop(stored);
        if let Some(p) = q.part.as_deref() {
            return one_part(o, p, &name);
        }
        if o.parts.len() == 1 {
            let ext = o.format.clone();
            let content_type = o.content_type();
            let sha = o.sha256();
            let bytes = o.parts.into_iter().next().expect("one part").bytes;
            return Ok(file_response(
                content_type,
                &format!("{name}.{ext}"),
                &sha,
                bytes,
            ));
        }
        Ok(multipart(&o, &name))
    })
    .await
}

/// A take's name as a file name (no quotes, slashes or backslashes).
fn file_stem(name: &str) -> String {
    name.replace(['"', '\\', '/'], "")
}

/// One part of an original (`?part=`): 422 `invalid_parameter` naming the parts otherwise.
fn one_part(o: Original, part: &str, name: &str) -> Result<Response, ApiError> {
    let names: Vec<String> = o.parts.iter().map(|p| p.name.clone()).collect();
    let Some(p) = o.parts.into_iter().find(|p| p.name == part) else {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            format!(
                "part {part:?}: this original has the parts {}",
                names.join(", ")
            ),
        ));
    };
    let ext = if p.name == "file" {
        o.format.as_str()
    } else {
        p.name.as_str()
    };
    let content_type = if o.format == "amc" {
        "text/plain; charset=utf-8"
    } else {
        Original::file(&o.format, "", Vec::new()).content_type()
    };
    let sha = Original::part_sha256(&p.bytes);
    Ok(file_response(
        content_type,
        &format!("{name}.{ext}"),
        &sha,
        p.bytes,
    ))
}

fn file_response(content_type: &str, file: &str, sha: &str, bytes: Vec<u8>) -> Response {
    let mut r = bytes.into_response();
    let h = r.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_str(content_type).expect("content types are ASCII"),
    );
    disposition(h, file);
    h.insert(
        HeaderName::from_static(SHA256_HEADER),
        HeaderValue::from_str(sha).expect("hex is ASCII"),
    );
    r
}

/// `Content-Disposition: attachment; filename="..."`; a name that is not a header value
/// (non-ASCII) is replaced by `take.<ext>`.
fn disposition(h: &mut axum::http::HeaderMap, file: &str) {
    let v = HeaderValue::from_str(&format!("attachment; filename=\"{file}\""))
        .ok()
        .filter(|_| file.is_ascii())
        .unwrap_or_else(|| {
            let ext = file.rsplit('.').next().unwrap_or("bin");
            HeaderValue::from_str(&format!("attachment; filename=\"take.{ext}\""))
                .unwrap_or(HeaderValue::from_static("attachment"))
        });
    h.insert(header::CONTENT_DISPOSITION, v);
}

/// Every part of `o` in one `multipart/mixed` body; the boundary occurs in no part.
fn multipart(o: &Original, name: &str) -> Response {
    let sha = o.sha256();
    let mut boundary = format!("mocapdb-original-{}", &sha[..32]);
    while o
        .parts
        .iter()
        .any(|p| contains(&p.bytes, boundary.as_bytes()))
    {
        boundary.push('x');
    }
    let mut body = Vec::with_capacity(o.parts.iter().map(|p| p.bytes.len() + 512).sum());
    for p in &o.parts {
        body.extend_from_slice(
            format!(
                "--{boundary}\r\nContent-Type: text/plain; charset=utf-8\r\n\
                 Content-Disposition: attachment; name=\"{n}\"; filename=\"{name}.{n}\"\r\n\
                 Content-Length: {len}\r\nX-Content-SHA256: {h}\r\n\r\n",
                n = p.name,
                len = p.bytes.len(),
                h = Original::part_sha256(&p.bytes),
            )
            .as_bytes(),
        );
        body.extend_from_slice(&p.bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    let mut r = body.into_response();
    let h = r.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_str(&format!("multipart/mixed; boundary=\"{boundary}\""))
            .expect("the boundary is ASCII"),
    );
    disposition(h, &format!("{name}.{}.multipart", o.format));
    h.insert(
        HeaderName::from_static(SHA256_HEADER),
        HeaderValue::from_str(&sha).expect("hex is ASCII"),
    );
    r
}

fn contains(hay: &[u8], needle: &[u8]) -> bool {
    hay.windows(needle.len()).any(|w| w == needle)
}

/// Bytes parsing `o` holds beyond its own bytes, from the sizes its headers declare (the
/// same accounting as an upload's: C3D points twice while a profile renames them; BVH rows'
/// channels as f64 and the points twice; JSON values as f32 with their growth and the take).
fn parse_need(o: &Original, name: &str) -> Result<usize, ApiError> {
    let part = |p: &str| {
        o.part(p)
            .ok_or_else(|| ApiError::internal(format!("the original has no {p} part")))
    };
    Ok(match o.format.as_str() {
        "json" => part("file")?.len().saturating_mul(7),
        "c3d" => {
            let (frames, points) = formats::c3d::declared_size(name, part("file")?)?;
            frames.saturating_mul(points).saturating_mul(26)
        }
        "bvh" => {
            let d = formats::bvh::declared_size(name, part("file")?)?;
            d.frames.saturating_mul(8 * d.channels + 26 * d.points)
        }
        "amc" => {
            let sk = formats::asf_amc::parse_asf(&format!("{name}.asf"), part("asf")?)?;
            formats::asf_amc::declared_frames(part("amc")?)
                .saturating_mul(8 * sk.dof_count() + 26 * (sk.bones.len() + 1))
        }
        f => {
            return Err(ApiError::internal(format!(
                "original of unknown format {f:?}"
            )))
        }
    })
}

/// The take parsed from its original, over the model's markers, as it was imported (the
/// unit and profile recorded with it): what `frames?exact=true` answers. `check(fixed)` is
/// the answer's own bound given the bytes the request holds besides it (the export's
/// [`super::export::Request::check_size`]); it runs before decompressing (with the stored and
/// uploaded sizes) and again before parsing (with what parsing holds).
pub(super) fn exact_take(
    state: &AppState,
    index: &Index,
    id: TakeId,
    budget: usize,
    check: impl Fn(usize) -> Result<(), ApiError>,
) -> Result<Take, ApiError> {
    let (o, meta) = open_to_parse(state, index.store(), id, budget, check)?;
    let info = crate::ingest::import_info(index, id)?;
    let take = crate::retrain::read_original(
        &o,
        info.as_ref(),
        &state.import,
        &index.model,
        &meta.name,
        &super::body::read_json_original,
    )
    .map_err(|e| ApiError::internal(format!("take {id}: its original does not parse: {e}")))?;
    drop(o);
    let mut take = take.select(&index.model.labels).map_err(|lacking| {
        ApiError::internal(format!(
            "take {id}: its original lacks the model's markers {}",
            lacking.join(" ")
        ))
    })?;
    take.name = meta.name;
    Ok(take)
}

/// The take of a body without a model, parsed from its original as it was imported (every
/// point the file has, as the profile read them): what its `frames` answer.
pub(super) fn unbound_take(
    state: &AppState,
    store: &crate::store::Store,
    import: &crate::import::ImportOptions,
    id: TakeId,
    budget: usize,
    check: impl Fn(usize) -> Result<(), ApiError>,
) -> Result<Take, ApiError> {
    let (o, meta) = open_to_parse(state, store, id, budget, check)?;
    let info = crate::ingest::import_info_in(store, id)?;
    let mut take = crate::retrain::parse_original(&o, info.as_ref(), import, &meta.name)
        .map_err(|e| ApiError::internal(format!("take {id}: its original does not parse: {e}")))?;
    take.name = meta.name;
    Ok(take)
}

/// Take `id`'s original decompressed, once it is known to fit `budget` with what parsing it
/// holds; `check` as [`exact_take`]'s.
fn open_to_parse(
    state: &AppState,
    store: &crate::store::Store,
    id: TakeId,
    budget: usize,
    check: impl Fn(usize) -> Result<(), ApiError>,
) -> Result<(Original, TakeMeta), ApiError> {
    let stored = load(store, id, state.keep_originals)?;
    let raw = stored.raw();
    let held = raw.saturating_add(stored.bytes.len());
    stored.fits(id, 1, budget)?;
    check(held)?;
    let o = stored.open(id, 1, budget)?;
    let meta = stored.meta.clone();
    drop(stored);
    let parse = parse_need(&o, &meta.name)?;
    if held.saturating_add(parse) > budget {
        return Err(too_large(
            id,
            format!(
                "parsing its original ({raw} bytes) would hold about {} MiB",
                held.saturating_add(parse) >> 20
            ),
            budget,
        ));
    }
    check(held.saturating_add(parse))?;
    Ok((o, meta))
}
