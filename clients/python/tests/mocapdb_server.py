"""Starts a real `mocapdb serve` for the client's tests.

The binary is `$MOCAPDB_BIN` (`cargo test --test suite python_client::` sets it to the one cargo
built); without it the tests skip. The server listens on a free port of 127.0.0.1 (`--bind
127.0.0.1:0`, the bound address read from its first stdout line), with a model and store in a
temporary folder, bootstrapped from the repository's bundled sample (`data/sample/c3d`).
"""

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import unittest
import urllib.request

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
SAMPLE = os.path.join(REPO, "data", "sample")


class Server:
    """One `mocapdb serve` process: ``url``, ``token``, ``startup_secs``; :meth:`stop`."""

    def __init__(self, token=None, env=None, start_timeout=180.0):
        binary = os.environ.get("MOCAPDB_BIN")
        if not binary:
            raise unittest.SkipTest(
                "MOCAPDB_BIN is not set (cargo test --test suite python_client:: sets it)"
            )
        self.token = token
        self.dir = tempfile.mkdtemp(prefix="mocapdb-pyclient-")
        self.log_path = os.path.join(self.dir, "server.log")
        # Settings from the caller's environment would change what the tests see.
        penv = {k: v for k, v in os.environ.items() if not k.startswith("MOCAPDB__")}
        penv["MOCAPDB__MODEL__BOOTSTRAP_FROM"] = os.path.join(SAMPLE, "c3d")
        if token:
            penv["MOCAPDB__AUTH__TOKENS"] = token
        penv.update(env or {})
        t0 = time.monotonic()
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            [binary, "serve", "--bind", "127.0.0.1:0",
             "--store", os.path.join(self.dir, "store"),
             "--model", os.path.join(self.dir, "model.bin")],
            cwd=REPO, env=penv, stdout=subprocess.PIPE, stderr=self._log,
        )
        try:
            self.url = self._listening(t0 + start_timeout)
            self._wait_ready(t0 + start_timeout)
        except BaseException:
            self.stop()
            raise
        self.startup_secs = time.monotonic() - t0

    def _listening(self, deadline):
        prefix = b"mocapdb listening on "
        result = {}

        def read():
            for line in self.proc.stdout:
                if "url" not in result and line.startswith(prefix):
                    result["url"] = line[len(prefix):].strip().decode()
            # Keeps draining until the process exits (a full pipe would block it).

        threading.Thread(target=read, daemon=True).start()
        while "url" not in result:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mocapdb serve exited ({self.proc.returncode}) before "
                                   f"listening:\n{self.log()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"mocapdb serve did not listen in time:\n{self.log()}")
            time.sleep(0.02)
        return result["url"]

    def _wait_ready(self, deadline):
        while True:
            try:
                with urllib.request.urlopen(self.url + "/readyz", timeout=5) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"/readyz never answered 200:\n{self.log()}")
            time.sleep(0.05)

    def log(self):
        """The server's stderr so far (its last 4,000 characters)."""
        self._log.flush()
        with open(self.log_path, "rb") as f:
            return f.read().decode("utf-8", "replace")[-4000:]

    def stop(self):
        """Stops the process (SIGTERM, then SIGKILL after 10 s) and removes its folder."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def note(msg):
    """A line on stderr beside unittest's own output."""
    print(msg, file=sys.stderr, flush=True)
