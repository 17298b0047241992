"""Helpers of the service tests: a bundle on disk (optionally with surrogate trees), a real
``hibridge serve`` process on loopback, a throwaway PostgreSQL cluster."""

from __future__ import annotations

import functools
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@functools.cache
def bundle_with_surrogates(root: str) -> Path:
    """A small deterministic bundle directory with fresh surrogate trees (explanations on)."""
    from _helpers_runtime import simulated, trained_bundle

    from hibridge.explain.surrogates import fit_bundle_surrogates
    from hibridge.models.bundle import load_bundle

    src = trained_bundle(root).directory
    dst = Path(root) / "with-surrogates"
    if not dst.exists():
        shutil.copytree(src, dst)
        b = load_bundle(dst)
        fit_bundle_surrogates(b, simulated(), max_depth=3).save(dst, plots=False)
    return dst


class Served:
    """``hibridge serve`` in a subprocess (``python -m hibridge.cli``), killed on exit."""

    def __init__(self, bundle: Path | str, *args: str, port: int | None = None,
                 env: dict[str, str] | None = None, token: str | None = None):
        self.port = port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.token = token
        path = f"{ROOT / 'src'}:{os.environ.get('PYTHONPATH', '')}"
        full_env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1",
                    "MKL_NUM_THREADS": "1", **(env or {})}
        self.cmd = [sys.executable, "-m", "hibridge.cli", "serve", str(bundle), "--port",
                    str(self.port), *args]
        self.proc = subprocess.Popen(self.cmd, env=full_env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self._wait()

    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def _wait(self, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                out, err = self.proc.communicate()
                raise RuntimeError(f"hibridge serve exited {self.proc.returncode}: {err}")
            try:
                if httpx.get(self.base + "/health", headers=self.headers(),
                             timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.kill()
        raise RuntimeError("hibridge serve did not come up")

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers=self.headers(), timeout=30, **kw)

    def kill(self) -> None:
        """SIGKILL (no shutdown hook runs); keeps what it printed in ``output``."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        if not hasattr(self, "output"):
            out, err = self.proc.communicate(timeout=30)
            self.output = (out or "") + (err or "")

    def __enter__(self) -> Served:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.kill()
