"""Training time of the default addressee-first Bayesian model on SPRING, idle and busy.

    .venv/bin/python benchmarks/train_speed.py [--model addressee-first-bayesian] [--busy 2]

Fits the model (preset ``ours``, one torch/BLAS thread, as every hibridge fit) on all of SPRING's
288 behaviour points twice: on the machine as it is, then while ``--busy`` processes spin on
the CPU (a busy machine). Prints wall and CPU seconds of both and the slow-down. Goals
(issue 9): under 20 s idle on one core, and a busy machine slows it by less than 3x. Run it on
an otherwise idle machine: "idle" means whatever else is running.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

SPRING = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "spring-hospital"


def _spin(stop: mp.Event) -> None:  # type: ignore[valid-type]
    x = 0
    while not stop.is_set():  # type: ignore[attr-defined]
        for i in range(100_000):
            x ^= i


def _fit(model: str) -> tuple[float, float]:
    from hibridge.data.importers.spring import import_spring
    from hibridge.estimators import behaviour_frame, make_estimator

    X, y, _ = behaviour_frame(import_spring(SPRING / "dialogues", SPRING / "dialogue_acts.csv"))
    t0, c0 = time.perf_counter(), time.process_time()
    make_estimator(model).fit(X, y)
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="addressee-first-bayesian")
    ap.add_argument("--busy", type=int, default=os.cpu_count() or 2,
                    help="processes spinning on the CPU during the busy run")
    a = ap.parse_args()
    if not SPRING.exists():
        raise SystemExit(f"SPRING data not found at {SPRING}")
    idle_wall, idle_cpu = _fit(a.model)
    stop = mp.Event()
    spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(a.busy)]
    for p in spinners:
        p.start()
    try:
        busy_wall, busy_cpu = _fit(a.model)
    finally:
        stop.set()
        for p in spinners:
            p.join()
    print(f"{a.model} on SPRING (288 behaviour points, preset ours, 1 thread), "
          f"{os.cpu_count()} cores")
    print(f"  idle: {idle_wall:6.1f} s wall, {idle_cpu:6.1f} s CPU  (goal < 20 s)")
    print(f"  busy ({a.busy} spinning processes): {busy_wall:6.1f} s wall, {busy_cpu:6.1f} s CPU")
    print(f"  slow-down busy / idle: {busy_wall / idle_wall:.2f}x  (goal < 3x)")


if __name__ == "__main__":
    main()
