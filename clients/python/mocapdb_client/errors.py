"""Typed errors of the mocapdb client.

The service answers every error with ``{"error": {"code": ..., "message": ...}}`` and a 4xx or
5xx status; :func:`error_for` turns that into the matching :class:`MocapdbError` subclass.
A request that never got an answer (refused connection, DNS failure, timeout) raises
:class:`ConnectionFailed`.
"""

from typing import Any, Dict, Mapping, Optional

__all__ = [
    "MocapdbError",
    "InvalidInput",
    "Unauthorized",
    "Forbidden",
    "NotFound",
    "Conflict",
    "PayloadTooLarge",
    "UnsupportedMediaType",
    "MisdirectedRequest",
    "Busy",
    "ServerError",
    "ConnectionFailed",
    "FilesRefused",
    "error_for",
]


class MocapdbError(Exception):
    """An error answer of the service (or, for :class:`ConnectionFailed`, no answer).

    Attributes:
        status: the HTTP status (``None`` when there was no answer).
        code: the service's machine-readable code, e.g. ``"unknown_markers"``,
            ``"duplicate_name"`` (``"http_<status>"`` when the body had none).
        message: the service's human-readable message.
        body: the decoded JSON body when there was one, else ``None``.
        headers: the response headers (a dict, lower-case names; empty without an answer).
    """

    def __init__(
        self,
        status: Optional[int],
        code: str,
        message: str,
        body: Any = None,
        headers: Optional[Mapping[str, str]] = None,
    ) -> None:
        super().__init__(status, code, message)
        self.status = status
        self.code = code
        self.message = message
        self.body = body
        self.headers: Dict[str, str] = dict(headers or {})

    def __str__(self) -> str:
        if self.status is None:
            return f"{self.code}: {self.message}"
        return f"{self.status} {self.code}: {self.message}"


class InvalidInput(MocapdbError):
    """400 or 422: the request or its motion data was refused (bad parameter, unknown markers,
    malformed file, invalid range, ...)."""


class Unauthorized(MocapdbError):
    """401: a write without a valid bearer token while the service has tokens configured."""


class Forbidden(MocapdbError):
    """403: a cross-site write was refused (foreign ``Origin`` / ``Sec-Fetch-Site``)."""


class NotFound(MocapdbError):
    """404: no such take, leaf, calibration or route."""


class Conflict(MocapdbError):
    """409: a take (or calibration) of that name exists; upload with ``replace=True``."""


class PayloadTooLarge(MocapdbError):
    """413: the body is over the service's body limit or its per-request memory budget (the
    message says how many frames would fit)."""


class UnsupportedMediaType(MocapdbError):
    """415: a body the service does not read (unknown format, a ``Content-Encoding``)."""


class MisdirectedRequest(MocapdbError):
    """421: the service does not answer the host name used; add it to
    ``server.allowed_hosts``."""


class Busy(MocapdbError):
    """503: the service is busy (no heavy-request slot within its timeout); retry later.

    ``retry_after`` is the ``Retry-After`` header in seconds when the service sent one.
    """

    @property
    def retry_after(self) -> Optional[float]:
        """Seconds the service asked to wait before retrying, or ``None``."""
        v = self.headers.get("retry-after")
        try:
            return float(v) if v is not None else None
        except ValueError:
            return None


class ServerError(MocapdbError):
    """Any other 5xx: the service failed on a valid request (a bug worth reporting)."""


class ConnectionFailed(MocapdbError, ConnectionError):
    """No answer from the service: connection refused or reset, name not resolved, or the
    client's timeout passed. ``reason`` is the underlying exception."""

    def __init__(self, url: str, reason: BaseException) -> None:
        super().__init__(None, "connection_failed", f"{url}: {reason}")
        self.url = url
        self.reason = reason


class FilesRefused(MocapdbError):
    """:meth:`Client.upload_folder` tried every file and the service refused some (a 4xx
    about the file: 400, 409, 413, 415, 422). Nothing was lost: ``result`` holds what was
    stored and what was refused (:class:`~mocapdb_client.FolderUpload`); ``stored`` and
    ``refused`` are its two parts. ``status`` is ``None`` (several answers), ``code``
    ``"files_refused"``, and the message names each refused file with the service's reason.
    """

    def __init__(self, result: Any) -> None:
        lines = [f"{r.path}: {r.error}" for r in result.refused]
        super().__init__(
            None,
            "files_refused",
            f"{len(result.refused)} of {len(result.refused) + len(result)} files refused "
            f"({len(result)} stored):\n" + "\n".join(lines),
        )
        self.result = result
        self.stored = list(result)
        self.refused = list(result.refused)


_BY_STATUS = {
    400: InvalidInput,
    401: Unauthorized,
    403: Forbidden,
    404: NotFound,
    409: Conflict,
    413: PayloadTooLarge,
    415: UnsupportedMediaType,
    421: MisdirectedRequest,
    422: InvalidInput,
    503: Busy,
}


def error_for(
    status: int, raw: bytes, headers: Optional[Mapping[str, str]] = None
) -> MocapdbError:
    """The typed error for an error answer: its status and raw body (the JSON error body,
    or anything else a proxy in between may have sent)."""
    import json

    body: Any = None
    code, message = f"http_{status}", ""
    try:
        body = json.loads(raw.decode("utf-8")) if raw else None
    except (UnicodeDecodeError, ValueError):
        message = raw[:500].decode("utf-8", "replace")
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        code = str(body["error"].get("code", code))
        message = str(body["error"].get("message", ""))
    cls = _BY_STATUS.get(status)
    if cls is None:
        cls = ServerError if status >= 500 else MocapdbError
    return cls(status, code, message, body, headers)
