"""Python client of the mocapdb motion-capture database service (standard library only).

    from mocapdb_client import Client, NotFound
    db = Client("http://127.0.0.1:8080", token="...")
    ids = [t["id"] for t in db.upload_folder("takes/")]
    hits = db.search(take=ids[0], start=0, stop=240, k=5, exclude_self=True)["hits"]
"""

from . import errors
from .client import Client, FolderUpload, Refusal, select_markers
from .errors import *  # noqa: F401,F403 (the typed errors, errors.__all__)

__version__ = "0.1.0"

__all__ = ["Client", "FolderUpload", "Refusal", "select_markers"] + [n for n in errors.__all__ if n != "error_for"]
