"""Load on ``hibridge serve`` over loopback: N concurrent sessions x M turns, per database.

    .venv/bin/python benchmarks/service.py [--sessions 50] [--turns 20] [--single 200]
        [--bundle DIR] [--postgres URL | --no-postgres] [--think 0]

For each database (SQLite WAL file; PostgreSQL: ``--postgres URL``, else
``HIBRIDGE_TEST_POSTGRES_URL``, else a throwaway cluster as the tests start one) it runs a real
``hibridge serve`` process and measures, in the same run:

1. one client alone: ``--single`` sequential ``POST /sessions/{id}/utterances``, p50/p99;
2. ``--sessions`` clients at once, each creating its session and sending ``--turns`` turns
   one after another, then reading its transcript back. With ``--think T`` each conversation
   starts at a random moment in [0, T] s and pauses U(0.5 T, 1.5 T) s between turns (people
   talking); without it the clients send back to back (a closed loop: the worst case).

Prints errors, requests/s, p50/p99, whether every turn is in every transcript, and the load
p99 as a multiple of the single-client p99 (the goal: under 10x). Without ``--bundle`` it
trains a small deterministic bundle (latency depends on the network's size, not training).
Exit status 1 when a run had errors or incomplete transcripts.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import _common
import numpy as np

ROOT = _common.ROOT


def _bundle(directory: Path | None, tmp: Path, progress: _common.Progress) -> Path:
    if directory:
        if not (directory / "bundle.json").is_file():
            _common.fail(f"{directory}: not a bundle (no bundle.json)")
        return directory
    from hibridge.data.simulate import simulate
    from hibridge.models.bundle import train_bundle

    progress.note("training a small bundle (20 mall conversations, 3 epochs)")
    ds, _ = simulate("mall", 20, 0)
    b = train_bundle(ds, "addressee-first", "deterministic",
                     {"gate": {"max_epochs": 3}, "behaviour": {"max_epochs": 3}}, seed=0,
                     progress=progress)
    b.save(tmp / "bundle")
    return tmp / "bundle"


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


class _Client:
    """A minimal HTTP/1.1 keep-alive JSON client on one asyncio stream (one connection per
    simulated conversation). The load must come from a client cheaper than the server:
    with 50 concurrent requests, httpx's AsyncClient itself queued requests for seconds
    (measured: server-side p99 129 ms while httpx saw p99 4.0 s)."""

    def __init__(self, base: str):
        host, port = base.split("//", 1)[1].split(":")
        self.host, self.port = host, int(port)
        self._rw: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None

    async def request(self, method: str, path: str, body: Any = None) -> tuple[int, Any]:
        if self._rw is None:
            self._rw = await asyncio.open_connection(self.host, self.port)
        reader, writer = self._rw
        data = b"" if body is None else json.dumps(body).encode()
        writer.write(f"{method} {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n"
                     f"Content-Type: application/json\r\nContent-Length: {len(data)}\r\n"
                     f"\r\n".encode() + data)
        status = int((await reader.readline()).split()[1])
        length = 0
        while (line := await reader.readline()) not in (b"\r\n", b""):
            name, _, value = line.decode("latin-1").partition(":")
            if name.strip().lower() == "content-length":
                length = int(value)
        raw = await reader.readexactly(length)
        return status, json.loads(raw) if raw else None

    async def close(self) -> None:
        if self._rw is not None:
            self._rw[1].close()
            self._rw = None


async def _single(base: str, n: int) -> list[float]:
    c = _Client(base)
    _, made = await c.request("POST", "/sessions", {"participants": ["left", "right"]})
    sid = made["id"]
    times = []
    for k in range(n + 10):
        t0 = time.perf_counter()
        status, _ = await c.request("POST", f"/sessions/{sid}/utterances", {
            "speaker": ("left", "right")[k % 2], "text": f"hello {k}", "start": 5.0 * k,
            "end": 5.0 * k + 1})
        if status != 200:
            raise RuntimeError(f"single client: HTTP {status}")
        if k >= 10:  # warm-up
            times.append((time.perf_counter() - t0) * 1000)
    await c.close()
    return times


async def _load(base: str, sessions: int, turns: int, think: float) -> dict[str, Any]:
    latencies: list[float] = []
    errors: list[str] = []
    complete = 0
    rng = np.random.default_rng(0)
    offsets = rng.uniform(0, think, sessions) if think else np.zeros(sessions)
    pauses = rng.uniform(0.5 * think, 1.5 * think, (sessions, turns))

    async def one(i: int) -> None:
        nonlocal complete
        c = _Client(base)
        try:
            if think:  # conversations do not start in lockstep
                await asyncio.sleep(float(offsets[i]))
            status, made = await c.request("POST", "/sessions",
                                           {"participants": ["left", "right"]})
            if status != 201:
                raise RuntimeError(f"POST /sessions: HTTP {status} {made}")
            sid = made["id"]
            for k in range(turns):
                t0 = time.perf_counter()
                status, got = await c.request("POST", f"/sessions/{sid}/utterances", {
                    "speaker": ("left", "right")[k % 2], "text": f"s{i} turn {k}",
                    "start": 5.0 * k, "end": 5.0 * k + 1})
                latencies.append((time.perf_counter() - t0) * 1000)
                if status != 200:
                    errors.append(f"{status} {str(got)[:80]}")
                if think:
                    await asyncio.sleep(float(pauses[i, k]))
            _, got = await c.request("GET", f"/sessions/{sid}")
            said = [t["text"] for t in got["turns"] if t["speaker"] != got["robot"]]
            if said == [f"s{i} turn {k}" for k in range(turns)]:
                complete += 1
            else:
                errors.append(f"session {sid}: {len(said)} of {turns} turns stored")
        except (OSError, RuntimeError, ValueError, asyncio.IncompleteReadError) as e:
            errors.append(f"{type(e).__name__}: {e}")
        finally:
            await c.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(one(i) for i in range(sessions)))
    wall = time.perf_counter() - t0
    n_requests = sessions * (turns + 2)
    return {"latencies": latencies, "errors": errors, "complete": complete, "wall": wall,
            "rps": n_requests / wall}


def _serve(name: str, bundle: Path, db: str) -> Any:
    sys.path.insert(0, str(ROOT / "tests"))
    from _helpers_service import Served

    try:
        return Served(bundle, "--db", db, "--max-sessions", "1000",
                      "--max-sessions-per-client", "500")
    except RuntimeError as e:  # serve exited (e.g. a database it cannot reach) or hung
        said = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        why = next((ln for ln in reversed(said) if "error" in ln.lower()), said[-1] if said
                   else "")
        _common.fail(f"hibridge serve on {name} did not start: {why}")


def run(name: str, bundle: Path, db: str, args: argparse.Namespace,
        progress: _common.Progress) -> dict[str, Any]:
    with _serve(name, bundle, db) as s:
        with progress.step(f"{name}: one client, {args.single} utterances"):
            single = asyncio.run(_single(s.base, args.single))
        with progress.step(f"{name}: {args.sessions} sessions x {args.turns} turns"):
            load = asyncio.run(_load(s.base, args.sessions, args.turns, args.think))
    lat = load["latencies"]
    res = {"db": name, "single_p50": _pct(single, 50), "single_p99": _pct(single, 99),
           "p50": _pct(lat, 50), "p99": _pct(lat, 99), "rps": load["rps"],
           "errors": len(load["errors"]), "complete": load["complete"]}
    print(f"{name:<10} single client: p50 {res['single_p50']:.1f} ms, p99 "
          f"{res['single_p99']:.1f} ms | {args.sessions} sessions x {args.turns} turns: "
          f"{res['errors']} errors, {res['complete']}/{args.sessions} transcripts complete, "
          f"{res['rps']:.0f} requests/s, p50 {res['p50']:.1f} ms, p99 {res['p99']:.1f} ms "
          f"({res['p99'] / res['single_p99']:.1f}x the single-client p99)", flush=True)
    for e in load["errors"][:5]:
        print(f"    {e}")
    return res


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--sessions", type=_common.int_at_least(1), default=50, metavar="N",
                    help="concurrent clients, one session each (default: %(default)s)")
    ap.add_argument("--turns", type=_common.int_at_least(1), default=20, metavar="M",
                    help="turns each client sends (default: %(default)s)")
    ap.add_argument("--single", type=_common.int_at_least(1), default=200, metavar="N",
                    help="sequential utterances of the single client, after 10 of warm-up "
                         "(default: %(default)s)")
    ap.add_argument("--think", type=_common.float_at_least(0.0), default=0.0, metavar="T",
                    help="seconds a conversation pauses between turns, on average (U(0.5 T, "
                         "1.5 T)); 0 = back to back (default: %(default)s)")
    ap.add_argument("--bundle", type=_common.existing_dir, default=None, metavar="DIR",
                    help="bundle to serve (default: train a small deterministic one)")
    db = ap.add_mutually_exclusive_group()
    db.add_argument("--postgres", default=None, metavar="URL",
                    help="PostgreSQL database to also measure (default: "
                         "HIBRIDGE_TEST_POSTGRES_URL, else a throwaway cluster)")
    db.add_argument("--no-postgres", action="store_true", help="SQLite only")
    args = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = _bundle(args.bundle, Path(tmp), progress)
        print(f"hibridge serve over loopback, bundle {bundle.name}; {os.cpu_count()} CPUs, "
              f"load average {os.getloadavg()[0]:.2f} (other jobs share them)", flush=True)
        results = [run("sqlite", bundle, str(Path(tmp) / "bench.sqlite"), args, progress)]
        if not args.no_postgres:
            url, cluster = args.postgres or os.environ.get("HIBRIDGE_TEST_POSTGRES_URL"), None
            if not url:
                sys.path.insert(0, str(ROOT / "tests"))
                from _postgres import start

                cluster = start()
                if isinstance(cluster, str):
                    print(f"postgresql skipped: {cluster}")
                    cluster = None
                else:
                    url = cluster.database()
            if url:
                try:
                    results.append(run("postgresql", bundle, url, args, progress))
                finally:
                    if cluster is not None:
                        cluster.stop()
    bad = [r["db"] for r in results if r["errors"] or r["complete"] != args.sessions]
    if bad:
        _common.fail(f"{', '.join(bad)}: errors or incomplete transcripts (see above)")


if __name__ == "__main__":
    _common.run(main)
