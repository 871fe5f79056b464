"""A PEP 517 build backend in the standard library alone, so that ``pip install
./clients/python`` needs nothing from a package index (studio machines are often offline, and
pip's build isolation would otherwise fetch setuptools). It builds the one pure-Python package
``mocapdb_client`` into a ``py3-none-any`` wheel, an editable wheel (a ``.pth`` file) or an
sdist; name, version, summary and Python requirement come from ``pyproject.toml``'s
``[project]`` table.
"""

import base64
import hashlib
import io
import os
import re
import tarfile
import zipfile

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = "mocapdb_client"


def _project():
    with open(os.path.join(HERE, "pyproject.toml"), encoding="utf-8") as f:
        text = f.read()
    table = re.search(r"^\[project\]\s*$(.*?)(?=^\[|\Z)", text, re.M | re.S).group(1)
    fields = dict(re.findall(r'^([\w-]+)\s*=\s*"([^"]*)"\s*$', table, re.M))
    return fields


def _dist_name():
    p = _project()
    with open(os.path.join(HERE, PACKAGE, "__init__.py"), encoding="utf-8") as f:
        m = re.search(r'^__version__ = "([^"]+)"', f.read(), re.M)
    if m is None or m.group(1) != p["version"]:
        raise RuntimeError(f"pyproject.toml says version {p['version']}, "
                           f"{PACKAGE}/__init__.py says {m and m.group(1)}")
    return re.sub(r"[-_.]+", "_", p["name"]), p["version"]


def _metadata():
    p = _project()
    with open(os.path.join(HERE, "README.md"), encoding="utf-8") as f:
        readme = f.read()
    return (
        "Metadata-Version: 2.1\n"
        f"Name: {p['name']}\n"
        f"Version: {p['version']}\n"
        f"Summary: {p.get('description', '')}\n"
        f"Requires-Python: {p.get('requires-python', '>=3.9')}\n"
        "Description-Content-Type: text/markdown\n"
        "\n" + readme
    )


def _package_files():
    root = os.path.join(HERE, PACKAGE)
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
        for name in sorted(filenames):
            if name.endswith((".pyc", ".pyo")):
                continue
            full = os.path.join(dirpath, name)
            yield full, os.path.relpath(full, HERE).replace(os.sep, "/")


def _write_wheel(wheel_directory, files):
    """``files``: (archive path, bytes). Adds the dist-info and returns the wheel's name."""
    dist, version = _dist_name()
    info = f"{dist}-{version}.dist-info"
    wheel_meta = (
        "Wheel-Version: 1.0\nGenerator: mocapdb_build\nRoot-Is-Purelib: true\n"
        "Tag: py3-none-any\n"
    )
    files = list(files) + [
        (f"{info}/METADATA", _metadata().encode("utf-8")),
        (f"{info}/WHEEL", wheel_meta.encode("utf-8")),
        (f"{info}/top_level.txt", f"{PACKAGE}\n".encode("utf-8")),
    ]
    record = []
    for arc, data in files:
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        record.append(f"{arc},sha256={digest},{len(data)}")
    record.append(f"{info}/RECORD,,")
    files.append((f"{info}/RECORD", ("\n".join(record) + "\n").encode("utf-8")))
    name = f"{dist}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(os.path.join(wheel_directory, name), "w", zipfile.ZIP_DEFLATED) as z:
        for arc, data in files:
            z.writestr(zipfile.ZipInfo(arc, date_time=(2020, 1, 1, 0, 0, 0)), data,
                       zipfile.ZIP_DEFLATED)
    return name


def get_requires_for_build_wheel(config_settings=None):
    """Nothing to install to build."""
    return []


def get_requires_for_build_sdist(config_settings=None):
    """Nothing to install to build."""
    return []


def get_requires_for_build_editable(config_settings=None):
    """Nothing to install to build."""
    return []


def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    """The package's files and its metadata as a pure-Python wheel."""
    files = []
    for full, arc in _package_files():
        with open(full, "rb") as f:
            files.append((arc, f.read()))
    return _write_wheel(wheel_directory, files)


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    """A wheel holding only a ``.pth`` file that puts this folder on ``sys.path``."""
    return _write_wheel(wheel_directory, [(f"{PACKAGE}.pth", (HERE + "\n").encode("utf-8"))])


def build_sdist(sdist_directory, config_settings=None):
    """The package, its tests, this backend and the metadata as ``.tar.gz``."""
    dist, version = _dist_name()
    base = f"{dist}-{version}"
    name = f"{base}.tar.gz"
    with tarfile.open(os.path.join(sdist_directory, name), "w:gz", format=tarfile.PAX_FORMAT) as t:
        for rel in ("pyproject.toml", "README.md", "_build", PACKAGE, "tests"):
            t.add(os.path.join(HERE, rel), arcname=f"{base}/{rel}",
                  filter=lambda ti: None if "__pycache__" in ti.name else ti)
        data = _metadata().encode("utf-8")
        ti = tarfile.TarInfo(f"{base}/PKG-INFO")
        ti.size = len(data)
        t.addfile(ti, io.BytesIO(data))
    return name
