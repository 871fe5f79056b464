"""Python client of the mocapdb motion-capture database service (standard library only).

    from mocapdb_client import Client, NotFound
    db = Client("http://127.0.0.1:8080", token="...")
    ids = [t["id"] for t in db.upload_folder("takes/")]
    hits = db.search(take=ids[0], start=0, stop=240, k=5, exclude_self=True)["hits"]
"""

from .client import Client
from .errors import (
    Busy,
    Conflict,
    ConnectionFailed,
    Forbidden,
    InvalidInput,
    MisdirectedRequest,
    MocapdbError,
    NotFound,
    PayloadTooLarge,
    ServerError,
    Unauthorized,
    UnsupportedMediaType,
)

__version__ = "0.1.0"

__all__ = [
    "Client",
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
]
