"""Runtime latency: per-decision ``Session.observe + decide`` (p50/p99) for a deterministic and a
Bayesian bundle on one core, HTTP round trips on loopback (``POST /sessions/{id}/utterances``
through a real uvicorn server), and what ``hibridge shell --record`` adds to a turn (its whole
atomic rewrite of the table and decisions, ``export_session``) once the session is 10, 300 and
1000 turns long.

    .venv/bin/python benchmarks/runtime.py [--decisions 400] [--requests 200]
        [--bundle-det DIR] [--bundle-bayes DIR]

Without bundle directories it trains an addressee-first deterministic and an addressee-first
Bayesian bundle on 20 simulated mall conversations with the default preset ``ours`` (the
behaviour model a 5-member ensemble, as ``hibridge train`` makes it) but only 3 epochs: latency
depends on the network's size, not on how long it was trained. Everything runs on one torch /
BLAS thread.
"""

from __future__ import annotations

import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import _common
import numpy as np


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def _bundle(directory: Path | None, inference: str, tmp: Path, progress: _common.Progress
            ) -> Any:
    from hibridge.models.bundle import load_bundle, train_bundle
    from hibridge.simulation import simulate

    if directory:
        return load_bundle(directory)
    progress.note(f"training a small addressee-first {inference} bundle")
    ds, _ = simulate("mall", 20, 0)
    params = {"gate": {"max_epochs": 3}, "behaviour": {"max_epochs": 3}}
    b = train_bundle(ds, "addressee-first", inference, params, seed=0, progress=progress)
    b.save(tmp / inference)
    return load_bundle(tmp / inference)


def decision_latency(bundle: Any, n: int) -> dict[str, float]:
    """ms per observe(turn) + decide() over replayed simulated conversations."""
    from hibridge.runtime.session import Session
    from hibridge.simulation import simulate

    ds, _ = simulate("mall", 40, 1)
    times: list[float] = []
    decide_ms: list[float] = []
    # warm-up (first calls allocate)
    warm = Session(bundle, ds.conversations[0].humans)
    for t in ds.conversations[0].turns[:5]:
        warm.observe(t)
        warm.decide()
    for conv in ds.conversations:
        s = Session(bundle, conv.humans, robot=conv.robot, explain=False)
        for t in conv.turns:
            t0 = time.perf_counter()
            s.observe(t)
            d = s.decide()
            times.append((time.perf_counter() - t0) * 1000.0)
            decide_ms.append(d.latency_ms)
            if len(times) >= n:
                break
        if len(times) >= n:
            break
    return {"n": len(times), "p50": _pct(times, 50), "p99": _pct(times, 99),
            "mean": statistics.fmean(times), "decide_p50": _pct(decide_ms, 50)}


def http_latency(bundle: Any, n: int) -> dict[str, float]:
    """ms per HTTP round trip of one utterance on 127.0.0.1 (bounded to ``n`` requests)."""
    import httpx
    import uvicorn

    from hibridge.runtime.server import create_app, ws_protocol

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    server = uvicorn.Server(uvicorn.Config(create_app(bundle, scenario="mall"), host="127.0.0.1",
                                           port=port, log_level="error", ws=ws_protocol()))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    lines = [("left", "Hello robot!"), ("right", "Where is the pharmacy?"),
             ("left", "Okay."), ("right", "And how do I get there?"), ("left", "Thanks!")]
    times: list[float] = []
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as c:
            assert c.get("/health").status_code == 200
            sid = ""
            for i in range(n):
                if i % 50 == 0:  # fresh sessions keep conversations realistic in length
                    sid = c.post("/sessions", json={"participants": ["left", "right"]}).json()[
                        "id"]
                speaker, text = lines[i % len(lines)]
                t0 = time.perf_counter()
                r = c.post(f"/sessions/{sid}/utterances", json={"speaker": speaker,
                                                                "text": text})
                times.append((time.perf_counter() - t0) * 1000.0)
                r.raise_for_status()
    finally:
        server.should_exit = True
        th.join(timeout=10)
    return {"n": len(times), "p50": _pct(times, 50), "p99": _pct(times, 99),
            "mean": statistics.fmean(times)}


def record_latency(bundle: Any, lengths: tuple[int, ...] = (10, 300, 1000), n: int = 15
                   ) -> list[dict[str, float]]:
    """ms that keeping the ``--record`` pair up to date adds to each of the ``n`` turns after
    the session reached each of ``lengths`` turns (typed lines as the shell hands them on; the
    shell's call, ``export_session(manager, FILE, checked=True)``)."""
    from hibridge.runtime.export import export_session
    from hibridge.runtime.generation import TemplateGenerator
    from hibridge.runtime.manager import DialogueManager
    from hibridge.runtime.robots import RecordingRobot
    from hibridge.runtime.session import Session

    lines = ["Where is the pharmacy?", "Thanks, and the toilets?", "Okay.", "I see, great."]
    out: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        m = DialogueManager(Session(bundle, ["left", "right"], explain=False),
                            robot=RecordingRobot(), generator=TemplateGenerator("mall"),
                            scenario="mall")
        record = Path(tmp) / "record.csv"
        t, i, times = 0.0, 0, []
        todo = sorted(lengths)
        while todo:
            o = m.handle_utterance("left" if i % 2 == 0 else "right", lines[i % 4], t, t + 1.0)
            t, i = (o.robot.turn.end if o.robot else t + 1.0) + 2.5, i + 1
            if m.session.n_turns >= todo[0]:  # each export is a whole rewrite: only timed ones
                t0 = time.perf_counter()
                export_session(m, record, checked=True)
                times.append((time.perf_counter() - t0) * 1000.0)
                if len(times) == n:
                    out.append({"turns": todo.pop(0), "n": n, "p50": _pct(times, 50),
                                "p99": _pct(times, 99), "mean": statistics.fmean(times)})
                    times = []
    return out


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--decisions", type=_common.int_at_least(1), default=400, metavar="N",
                    help="observe + decide calls timed per bundle (default: %(default)s)")
    ap.add_argument("--requests", type=_common.int_at_least(1), default=200, metavar="N",
                    help="HTTP utterance round trips timed (default: %(default)s)")
    ap.add_argument("--bundle-det", type=_common.existing_dir, default=None, metavar="DIR",
                    help="a deterministic bundle to time (default: train a small one)")
    ap.add_argument("--bundle-bayes", type=_common.existing_dir, default=None, metavar="DIR",
                    help="a Bayesian bundle to time (default: train a small one)")
    args = ap.parse_args()
    _common.limit_threads()  # one core, torch included
    progress = _common.Progress()
    with tempfile.TemporaryDirectory() as tmp:
        det = _bundle(args.bundle_det, "deterministic", Path(tmp), progress)
        bayes = _bundle(args.bundle_bayes, "bayesian", Path(tmp), progress)
        print("one core (one torch thread); milliseconds")
        print(f"{'what':<46} {'n':>5} {'p50':>8} {'p99':>8} {'mean':>8}")
        for b in (det, bayes):
            with progress.step(f"timing {b.config['model_name']}"):
                r = decision_latency(b, args.decisions)
            s = (getattr(b.model, "params_", None) or {}).get("predictive_samples")
            label = f"observe+decide {b.config['model_name']}" + (f" (S={s})" if s else "")
            print(f"{label:<46} {r['n']:>5} {r['p50']:>8.2f} {r['p99']:>8.2f} "
                  f"{r['mean']:>8.2f}")
        with progress.step("timing HTTP round trips"):
            r = http_latency(det, args.requests)
        print(f"{'HTTP POST utterance (deterministic, loopback)':<46} {r['n']:>5} "
              f"{r['p50']:>8.2f} {r['p99']:>8.2f} {r['mean']:>8.2f}")
        with progress.step("timing shell --record"):
            rows = record_latency(det)
        for r in rows:
            label = f"shell --record turn after {r['turns']:.0f} turns"
            print(f"{label:<46} {r['n']:>5.0f} {r['p50']:>8.2f} {r['p99']:>8.2f} "
                  f"{r['mean']:>8.2f}")


if __name__ == "__main__":
    _common.run(main)
