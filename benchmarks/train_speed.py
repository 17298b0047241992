"""Training time of one behaviour model (default: the addressee-first Bayesian model) on all of
SPRING, idle and busy.

    .venv/bin/python benchmarks/train_speed.py [--model addressee-first-bayesian] [--busy 2]

Fits the model (its default preset, ``ours``; one torch/BLAS thread, as every hibridge fit) on
all of SPRING's behaviour points twice: on the machine as it is, then while ``--busy``
processes spin on the CPU (a busy machine). Prints the data and settings used, the wall and CPU
seconds of both and the slow-down. Goals (issue 9, for the addressee-first Bayesian model):
under 20 s idle on one core, and a busy machine slows it by less than 3x. Run it on an
otherwise idle machine: "idle" means whatever else is running.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Any

import _common

from hibridge.estimators import PROPOSED


def _spin(stop: mp.Event) -> None:  # type: ignore[valid-type]
    x = 0
    while not stop.is_set():  # type: ignore[attr-defined]
        for i in range(100_000):
            x ^= i


def _fit(model: str, X: Any, y: Any) -> tuple[float, float, Any]:
    from hibridge.estimators import make_estimator

    est = make_estimator(model)
    t0, c0 = time.perf_counter(), time.process_time()
    est.fit(X, y)
    return time.perf_counter() - t0, time.process_time() - c0, est


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--model", default="addressee-first-bayesian", choices=PROPOSED,
                    help="behaviour model to time (default: %(default)s)")
    ap.add_argument("--busy", type=_common.int_at_least(0), default=os.cpu_count() or 2,
                    metavar="N",
                    help="processes spinning on the CPU during the busy run (default: the "
                         "number of cores, %(default)s)")
    a = ap.parse_args()
    _common.require_real(["spring"])
    _common.limit_threads()
    progress = _common.Progress()
    from hibridge.estimators import behaviour_frame

    X, y, groups = behaviour_frame(_common.spring_dataset())
    with progress.step("fitting (idle)"):
        idle_wall, idle_cpu, est = _fit(a.model, X, y)
    stop = mp.Event()
    spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(a.busy)]
    for p in spinners:
        p.start()
    try:
        with progress.step(f"fitting (busy, {a.busy} spinning processes)"):
            busy_wall, busy_cpu, _ = _fit(a.model, X, y)
    finally:
        stop.set()
        for p in spinners:
            p.join()
    params = est.resolved_params()
    print(f"{a.model} on SPRING ({len(X)} behaviour points of {len(set(groups))} dialogues, "
          f"preset {est.preset}: {params['n_members']} members, max_epochs "
          f"{params['max_epochs']}{', early stopping' if params.get('stop_early') else ''}; "
          f"{est.n_threads_} thread), {os.cpu_count()} cores")
    goals = a.model == "addressee-first-bayesian"  # issue 9's goals are this model's
    print(f"  idle: {idle_wall:6.1f} s wall, {idle_cpu:6.1f} s CPU"
          + ("  (goal < 20 s)" if goals else ""))
    print(f"  busy ({a.busy} spinning processes): {busy_wall:6.1f} s wall, {busy_cpu:6.1f} s CPU")
    print(f"  slow-down busy / idle: {busy_wall / idle_wall:.2f}x"
          + ("  (goal < 3x)" if goals else ""))


if __name__ == "__main__":
    _common.run(main)
