"""Model benchmark: training wall time of the gate and the six models, and the latency of one
live decision with the Bayesian hierarchical model (S = 100) against the straightforward Pyro
``Predictive`` way.

    .venv/bin/python benchmarks/models.py [--max-epochs N] [--decisions 5000]
        [--sim-points 20000] [--structure addressee-first] [--skip-sim-training] [--threads 1]

All figures use the paper's epoch budget (``hibridge.models``' defaults: early stopping), or
e.g. ``--max-epochs 30 --decisions 2000`` for a quicker run (the table also shows seconds per
epoch, so full-budget times can be extrapolated).

Training data: SPRING hospital dialogues (``../shared/datasets/spring-hospital``, all 25) and a
simulated ``mall`` set of about 20,000 decision points. Timings are wall-clock on this machine.
The gate and the deterministic nets always train on one thread (``hibridge.models`` bounds
them itself); the Bayesian nets train on ``--threads`` torch threads (default 1); BLAS runs on
one thread, and the live decision on one.
"""

from __future__ import annotations

import os
import statistics
import time

import _common
import numpy as np
import torch

from hibridge.features import ConversationState, Standardizer, decision_points
from hibridge.models import SpeakGate, make_model
from hibridge.models.params import INFERENCES
from hibridge.simulation import simulate
from hibridge.taxonomy import STRUCTURES

SPRING = _common.SPRING


def load_sets(sim_points: int, progress: _common.Progress) -> dict[str, object]:
    sets: dict[str, object] = {}
    if SPRING.is_dir():
        sets["spring"] = _common.spring_dataset()
    else:
        progress.say(f"(SPRING data not found at {SPRING}: skipped)")
    n_conv, ds = min(50, sim_points), None
    while True:  # grow the simulation until it has ~sim_points decision points
        ds, _ = simulate("mall", n_conv, seed=0, progress=progress)
        n = len(decision_points(ds))
        if n >= sim_points:
            break
        n_conv = int(n_conv * sim_points / max(n, 1)) + 1
    sets[f"sim-mall ({n} pts)"] = ds
    return sets


def train_all(name: str, ds, max_epochs: int | None, progress: _common.Progress
              ) -> tuple[list[tuple], dict]:
    dp = decision_points(ds)
    st = Standardizer().fit(dp.X)
    X = st.transform(dp.X)
    mask = dp.behaviour_mask
    Xb, yb = X[mask], dp.behaviour[mask]
    cap = {} if max_epochs is None else {"max_epochs": max_epochs}
    rows = []
    trained: dict = {"standardizer": st}
    t = time.perf_counter()
    gate = SpeakGate(cap, seed=0).fit(X, dp.speak, progress=progress)
    rows.append((name, "speak gate", len(X), time.perf_counter() - t,
                 gate.history_.epochs_run))
    trained["gate"] = gate
    for inference in INFERENCES:
        for structure in STRUCTURES:
            model = make_model(structure, inference, cap, seed=0)
            t = time.perf_counter()
            model.fit(Xb, yb, progress=progress)
            rows.append((name, f"{structure}-{inference}", len(Xb), time.perf_counter() - t,
                         model.history_.epochs_run))
            trained[f"{structure}-{inference}"] = model
            progress.note(f"trained {name} {structure}-{inference} in {rows[-1][3]:.1f} s")
    return rows, trained


def live_latency(trained: dict, ds, n_decisions: int, structure: str) -> dict[str, float]:
    """p50/p99 of state update -> features -> standardise -> gate -> Bayesian behaviour
    (S=100) -> top-3 + uncertainty, one core; and the Pyro Predictive way for the same rows."""
    torch.set_num_threads(1)
    gate: SpeakGate = trained["gate"]
    st: Standardizer = trained["standardizer"]
    model = trained[f"{structure}-bayesian"]
    turns = [(c, t) for c in ds.conversations for t in c.turns]
    lat: list[float] = []
    state = None
    conv = None
    x_raw = np.zeros((1, 158))
    for i in range(n_decisions):
        c, turn = turns[i % len(turns)]
        if c is not conv:
            conv, state = c, ConversationState(c.robot)
        t0 = time.perf_counter()
        state.update(turn)
        state.features_into(x_raw[0])
        x = st.transform(x_raw)
        p_speak = gate.predict_proba(x)[0]
        pr = model.predict(x, n_samples=100, seed=i)   # fresh weight draws per decision
        order = np.argsort(-pr.proba[0])[:3]
        _ = (p_speak >= gate.threshold, [(model.classes[j], pr.proba[0, j]) for j in order],
             pr.entropy[0], pr.mutual_information[0])
        lat.append(time.perf_counter() - t0)
    # the straightforward Pyro way: Predictive over 100 guide samples, for one row
    from pyro.infer import Predictive

    pyro_lat: list[float] = []
    xs = st.transform(x_raw)
    xt = torch.as_tensor(xs)
    for _ in range(max(5, n_decisions // 100)):
        t0 = time.perf_counter()
        with torch.no_grad():
            out = Predictive(model.model, guide=model.guide, num_samples=100,
                             return_sites=["path_proba"])(xt, None, torch.arange(1), 1, False)
            p = out["path_proba"].mean(0)
            _ = torch.topk(p[0], 3)
        pyro_lat.append(time.perf_counter() - t0)
    ours_model: list[float] = []
    for i in range(max(50, n_decisions // 10)):
        t0 = time.perf_counter()
        model.predict(xs, n_samples=100, seed=i)
        ours_model.append(time.perf_counter() - t0)
    ms = 1000.0
    lat.sort()
    return {
        "p50_ms": statistics.median(lat) * ms,
        "p99_ms": lat[min(len(lat) - 1, int(0.99 * len(lat)))] * ms,
        "behaviour_only_p50_ms": statistics.median(ours_model) * ms,
        "pyro_predictive_p50_ms": statistics.median(pyro_lat) * ms,
        "ratio": statistics.median(pyro_lat) / statistics.median(ours_model),
    }


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--max-epochs", type=_common.int_at_least(1), default=None, metavar="N",
                    help="cap every model's epochs (default: the paper's 1000 + early stopping)")
    ap.add_argument("--sim-points", type=_common.int_at_least(1), default=20_000, metavar="N",
                    help="decision points of the simulated set, about (default: %(default)s)")
    ap.add_argument("--decisions", type=_common.int_at_least(1), default=5_000, metavar="N",
                    help="live decisions to time (default: %(default)s)")
    ap.add_argument("--structure", default="addressee-first", choices=STRUCTURES[1:],
                    help="hierarchical Bayesian model used for the live decision (default: "
                         "%(default)s)")
    ap.add_argument("--skip-sim-training", action="store_true",
                    help="train only on SPRING (the live benchmark uses the SPRING models)")
    ap.add_argument("--threads", type=_common.int_at_least(1), default=1, metavar="N",
                    help="torch threads for the Bayesian nets' training (the gate and the "
                         "deterministic nets always train on one; small nets: 1 is fastest; "
                         "default: %(default)s)")
    args = ap.parse_args()
    _common.limit_threads()
    torch.set_num_threads(args.threads)
    progress = _common.Progress()
    print(f"torch {torch.__version__}; training threads: Bayesian nets {torch.get_num_threads()}, "
          f"gate and deterministic nets 1; load average {os.getloadavg()[0]:.1f}, "
          f"max_epochs={args.max_epochs or 'paper'}")
    sets = load_sets(args.sim_points, progress)
    rows: list[tuple] = []
    trained_first = None
    first_ds = None
    for name, ds in sets.items():
        if args.skip_sim_training and name != "spring" and trained_first is not None:
            continue
        r, trained = train_all(name, ds, args.max_epochs, progress)
        rows += r
        if trained_first is None:
            trained_first, first_ds = trained, ds
    print()
    print(f"{'data':24s} {'model':30s} {'rows':>7s} {'epochs':>7s} {'wall s':>9s} "
          f"{'s/epoch':>8s}")
    for name, model, n, secs, epochs in rows:
        print(f"{name:24s} {model:30s} {n:7d} {epochs:7d} {secs:9.1f} "
              f"{secs / max(epochs, 1):8.2f}")
    assert trained_first is not None
    with progress.step("timing live decisions"):
        res = live_latency(trained_first, first_ds, args.decisions, args.structure)
    print()
    print(f"live decision, {args.structure}-bayesian S=100, one thread "
          f"({args.decisions} decisions):")
    print(f"  full pipeline (state -> features -> standardise -> gate -> behaviour -> top-3 + "
          f"uncertainty): p50 {res['p50_ms']:.3f} ms, p99 {res['p99_ms']:.3f} ms "
          f"(goal p50 <= 2 ms, p99 <= 10 ms)")
    print(f"  behaviour prediction alone: p50 {res['behaviour_only_p50_ms']:.3f} ms; "
          f"pyro.infer.Predictive(num_samples=100): p50 {res['pyro_predictive_p50_ms']:.1f} ms"
          f" -> {res['ratio']:.0f}x faster")


if __name__ == "__main__":
    _common.run(main)
