"""Start ``motionlib serve`` as a real process for the web tests, and talk to it."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[3]
#: The console script installed beside this interpreter (``pip install -e .``).
MOTIONLIB = str(Path(sys.executable).parent / "motionlib")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def motionlib(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run the CLI as a separate process (as a user beside the server would)."""
    return subprocess.run([MOTIONLIB, *args], capture_output=True,
                          text=True, check=check, cwd=REPO, env=_env())


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # compiled kernels cached outside the checkout when the caller did not choose a place
    env.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / "motionlib-numba"))
    return env


@contextmanager
def running_server(lib: Path, *extra: str, host: str = "127.0.0.1",
                   start_timeout: float = 60) -> Iterator[str]:
    """``motionlib serve`` on a free port; yields its base URL; stops it afterwards."""
    port = free_port()
    proc = subprocess.Popen([MOTIONLIB, "serve", "--lib", str(lib),
                             "--host", host, "--port", str(port), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env=_env())
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + start_timeout
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"motionlib serve exited: {proc.stderr.read()}")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"motionlib serve did not start in {start_timeout} s") from None
                time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def get(url: str, *, data: bytes | None = None, headers: dict[str, str] | None = None,
        method: str | None = None) -> tuple[int, dict[str, str], bytes]:
    """(status, headers, body) of one request; HTTP errors are answers, not exceptions."""
    req = urllib.request.Request(url, data=data, headers=headers or {}, method=method)
    try:
        with urllib.request.urlopen(req, timeout=120) as res:
            return res.status, dict(res.headers), res.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def get_json(url: str, **kw: Any) -> tuple[int, Any]:
    status, _, body = get(url, **kw)
    return status, json.loads(body)


def post_json(url: str, doc: Any) -> tuple[int, Any]:
    return get_json(url, data=json.dumps(doc).encode(),
                    headers={"content-type": "application/json"}, method="POST")


def build_sample_library(root: Path) -> Path:
    """A library of the bundled samples, made by the CLI as a user would."""
    lib = root / "library"
    samples = REPO / "store" / "data" / "samples"
    motionlib("init", "--lib", str(lib))
    motionlib("ingest", str(samples), "--metadata", str(samples / "trials.csv"), "--lib", str(lib))
    return lib
