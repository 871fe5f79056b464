"""The mocapdb HTTP/JSON client (standard library only: http.client, json)."""

import array
import http.client
import json
import math
import os
import struct
import sys
import urllib.parse
import uuid
from typing import (
    Any,
    Dict,
    Iterable,
    Iterator,
    List,
    NamedTuple,
    Optional,
    Sequence,
    Tuple,
    Union,
)

from .errors import (
    Conflict,
    ConnectionFailed,
    FilesRefused,
    InvalidInput,
    MocapdbError,
    PayloadTooLarge,
    UnsupportedMediaType,
    error_for,
)

__all__ = ["Client", "FolderUpload", "Refusal", "select_markers"]

PathOrBytes = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview]
Rows = Sequence[Sequence[Optional[float]]]

_EXT_FORMAT = {".c3d": "c3d", ".bvh": "bvh", ".json": "json"}


def _rows(frames: Any) -> List[List[Optional[float]]]:
    """Frames as JSON-ready lists: a NumPy array (or anything with ``tolist``) is converted,
    and NaN becomes ``null`` (the service's mark of a missing coordinate)."""
    if hasattr(frames, "tolist"):
        frames = frames.tolist()
    out = []
    for row in frames:
        if hasattr(row, "tolist"):
            row = row.tolist()
        out.append(
            [None if v is None or (isinstance(v, float) and math.isnan(v)) else v for v in row]
        )
    return out


_BINARY = "application/octet-stream"
# The binary answer's method codes (openapi.yaml, /v1/estimate).
_METHODS = ("measured", "principal_map", "subspace_fit", "undecided", "filled")
# Bit 0 of a binary answer's header flags: the per-sample error block follows the methods.
_FLAG_ERROR_BLOCK = 1


def _frames_body(labels: Sequence[str], frames: Any, fps: Optional[float]) -> Dict[str, Any]:
    body: Dict[str, Any] = {"labels": list(labels), "frames": _rows(frames)}
    if fps is not None:
        body["fps"] = fps
    return body


def select_markers(frames: Dict[str, Any], labels: Sequence[str]) -> List[List[Optional[float]]]:
    """The rows of some markers out of a frames dict (``{"labels", "frames"}``, as
    :meth:`Client.frames` returns): per frame the 3 coordinates of each of ``labels``, in that
    order. E.g. the principal and root markers for :meth:`Client.estimate`."""
    try:
        idx = [frames["labels"].index(m) for m in labels]
    except ValueError as e:
        raise ValueError(f"{e}; the frames have {frames['labels']}") from None
    return [[row[3 * i + c] for i in idx for c in range(3)] for row in frames["frames"]]


def _query_frames(frames: Any, labels: Optional[Sequence[str]], fps: Optional[float]) -> Dict[str, Any]:
    """A query's frames: a ``{"labels", "frames", "fps"}`` dict, or rows with ``labels``."""
    if isinstance(frames, dict):
        return _frames_body(frames["labels"], frames["frames"], frames.get("fps", fps))
    if labels is None:
        raise ValueError("frames given as rows need labels")
    return _frames_body(labels, frames, fps)


def _tag_list(tags: Optional[Iterable[str]]) -> Optional[str]:
    """Tags as the service's query parameters take them: comma-separated (a tag holds no
    comma); a lone string is one tag, not its letters."""
    if tags is None:
        return None
    if isinstance(tags, str):
        tags = [tags]
    return ",".join(tags) or None


def _idempotency(key: Optional[str]) -> Optional[Dict[str, str]]:
    return None if key is None else {"Idempotency-Key": key}


def _read(src: PathOrBytes) -> Tuple[bytes, Optional[str], Optional[str]]:
    """A body from a path or bytes: ``(bytes, the file's stem, the format its extension
    names)``, both ``None`` for bytes."""
    if isinstance(src, (bytes, bytearray, memoryview)):
        return bytes(src), None, None
    path = os.fspath(src)
    with open(path, "rb") as f:
        data = f.read()
    stem, ext = os.path.splitext(os.path.basename(path))
    return data, stem, _EXT_FORMAT.get(ext.lower())


class Refusal(NamedTuple):
    """A file :meth:`Client.upload_folder` sent and the service refused: its path and the
    typed error (``error.status``, ``error.code``, ``error.message`` say why)."""

    path: str
    error: MocapdbError


class FolderUpload(List[Dict[str, Any]]):
    """What :meth:`Client.upload_folder` did: a list of the ``Ingested`` summaries of the files
    stored (in file order, as before), and ``refused``, a list of :class:`Refusal`."""

    def __init__(self, stored: Iterable[Dict[str, Any]] = (),
                 refused: Iterable[Refusal] = ()) -> None:
        super().__init__(stored)
        self.refused: List[Refusal] = list(refused)

    @property
    def stored(self) -> List[Dict[str, Any]]:
        """The summaries of the files stored (the list itself, as a plain list)."""
        return list(self)


# The answers that refuse one file and leave the next one worth sending: bad or malformed
# data, a name taken by other bytes, a file over the limits, a format the service does not
# read. Others (401, 403, 404, 421, 5xx, no answer) would refuse every file: they stop.
_FILE_REFUSALS = (InvalidInput, Conflict, PayloadTooLarge, UnsupportedMediaType)


def _drop_none(d: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in d.items() if v is not None}


class Client:
    """A client of one mocapdb service.

    ``Client("http://127.0.0.1:8080", token="...")``. The token is sent as
    ``Authorization: Bearer <token>`` (writes need it once the service has ``auth.tokens``).
    ``timeout`` is the seconds one request may take on the socket (connect, each read).

    Every method raises a :class:`~mocapdb_client.MocapdbError` subclass for an error answer
    (:class:`~mocapdb_client.NotFound`, :class:`~mocapdb_client.Conflict`,
    :class:`~mocapdb_client.InvalidInput`, ...) and
    :class:`~mocapdb_client.ConnectionFailed` when the service could not be reached.
    Coordinates are millimetres, Z up, like the service's.
    """

    def __init__(self, base_url: str, token: Optional[str] = None, timeout: float = 60.0) -> None:
        """Makes a client of the service at ``base_url`` (e.g. ``http://127.0.0.1:8080``)."""
        parts = urllib.parse.urlsplit(base_url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"base_url must be an http(s) URL like http://127.0.0.1:8080, "
                             f"not {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout = timeout

    def __repr__(self) -> str:
        return f"Client({self.base_url!r})"

    # ---------------------------------------------------------------- plumbing

    def request(
        self,
        method: str,
        path: str,
        query: Optional[Dict[str, Any]] = None,
        body: Optional[bytes] = None,
        content_type: Optional[str] = None,
        json_body: Any = None,
        headers: Optional[Dict[str, str]] = None,
    ) -> Tuple[int, Dict[str, str], bytes]:
        """Sends one request and returns ``(status, headers, body bytes)`` of a 2xx answer;
        raises the typed error for any other. ``query`` values of ``None`` are left out,
        booleans are sent as ``true``/``false``; ``headers`` are sent besides the client's
        own. The building block of every other method."""
        url = self.base_url + path
        if query:
            q = {
                k: ("true" if v is True else "false" if v is False else v)
                for k, v in query.items()
                if v is not None
            }
            if q:
                url += "?" + urllib.parse.urlencode(q)
        extra = headers or {}
        headers = {"Accept": "application/json"}
        headers.update(extra)
        if json_body is not None:
            body = json.dumps(json_body, allow_nan=False).encode("utf-8")
            content_type = "application/json"
        if content_type:
            headers["Content-Type"] = content_type
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        return self._send(method, url, headers, body)

    def _send(
        self, method: str, url: str, headers: Dict[str, str], body: Optional[bytes]
    ) -> Tuple[int, Dict[str, str], bytes]:
        # http.client rather than urllib.request: when the service refuses a body before
        # reading all of it (413 over its body limit) and closes, sending fails with a broken
        # pipe, but its answer is already on the socket; urllib would lose it.
        parts = urllib.parse.urlsplit(url)
        cls = http.client.HTTPSConnection if parts.scheme == "https" else http.client.HTTPConnection
        target = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
        conn = cls(parts.hostname, parts.port, timeout=self.timeout)
        send_error: Optional[BaseException] = None
        try:
            conn.putrequest(method, target, skip_accept_encoding=True)
            for k, v in headers.items():
                conn.putheader(k, v)
            if body is not None or method in ("POST", "PUT", "PATCH"):
                conn.putheader("Content-Length", str(len(body or b"")))
            conn.endheaders()
            if body:
                view = memoryview(body)
                try:
                    for i in range(0, len(view), 1 << 20):
                        conn.send(view[i:i + (1 << 20)])
                except (BrokenPipeError, ConnectionResetError) as e:
                    send_error = e  # the answer may still be there to read
            resp = conn.getresponse()
            data = resp.read()
            hdrs = {k.lower(): v for k, v in resp.getheaders()}
        except (OSError, http.client.HTTPException) as e:
            raise ConnectionFailed(url, send_error or e) from e
        finally:
            conn.close()
        if 200 <= resp.status < 300:
            return resp.status, hdrs, data
        raise error_for(resp.status, data, hdrs)

    def _json(self, method: str, path: str, **kw: Any) -> Any:
        _, _, data = self.request(method, path, **kw)
        return json.loads(data.decode("utf-8")) if data else None

    # ---------------------------------------------------------------- service

    def health(self) -> Dict[str, Any]:
        """``GET /healthz``: ``{"status": "alive"}`` while the process is up."""
        return self._json("GET", "/healthz")

    def ready(self) -> Dict[str, Any]:
        """``GET /readyz``: ``{"status": "ready", "model_leaves", "schema_version"}`` once the
        model is loaded and the store open."""
        return self._json("GET", "/readyz")

    # ---------------------------------------------------------------- model

    def model(self) -> Dict[str, Any]:
        """``GET /v1/model``: the loaded model (``markers``, ``principal_markers``,
        ``root_markers``, ``leaves``, ``depth``, ``tolerance_mm``, ``dim``, ``trained_on``,
        ``bones``, ...)."""
        return self._json("GET", "/v1/model")

    def leaves(self) -> List[Dict[str, Any]]:
        """``GET /v1/model/leaves``: every leaf (``id``, ``depth``, ``frames``,
        ``max_error_mm``)."""
        return self._json("GET", "/v1/model/leaves")["leaves"]

    def leaf(self, leaf_id: int) -> Dict[str, Any]:
        """``GET /v1/model/leaves/{id}``: one leaf's mean pose, axes and spread (local frame)."""
        return self._json("GET", f"/v1/model/leaves/{int(leaf_id)}")

    # ---------------------------------------------------------------- takes

    def takes(
        self,
        offset: Optional[int] = None,
        limit: int = 50,
        tags: Optional[Iterable[str]] = None,
        name_prefix: Optional[str] = None,
        cursor: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``GET /v1/takes``: one page of stored takes, ``{"takes": [...], "total", "offset",
        "limit", "next"}`` (``limit`` 1-1000), those carrying all of ``tags`` (at most 8) and
        named ``name_prefix``... when given. Pass a page's ``next`` as ``cursor`` for the page
        after it (stable while takes come and go; ``offset`` is not). See :meth:`iter_takes`
        for all of them."""
        query = {"offset": offset, "limit": limit, "cursor": cursor, "name_prefix": name_prefix,
                 "tag": _tag_list(tags)}
        return self._json("GET", "/v1/takes", query=query)

    def iter_takes(
        self,
        page_size: int = 200,
        tags: Optional[Iterable[str]] = None,
        name_prefix: Optional[str] = None,
    ) -> Iterator[Dict[str, Any]]:
        """Every stored take's summary (``id``, ``name``, ``fps``, ``frames``, ``tags``, ...)
        the filter admits, fetching pages of ``page_size`` by cursor as it goes."""
        tags = list(tags) if tags is not None else None
        cursor = None
        while True:
            page = self.takes(limit=page_size, tags=tags, name_prefix=name_prefix, cursor=cursor)
            yield from page["takes"]
            cursor = page.get("next")
            if not cursor:
                return

    def take(self, take_id: int) -> Dict[str, Any]:
        """``GET /v1/takes/{id}``: one take's metadata and its import report."""
        return self._json("GET", f"/v1/takes/{int(take_id)}")

    def find_take(self, name: str) -> Optional[Dict[str, Any]]:
        """The summary of the stored take named ``name``, or ``None`` (scans the listing)."""
        return next((t for t in self.iter_takes(name_prefix=name) if t["name"] == name), None)

    def set_tags(self, take_id: int, tags: Iterable[str]) -> Dict[str, Any]:
        """``PATCH /v1/takes/{id}`` with ``{"tags": [...]}``: replaces the take's tags (at most
        32, each 1-64 bytes of ``A-Z a-z 0-9 _ - . : /``). Returns its summary."""
        return self._json("PATCH", f"/v1/takes/{int(take_id)}", json_body={"tags": list(tags)})

    def edit_tags(
        self, take_id: int, add: Iterable[str] = (), remove: Iterable[str] = ()
    ) -> Dict[str, Any]:
        """``PATCH /v1/takes/{id}`` with ``{"add": [...], "remove": [...]}``. Returns the take's
        summary."""
        return self._json("PATCH", f"/v1/takes/{int(take_id)}",
                          json_body={"add": list(add), "remove": list(remove)})

    def bodies(self) -> List[Dict[str, Any]]:
        """``GET /v1/bodies``: the bodies the service holds (``name``, ``kind``, ``default``,
        ``takes``, ``generation``, ``markers``, ...), the default first. A body is what a model
        is trained on: a marker set or the canonical humanoid; each has its own model."""
        return self._json("GET", "/v1/bodies")["bodies"]

    def upload(
        self,
        path_or_bytes: PathOrBytes,
        name: Optional[str] = None,
        format: Optional[str] = None,
        replace: bool = False,
        unit: Optional[str] = None,
        profile: Optional[str] = None,
        tags: Optional[Iterable[str]] = None,
        idempotency_key: Optional[str] = None,
        body: Optional[str] = None,
        unit_force: bool = False,
    ) -> Dict[str, Any]:
        """``POST /v1/takes``: stores a C3D or BVH take (a file path, or its bytes).

        ``name`` defaults to the file's stem for a path (the service names an unnamed upload
        ``take``); ``format`` (``c3d``/``bvh``) defaults to the file's extension, else the
        service recognises the bytes. A name already stored with other bytes raises
        :class:`~mocapdb_client.Conflict` unless ``replace``. ``unit`` (``cmu``, ``mm``,
        ``cm``, ``m``, ``inch``) and ``profile`` say how a BVH/C3D is read; a ``unit`` that
        makes the performer shorter than 1.0 m or taller than 2.3 m raises
        :class:`~mocapdb_client.InvalidInput` (code ``implausible_unit``, naming the height and
        the unit that fits) unless ``unit_force=True``. Returns the
        ``Ingested`` summary (``id``, ``name``, ``frames``, ``compression_ratio``, ``import``,
        ``tags``, ``content_sha256``, ``body``, ...): the take goes to the body its labels
        name (a skeleton rig to ``canonical-humanoid``, a marker set to its own; see
        :meth:`bodies`), or to ``body``.

        Retry-safe: the same bytes under a stored name return that take (the service answers
        200 with its summary) instead of raising; ``idempotency_key`` (1-128 bytes of
        ``A-Z a-z 0-9 _ - . :``, e.g. a UUID) makes an unnamed retry safe too (other bytes with
        a used key raise :class:`~mocapdb_client.InvalidInput`, code
        ``idempotency_key_reused``). ``tags`` are stored with the take.
        """
        data, stem, ext_format = _read(path_or_bytes)
        name = stem if name is None else name
        format = ext_format if format is None else format
        query = {"name": name, "format": format, "replace": replace or None, "unit": unit,
                 "unit_force": unit_force or None, "profile": profile,
                 "tags": _tag_list(tags), "body": body}
        return self._json("POST", "/v1/takes", query=query, body=data,
                          content_type="application/octet-stream",
                          headers=_idempotency(idempotency_key))

    def upload_frames(
        self,
        labels: Sequence[str],
        frames: Rows,
        fps: Optional[float] = None,
        name: Optional[str] = None,
        replace: bool = False,
        tags: Optional[Iterable[str]] = None,
        idempotency_key: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/takes`` with JSON frames: ``labels`` (a subset of the model's markers,
        the root markers among them), per frame 3 coordinates per label (mm; ``None`` or NaN
        for a missing one), ``fps`` (service default 120). Returns the ``Ingested`` summary;
        ``tags`` and ``idempotency_key`` as :meth:`upload`."""
        query = {"name": name, "replace": replace or None, "tags": _tag_list(tags)}
        return self._json("POST", "/v1/takes", query=query,
                          json_body=_frames_body(labels, frames, fps),
                          headers=_idempotency(idempotency_key))

    def upload_asf_amc(
        self,
        asf: PathOrBytes,
        amc: PathOrBytes,
        name: Optional[str] = None,
        replace: bool = False,
        profile: Optional[str] = None,
        tags: Optional[Iterable[str]] = None,
        idempotency_key: Optional[str] = None,
        body: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/takes`` with an ASF skeleton and its AMC motion (paths or bytes), sent
        as ``multipart/form-data``. ``name`` defaults to the AMC file's stem for a path;
        ``tags`` and ``idempotency_key`` as :meth:`upload`."""
        parts = []
        for field, src in (("asf", asf), ("amc", amc)):
            data, stem, _ = _read(src)
            parts.append((field, f"{stem or field}.{field}", data))
            if field == "amc" and name is None:
                name = stem
        boundary = "mocapdb-" + uuid.uuid4().hex
        chunks = []
        for field, filename, data in parts:
            chunks.append(
                f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; '
                f'filename="{filename}"\r\nContent-Type: application/octet-stream\r\n\r\n'.encode()
            )
            chunks.append(data)
            chunks.append(b"\r\n")
        chunks.append(f"--{boundary}--\r\n".encode())
        return self._json("POST", "/v1/takes",
                          query={"name": name, "replace": replace or None, "profile": profile,
                                 "tags": _tag_list(tags), "body": body},
                          body=b"".join(chunks),
                          content_type=f"multipart/form-data; boundary={boundary}",
                          headers=_idempotency(idempotency_key))

    def upload_folder(
        self,
        folder: Union[str, "os.PathLike[str]"],
        replace: bool = False,
        raise_on_refused: bool = True,
        **kw: Any,
    ) -> "FolderUpload":
        """Uploads every ``.c3d`` and ``.bvh`` file directly in ``folder`` (sorted by name),
        each named by its stem (``kw`` as :meth:`upload`: ``tags``, ``unit``, ``profile``...).

        Every file is tried: one the service refuses (400, 409, 413, 415 or 422: a malformed
        file, markers the model lacks, a name stored with other bytes...) does not stop the
        others. Returns a :class:`FolderUpload`: the list of ``Ingested`` summaries of the
        files stored, in file order (a re-run answers the stored takes of unchanged files,
        so it is safe), with ``refused``, one :class:`Refusal` (``path``, ``error``) per file
        refused. By default refusals then raise :class:`~mocapdb_client.FilesRefused`, after
        every file was tried, carrying the same result (``.stored``, ``.refused``); with
        ``raise_on_refused=False`` the result is returned and the caller reads ``refused``.
        An answer that would refuse every file (401, 403, 404, 421, a 5xx, no answer) stops
        the upload and raises as :meth:`upload` does; the files before it stay stored.
        """
        folder = os.fspath(folder)
        files = sorted(
            f for f in os.listdir(folder) if os.path.splitext(f)[1].lower() in (".c3d", ".bvh")
        )
        result = FolderUpload()
        for f in files:
            path = os.path.join(folder, f)
            try:
                result.append(self.upload(path, replace=replace, **kw))
            except _FILE_REFUSALS as e:
                result.refused.append(Refusal(path, e))
        if result.refused and raise_on_refused:
            raise FilesRefused(result)
        return result

    def delete(self, take_id: int) -> None:
        """``DELETE /v1/takes/{id}``: deletes a take and everything of it (frames, signatures,
        index postings)."""
        self.request("DELETE", f"/v1/takes/{int(take_id)}")

    def frames(
        self,
        take_id: int,
        start: Optional[int] = None,
        stop: Optional[int] = None,
        fill: Optional[bool] = None,
        allow_jumps: Optional[bool] = None,
    ) -> Dict[str, Any]:
        """``GET /v1/takes/{id}/frames``: decoded poses of frames ``start`` (inclusive) to
        ``stop`` (exclusive), default all: ``{"id", "name", "labels", "fps", "from", "to",
        "frames": [[x, y, z, ...], ...]}`` in world mm (``None`` for a missing coordinate).
        With ``fill=True`` the take's gaps are filled first (nothing stored changes) and the
        answer adds, per frame, ``expected_error_mm``, ``mix`` and ``low_confidence`` (as
        :meth:`estimate`'s frames have them) and ``gaps``; ``allow_jumps`` as for
        :meth:`estimate`."""
        return self._json("GET", f"/v1/takes/{int(take_id)}/frames",
                          query={"from": start, "to": stop, "fill": fill,
                                 "allow_jumps": allow_jumps})

    def download_c3d(
        self,
        take_id: int,
        path: Optional[Union[str, "os.PathLike[str]"]] = None,
        start: Optional[int] = None,
        stop: Optional[int] = None,
    ) -> bytes:
        """``GET /v1/takes/{id}/frames?format=c3d``: the decoded take (or frames ``start`` to
        ``stop``) as a C3D file, written to ``path`` when given; returns the bytes."""
        _, _, data = self.request("GET", f"/v1/takes/{int(take_id)}/frames",
                                  query={"format": "c3d", "from": start, "to": stop})
        if path is not None:
            with open(os.fspath(path), "wb") as f:
                f.write(data)
        return data

    def export(
        self,
        take_id: int,
        format: str = "trc",
        path: Optional[Union[str, "os.PathLike[str]"]] = None,
        start: Optional[int] = None,
        stop: Optional[int] = None,
        start_s: Optional[float] = None,
        stop_s: Optional[float] = None,
        fps: Optional[float] = None,
    ) -> bytes:
        """``GET /v1/takes/{id}/frames?format=csv|trc|c3d``: the decoded take as a file (TRC as
        OpenSim reads it, CSV with a ``frame,time_s,<marker>_x,...`` header, or C3D), of frames
        ``start`` to ``stop`` or of seconds ``start_s`` to ``stop_s`` (exclusive ends),
        resampled to ``fps`` when given (linear; gaps stay gaps). Written to ``path`` when
        given; returns the bytes. An answer over the service's limits is ``InvalidInput``
        (422 ``export_too_large``, naming the highest fps that fits)."""
        if format not in ("csv", "trc", "c3d"):
            raise ValueError(f"format {format!r}: csv, trc or c3d")
        _, _, data = self.request("GET", f"/v1/takes/{int(take_id)}/frames",
                                  query={"format": format, "from": start, "to": stop,
                                         "from_s": start_s, "to_s": stop_s, "fps": fps})
        if path is not None:
            with open(os.fspath(path), "wb") as f:
                f.write(data)
        return data

    def signature(self, take_id: int, level: Optional[Union[str, int]] = None) -> Dict[str, Any]:
        """``GET /v1/takes/{id}/signature``: the take's cluster transition runs (``runs``,
        ``transitions``) at ``level`` (``leaf``, the default, or an indexed tree depth)."""
        return self._json("GET", f"/v1/takes/{int(take_id)}/signature", query={"level": level})

    # ---------------------------------------------------------------- analysis

    def search(
        self,
        take: Optional[int] = None,
        frames: Any = None,
        start: Optional[int] = None,
        stop: Optional[int] = None,
        k: Optional[int] = None,
        exclude_self: Optional[bool] = None,
        refine: Optional[bool] = None,
        candidates: Optional[int] = None,
        budget_ms: Optional[float] = None,
        align: Optional[bool] = None,
        takes: Optional[Iterable[int]] = None,
        max_distance: Optional[int] = None,
        level: Optional[int] = None,
        labels: Optional[Sequence[str]] = None,
        fps: Optional[float] = None,
        tags: Optional[Iterable[str]] = None,
        name_prefix: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/search``: the ``k`` nearest subsequences to a query motion.

        The query is a stored ``take`` (with frames ``start`` to ``stop``, default all), or
        ``frames``: either a ``{"labels", "frames", "fps"}`` dict (as :meth:`frames` returns)
        or rows of coordinates with ``labels`` (and ``fps``). Options left ``None`` take the
        service's defaults: ``k`` 5 (1-100), ``refine`` true (DTW re-ranking of the index's
        ``candidates``, 32, within ``budget_ms``, 20), ``align`` true (warp paths),
        ``exclude_self`` false (with ``take``: never return it), ``takes`` (only these ids),
        ``max_distance`` (largest edit distance), ``level`` 0 (leaves); ``tags`` (only takes
        carrying all of them) and ``name_prefix`` restrict the takes searched before ranking.

        Returns ``{"hits": [{"take", "name", "from", "to", "distance", "cost", "dtw_cost",
        "edits", "alignment", ...}], "query_signature", "query_frames", "refine"}``.
        """
        if (take is None) == (frames is None):
            raise ValueError("give exactly one of take or frames")
        body: Dict[str, Any] = {
            "take": take,
            "from": start,
            "to": stop,
            "k": k,
            "exclude_self": exclude_self,
            "refine": refine,
            "candidates": candidates,
            "budget_ms": budget_ms,
            "align": align,
            "takes": list(takes) if takes is not None else None,
            "max_distance": max_distance,
            "level": level,
            "tags": list(tags) if tags is not None else None,
            "name_prefix": name_prefix,
        }
        if frames is not None:
            body["frames"] = _query_frames(frames, labels, fps)
        return self._json("POST", "/v1/search", json_body=_drop_none(body))

    def estimate(
        self,
        labels: Sequence[str],
        frames: Rows,
        fps: Optional[float] = None,
        calibration: Optional[str] = None,
        bone_lengths: Optional[str] = None,
        allow_jumps: Optional[bool] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/estimate``: full poses from frames of some markers (the principal and
        root markers, or any frames with gaps: a gap is filled from the marker's trajectory,
        the frames' other markers and the model). ``calibration`` names a stored calibration
        applied to the markers first (see :meth:`calibrate`). ``bone_lengths``: ``"take"``
        (the server's default: estimates held to the performer's bone lengths, the
        calibration's or the median over these frames) or ``"off"`` (each frame alone).
        ``allow_jumps``: fill even where a given sample jumps impossibly far (otherwise
        ``InvalidInput``, 422 ``impossible_samples``, naming the marker and frames).

        Returns ``{"labels": <the model's markers>, "frames": [{"leaf", "method", "pose",
        "expected_error_mm", "mix", "low_confidence"}], "undecided_frames", "gaps"}``;
        ``pose`` has 3 coordinates per model marker (world mm); per marker,
        ``expected_error_mm`` is 0 for a measured sample, mm for an estimated one (``None``
        where unknown or missing), ``mix`` ``None`` for a measured sample, else the shares
        ``[time, take, model]``; ``low_confidence`` lists the indices of guessed markers."""
        return self._json("POST", "/v1/estimate",
                          query={"calibration": calibration, "bone_lengths": bone_lengths,
                                 "allow_jumps": allow_jumps},
                          json_body=_frames_body(labels, frames, fps))

    def estimate_f32(
        self,
        labels: Sequence[str],
        frames: Rows,
        fps: Optional[float] = None,
        calibration: Optional[str] = None,
        bone_lengths: Optional[str] = None,
        allow_jumps: Optional[bool] = None,
    ) -> Dict[str, Any]:
        """:meth:`estimate` over the binary layout (little-endian f32 both ways, openapi.yaml):
        no JSON text to make or parse, so faster for long takes. Returns ``{"labels", "fps",
        "poses": array('f') of frames x 3 x markers (NaN where undecided, unrounded),
        "leaves": [int or None], "methods": [str]}``, and from the answer's error block (every
        answer of a service that fills gaps has it; an older one's does not), per sample
        (frames x markers): ``"expected_error_mm"`` array('f') (0 measured, NaN unknown or
        missing), ``"mix"`` bytes of frames x markers x 3 shares (time, take, model, 0-255)
        and ``"sample_flags"`` bytes (bit 0 low confidence, bit 1 estimated)."""
        rows = _rows(frames)
        text = b"".join(bytes([len(b)]) + b for b in (l.encode("utf-8") for l in labels))
        off = -(-(32 + len(text)) // 4) * 4
        head = b"MCPF" + struct.pack("<HHIIdII", 1, 1, len(rows), len(labels), fps or 0.0, off, 0)
        values = array.array("f", (math.nan if v is None else v for r in rows for v in r))
        if sys.byteorder == "big":
            values.byteswap()
        body = (head + text).ljust(off, b"\0") + values.tobytes()
        _, _, data = self.request("POST", "/v1/estimate",
                                  query={"calibration": calibration, "bone_lengths": bone_lengths,
                                         "allow_jumps": allow_jumps},
                                  body=body, content_type=_BINARY,
                                  headers={"Accept": _BINARY})
        _, _, _, n, m, out_fps, off, flags = struct.unpack_from("<4sHHIIdII", data)
        at, out_labels = 32, []
        for _ in range(m):
            out_labels.append(data[at + 1:at + 1 + data[at]].decode("utf-8"))
            at += 1 + data[at]
        poses = array.array("f", data[off:off + 12 * n * m])
        if sys.byteorder == "big":
            poses.byteswap()
        leaves = struct.unpack_from(f"<{n}i", data, off + 12 * n * m)
        methods_at = off + 12 * n * m + 4 * n
        methods = data[methods_at:methods_at + n]
        out = {"labels": out_labels, "fps": out_fps, "poses": poses,
               "leaves": [None if x < 0 else x for x in leaves],
               "methods": [_METHODS[c] for c in methods]}
        if flags & _FLAG_ERROR_BLOCK:
            e = -(-(methods_at + n) // 4) * 4  # zeros up to a multiple of 4
            errors = array.array("f", data[e:e + 4 * n * m])
            if sys.byteorder == "big":
                errors.byteswap()
            out["expected_error_mm"] = errors
            out["mix"] = data[e + 4 * n * m:e + 7 * n * m]
            out["sample_flags"] = data[e + 7 * n * m:e + 8 * n * m]
        return out

    def compress(
        self,
        path_or_bytes: PathOrBytes,
        tolerance_mm: Optional[float] = None,
        format: Optional[str] = None,
        name: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/compress``: compresses a C3D/BVH file (path or bytes) at
        ``tolerance_mm`` (default the model's), decodes it and reports ``ratio``,
        ``max_error_mm``, ``rms_error_mm`` and per-frame errors. Nothing is stored."""
        data, _, ext_format = _read(path_or_bytes)
        format = ext_format if format is None else format
        return self._json("POST", "/v1/compress",
                          query={"tolerance_mm": tolerance_mm, "format": format, "name": name},
                          body=data, content_type="application/octet-stream")

    # ---------------------------------------------------------------- calibrations

    def calibrations(self) -> Dict[str, Any]:
        """``GET /v1/calibrations``: ``{"calibrations": [<summary>, ...], "limit"}``."""
        return self._json("GET", "/v1/calibrations")

    def calibration(self, name: str) -> Dict[str, Any]:
        """``GET /v1/calibrations/{name}``: one stored calibration."""
        return self._json("GET", "/v1/calibrations/" + urllib.parse.quote(name, safe=""))

    def calibrate(
        self,
        name: str,
        take: Optional[int] = None,
        start: Optional[int] = None,
        stop: Optional[int] = None,
        frames: Any = None,
        labels: Optional[Sequence[str]] = None,
        fps: Optional[float] = None,
        method: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``POST /v1/calibrations``: fits and stores a calibration named ``name`` from a
        stored ``take`` (frames ``start`` to ``stop``) or from ``frames`` (a
        ``{"labels", "frames", "fps"}`` dict, or rows with ``labels``); ``method`` is
        ``"affine"`` or ``"offset"`` (service default when ``None``). Returns its summary."""
        if (take is None) == (frames is None):
            raise ValueError("give exactly one of take or frames")
        body: Dict[str, Any] = {"name": name, "take": take, "from": start, "to": stop,
                                "method": method}
        if frames is not None:
            body["frames"] = _query_frames(frames, labels, fps)
        return self._json("POST", "/v1/calibrations", json_body=_drop_none(body))

    def delete_calibration(self, name: str) -> None:
        """``DELETE /v1/calibrations/{name}``: deletes a stored calibration."""
        self.request("DELETE", "/v1/calibrations/" + urllib.parse.quote(name, safe=""))
