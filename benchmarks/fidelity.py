"""Surrogate fidelity of the six default bundles, on SPRING and the 60-conversation simulator
(and AMI with ``--ami``): the numbers issue 12's done-when asks for.

Run: .venv/bin/python benchmarks/fidelity.py [--ami] [--ceiling] [--fresh 600] [--faithful 200]
     [--seed S] [--train-seeds 0 1 2] [--single-split] [--work /tmp/hibridge-fidelity]
     [--json FILE]

For each dataset it imports / simulates the data (cached under ``--work``), trains the six
default bundles with the CLI exactly as a user would (``hibridge train DATA --structure S
[--bayesian]``, default preset; cached and retrained when any model / estimator / feature
source file changes), fits the surrogates with the same function ``hibridge surrogates`` calls
(defaults unless overridden with ``--synthetic`` / ``--max-depth``) and prints one row per
bundle: joint fidelity, worst head (name and fidelity), mean head fidelity, gate fidelity, the
chosen depths and the fit seconds. ``--train-seeds``: each bundle trained at every seed given,
one row each, and a closing summary of how many of the seeds meet every bar (whether a bundle
passes depends on the draw of its network as well as on the surrogates). Fidelity is always
measured on the held-out REAL decision points only, by cross-fitting as ``hibridge surrogates``
does (every real point judged once by trees fitted without it; the worst head's per-fold range
is printed beside it; ``--single-split``: one held-out quarter) (``hibridge surrogates
--json``: ``joint_fidelity``, per-tree ``fidelity``). Diagnostics: ``--ceiling`` (depth-6 trees
fitted on the held-out points themselves: an upper bound), ``--fresh N`` (mall: trees fitted on
N new simulated conversations: what unlimited on-manifold data buys), ``--faithful N`` (the
faithfulness suite's check on N sampled decisions per bundle). ``--json FILE`` also writes
every report.
Experiments (docs/decisions.md, "Fidelity, round 3"): ``--participation 0`` (trees on the 158
raw features only), ``--target``, ``--validation``/``--tolerance`` (the depth rule), ``--markov``,
``--resample``, ``--sigma``, ``--continuations N TURNS`` (the synthetic points), ``--n-inputs``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _common
import numpy as np

from hibridge.evaluation.protocol import code_fingerprint
from hibridge.simulation import SCENARIOS

ROOT = _common.ROOT
SHARED = _common.SHARED
MODELS = [("flat", False, "Flat NN"), ("addressee-first", False, "Hier. NN (ADDR→DACT)"),
          ("dialogue-act-first", False, "Hier. NN (DACT→ADDR)"), ("flat", True, "Flat BNN"),
          ("addressee-first", True, "Hier. BNN (ADDR→DACT)"),
          ("dialogue-act-first", True, "Hier. BNN (DACT→ADDR)")]
#: Targets of issue 12 (depth <= 6).
HEAD_TARGET, JOINT_TARGET = 0.90, 0.85
#: Progress lines on stderr.
_PROGRESS = _common.Progress()


def _data_name(text: str) -> str:
    """spring, ami, a scenario, or <scenario>@<seed>."""
    scenario, at, seed = text.partition("@")
    if text in ("spring", "ami") or (scenario in SCENARIOS and (not at or seed.isdigit())):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown dataset {text!r}; choose spring, ami, a scenario ({', '.join(SCENARIOS)}) or "
        "<scenario>@<seed>")


def _hibridge() -> list[str]:
    """The ``hibridge`` console script of this interpreter's environment."""
    return [str(Path(sys.executable).with_name("hibridge"))]


def _run(args: list[str]) -> None:
    with _PROGRESS.step(f"hibridge {args[0]}"):  # one thread: _common set it for children
        r = subprocess.run(_hibridge() + args, capture_output=True, text=True)
    if r.returncode != 0:
        said = [ln.strip() for ln in (r.stderr or r.stdout).splitlines() if ln.strip()]
        why = next((ln for ln in reversed(said) if "error" in ln.lower()),
                   said[-1] if said else f"exit status {r.returncode}")
        _common.fail(f"hibridge {' '.join(args)} failed: {why}")


def dataset(name: str, work: Path) -> Path:
    """The canonical table of ``name``, made once: spring, ami, or a simulated scenario (mall,
    clinic, moderator, tutor) of 60 conversations, seed 0 or ``<scenario>@<seed>``."""
    work.mkdir(parents=True, exist_ok=True)
    out = work / f"{name}.csv"
    if out.is_file():
        return out
    if name == "spring":
        base = SHARED / "spring-hospital"
        _run(["import", "spring", str(base / "dialogues"), "--acts",
              str(base / "dialogue_acts.csv"), "--out", str(out)])
    elif name.split("@")[0] in SCENARIOS:
        scenario, _, seed = name.partition("@")
        _run(["simulate", "--scenario", scenario, "--conversations", "60", "--seed",
              seed or "0", "--out", str(out)])
    elif name == "ami":
        _run(["import", "ami", str(SHARED / "ami"), "--robot-role", "PM", "--out", str(out)])
    else:
        _common.fail(f"unknown dataset {name!r}")
    return out


def bundle(data: Path, structure: str, bayesian: bool, work: Path, code: str,
           seed: int = 0) -> Path:
    """The default bundle of (structure, inference) trained on ``data`` with ``hibridge train
    --seed seed``, cached per code sha."""
    inf = "bayesian" if bayesian else "deterministic"
    out = work / f"bundles-{code}" / data.stem / (f"{structure}-{inf}" if seed == 0
                                                   else f"{structure}-{inf}-seed{seed}")
    if (out / "bundle.json").is_file():
        return out
    args = ["train", str(data), "--structure", structure, "--out", str(out), "--force",
            "--seed", str(seed)]
    if bayesian:
        args.append("--bayesian")
    t0 = time.perf_counter()
    _run(args)
    _PROGRESS.note(f"trained {data.stem} {structure} {inf} (seed {seed}) in "
                   f"{time.perf_counter() - t0:.0f} s")
    return out


def measure(bundle_dir: Path, data: Path, **kwargs: Any) -> dict[str, Any]:
    """The surrogate report (the manifest ``hibridge surrogates --json`` prints)."""
    from hibridge.data.io import read_dataset
    from hibridge.explain.surrogates import fit_bundle_surrogates
    from hibridge.models.bundle import load_bundle

    ceiling = kwargs.pop("ceiling", False)
    fresh = kwargs.pop("fresh", 0)
    faithful = kwargs.pop("faithful", 0)
    b = load_bundle(bundle_dir)
    ds = read_dataset(data, robot="robot")
    ss = fit_bundle_surrogates(b, ds, progress=_PROGRESS, **kwargs)
    man = ss.manifest("")
    if faithful:
        # the faithfulness suite's own check (tests/_helpers_explain.py), on this bundle
        sys.path.insert(0, str(ROOT / "tests"))
        from _helpers_explain import check_faithful, sample_points

        man["faithful"] = check_faithful(b, ds, ss, sample_points(ds, faithful, seed=0))
    if ceiling:
        man["ceiling"] = ceiling_of(b, ss)
    if fresh and data.stem == "mall":
        man["fresh"] = fresh_of(b, ss, fresh)
    return man


def fresh_of(b: Any, ss: Any, n_conversations: int, depth: int = 6) -> dict[str, float]:
    """Held-out fidelity of depth-``depth`` trees fitted on the robot decisions of
    ``n_conversations`` FRESH conversations of the same simulator (seed 1000, so none is a
    held-out one), labelled by the network: what as much on-manifold data as one likes buys."""
    from hibridge.explain import _access
    from hibridge.explain.surrogates import SurrogateSet, _fit_tree, network_heads
    from hibridge.features import decision_points
    from hibridge.simulation import simulate

    sim, _ = simulate("mall", n_conversations, seed=1000)
    dp = decision_points(list(sim))
    Xf = dp.X[np.asarray(dp.speak).astype(bool)]
    tf = network_heads(b, Xf)
    Xh = ss.holdout_points["behaviour"]
    th = network_heads(b, Xh)
    trees = {h: _fit_tree(h, Xf, t.y, None, None, depth, 0, t.labels) for h, t in tf.items()}
    out = {h: float(np.mean(trees[h].predict(Xh) == np.asarray(th[h].labels, dtype=object)[
        th[h].y])) for h in trees}
    tmp = SurrogateSet(hierarchy=ss.hierarchy, trees=trees, reports={}, max_depth=depth,
                       seed=0, holdout=ss.holdout, behaviour_rows="speak",
                       joint_fidelity=float("nan"), n_points=0)
    joint = np.argmax(_access.in_hierarchy_order(b, _access.joint_probabilities(b, Xh)), 1)
    out["joint"] = float(np.mean(tmp.follow(Xh) == joint))
    out["n_points"] = float(len(Xf))
    return out


def ceiling_of(b: Any, ss: Any, depth: int = 6) -> dict[str, float]:
    """What a depth-``depth`` tree can reach at best on the held-out points: the agreement of
    trees fitted ON those points themselves (an upper bound for any honest fit), per tree and
    joint (following those trees)."""
    from hibridge.explain import _access
    from hibridge.explain.paths import GATE
    from hibridge.explain.surrogates import SurrogateSet, _fit_tree, gate_targets, network_heads

    Xb = ss.holdout_points["behaviour"]
    heads = network_heads(b, Xb)
    trees, out = {}, {}
    for head, t in heads.items():  # the same inputs as the surrogates (raw + derived)
        trees[head] = _fit_tree(head, Xb, t.y, None, None, depth, 0, t.labels)
        out[head] = float(np.mean(trees[head].predict(Xb)
                                  == np.asarray(t.labels, dtype=object)[t.y]))
    tmp = SurrogateSet(hierarchy=ss.hierarchy, trees=trees, reports={}, max_depth=depth,
                       seed=0, holdout=ss.holdout, behaviour_rows="speak",
                       joint_fidelity=float("nan"), n_points=0)
    joint = np.argmax(_access.in_hierarchy_order(b, _access.joint_probabilities(b, Xb)), 1)
    out["joint"] = float(np.mean(tmp.follow(Xb) == joint))
    if GATE in ss.trees:
        Xg = ss.holdout_points["gate"]
        yg = gate_targets(b, Xg)
        g = _fit_tree(GATE, Xg, yg, None, None, depth, 0, ("SILENT", "SPEAK"))
        out[GATE] = float(np.mean(g.predict_index(Xg) == yg))
    return out


def _worst(d: dict[str, float]) -> float:
    return min(v for k, v in d.items() if k not in ("joint", "n_points", "GATE"))


def row(man: dict[str, Any]) -> dict[str, Any]:
    trees = {t["name"]: t for t in man["trees"]}
    heads = {n: t for n, t in trees.items() if n != "GATE"}
    worst = min(heads, key=lambda n: heads[n]["fidelity"])
    joint = man["joint_fidelity"]
    if joint is None:
        joint = heads[worst]["fidelity"]
    ok = (joint >= JOINT_TARGET and all(t["fidelity"] >= HEAD_TARGET for t in trees.values())
          and all(t["depth"] <= 6 for t in trees.values()))
    return {"joint": joint, "worst": worst, "worst_fid": heads[worst]["fidelity"],
            "mean": float(np.mean([t["fidelity"] for t in heads.values()])),
            "gate": trees["GATE"]["fidelity"] if "GATE" in trees else float("nan"),
            "depths": ",".join(str(heads[n]["depth"]) for n in heads),
            "gate_depth": trees["GATE"]["depth"] if "GATE" in trees else None,
            "fit_s": man["fit_seconds"], "met": ok,
            "n_holdout": heads[worst]["n_holdout"],
            "worst_folds": [f for f in heads[worst].get("fold_fidelity", []) if f is not None]}


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--work", type=Path, default=Path("/tmp/hibridge-fidelity"), metavar="DIR",
                    help="cache of the data tables and bundles (default: %(default)s)")
    ap.add_argument("--ami", action="store_true", help="also AMI (PM as the robot)")
    ap.add_argument("--data", nargs="*", type=_data_name, default=None, metavar="NAME",
                    help="datasets to run (spring, ami, mall, clinic, moderator, tutor, "
                         "<scenario>@<seed>; default spring mall [ami])")
    ap.add_argument("--models", nargs="*", type=int, choices=range(len(MODELS)), default=None,
                    metavar="I",
                    help="indices of the six models to run: " + ", ".join(
                        f"{i} {label}" for i, (_, _, label) in enumerate(MODELS))
                    + " (default: all)")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0], metavar="S",
                    help="train each bundle at these seeds (hibridge train --seed) and say at "
                         "how many of them it meets every bar (default: 0)")
    ap.add_argument("--synthetic", type=_common.int_at_least(1), default=None, metavar="N",
                    help="synthetic points of the distillation (hibridge surrogates "
                         "--synthetic)")
    ap.add_argument("--seed", type=int, default=None,
                    help="seed of the folds / split and the trees (default 0, as hibridge "
                         "surrogates)")
    ap.add_argument("--single-split", action="store_true",
                    help="one held-out quarter instead of cross-fitting (hibridge surrogates "
                         "--single-split)")
    ap.add_argument("--holdout", type=float, default=None,
                    help="held-out fraction: round(1 / it) cross-fitting folds, or the "
                         "quarter of --single-split (hibridge surrogates --holdout; default "
                         "0.25)")
    ap.add_argument("--max-depth", type=_common.int_at_least(1), default=None, metavar="D",
                    help="deepest tree allowed (hibridge surrogates --max-depth)")
    ap.add_argument("--target", type=float, default=None,
                    help="fidelity target that chooses each tree's depth (1.0: always the "
                         "deepest allowed)")
    ap.add_argument("--gate-synthetic", type=_common.int_at_least(1), default=None,
                    metavar="N", help="synthetic points of the gate's tree")
    ap.add_argument("--validation", choices=("real", "pooled"), default=None,
                    help="points that choose the depth (hibridge.explain.surrogates."
                         "VALIDATION_POINTS)")
    ap.add_argument("--tolerance", type=float, default=None,
                    help="hibridge.explain.surrogates.DEPTH_TOLERANCE")
    ap.add_argument("--silent-rows", action="store_true",
                    help="hibridge.explain.surrogates.SILENT_ROWS (behaviour trees also fitted "
                         "on the fitting part's silent decision points)")
    ap.add_argument("--markov", choices=("0", "1"), default=None,
                    help="hibridge.explain.distill.MARKOV (continuations follow the data's "
                         "turn sequences)")
    ap.add_argument("--resample", type=float, default=None,
                    help="hibridge.explain.distill.RESAMPLE_P")
    ap.add_argument("--sigma", type=float, default=None, help="hibridge.explain.distill.SIGMA")
    ap.add_argument("--continuations", type=int, nargs=2, default=None, metavar=("N", "TURNS"),
                    help="hibridge.explain.distill.HIER_CONTINUATIONS and "
                         "HIER_CONTINUATION_TURNS (hierarchical models)")
    ap.add_argument("--n-inputs", type=int, default=None,
                    help="experiment: the trees split only the first N of "
                         "hibridge.explain.inputs.TREE_FEATURES")
    ap.add_argument("--soft", choices=("0", "1", "auto"), default=None,
                    help="1: regression trees on the network's probabilities, 0: on decisions, "
                         "auto: per tree, the better on validation points")
    ap.add_argument("--weighting", choices=("none", "mass"), default=None,
                    help="mass: each row of a head's tree weighted by the network's "
                         "probability of reaching that head (hibridge.explain.surrogates."
                         "WEIGHTING)")
    ap.add_argument("--participation", choices=("0", "1"), default=None,
                    help="1: the trees also split the participation summaries (default), "
                         "0: the 158 raw features only")
    ap.add_argument("--workers", type=int, default=1, metavar="N",
                    help="threads fitting a bundle's folds side by side (the same trees; the "
                         "'fit s' column shrinks)")
    ap.add_argument("--root-candidates", type=int, default=None, metavar="K",
                    help="root splits each tree chooses among by inner CV on the real points "
                         "(hibridge.explain.surrogates.ROOT_CANDIDATES; 1 = greedy CART)")
    ap.add_argument("--ceiling", action="store_true",
                    help="also fit depth-6 trees on the held-out points themselves (the "
                         "best any tree of that depth can do there)")
    ap.add_argument("--fresh", type=int, default=0, metavar="N",
                    help="mall only: also fit depth-6 trees on the robot decisions of N fresh "
                         "simulated conversations (the most on-manifold data can do)")
    ap.add_argument("--faithful", type=int, default=0, metavar="N",
                    help="also run the faithfulness check of tests/test_explain_faithfulness.py "
                         "on N sampled robot decisions per bundle (raises on the first "
                         "unfaithful explanation)")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE",
                    help="write every report here")
    args = ap.parse_args()
    _common.limit_threads()
    names = args.data or (["spring", "mall"] + (["ami"] if args.ami else []))
    kwargs: dict[str, Any] = {}
    if args.synthetic is not None:
        kwargs["n_synthetic"] = args.synthetic
    if args.seed is not None:
        kwargs["seed"] = args.seed
    if args.single_split:
        kwargs["cross_fit"] = False
    if args.holdout is not None:
        kwargs["holdout"] = args.holdout
    if args.max_depth is not None:
        kwargs["max_depth"] = args.max_depth
    if args.target is not None:
        kwargs["target"] = args.target
    if args.gate_synthetic is not None:
        kwargs["n_gate_synthetic"] = args.gate_synthetic
    if args.soft is not None:
        kwargs["soft"] = "auto" if args.soft == "auto" else args.soft == "1"
    if args.weighting is not None:
        kwargs["weighting"] = args.weighting
    if args.participation is not None:
        kwargs["participation"] = args.participation == "1"
    if args.root_candidates is not None:
        kwargs["root_candidates"] = args.root_candidates
    if args.workers != 1:
        kwargs["workers"] = args.workers
    # the experiment switches are module settings of hibridge.explain (docs/decisions.md)
    from hibridge.explain import distill, inputs, surrogates

    if args.n_inputs is not None:
        surrogates.TREE_FEATURES = inputs.TREE_FEATURES[:args.n_inputs]
    if args.silent_rows:
        surrogates.SILENT_ROWS = True
    if args.validation is not None:
        surrogates.VALIDATION_POINTS = args.validation
    if args.tolerance is not None:
        surrogates.DEPTH_TOLERANCE = args.tolerance
    if args.markov is not None:
        distill.MARKOV = args.markov == "1"
    if args.resample is not None:
        distill.RESAMPLE_P = args.resample
    if args.sigma is not None:
        distill.SIGMA = args.sigma
    if args.continuations is not None:
        distill.HIER_CONTINUATIONS, distill.HIER_CONTINUATION_TURNS = args.continuations
    code = code_fingerprint()  # the code that trains a bundle: retrained when it changes
    reports: list[dict[str, Any]] = []
    seeds = list(dict.fromkeys(args.train_seeds))
    many = len(seeds) > 1
    print("| data | model |" + (" seed |" if many else "") + " joint | worst head | mean head |"
          " gate | depths (gate) | fit s | met |")
    print("|---|---|" + ("---|" if many else "") + "---|---|---|---|---|---|---|")
    for name in names:
        data = dataset(name, args.work)
        for i, (structure, bayes, label) in enumerate(MODELS):
            if args.models is not None and i not in args.models:
                continue
            for seed in seeds:
                _one(name, data, structure, bayes, label, seed, many, args, code, kwargs,
                     reports)
    if many:
        print("\nper bundle over the training seeds " + ", ".join(map(str, seeds))
              + " (met = every tree >= 0.90 and joint >= 0.85 at depth <= 6):")
        for name in names:
            for _, _, label in MODELS:
                got = [r for r in reports if r["data"] == name and r["model"] == label]
                if got:
                    print(f"  {name:8s} {label:24s} met at {sum(r['met'] for r in got)} of "
                          f"{len(got)}; joint {min(r['joint'] for r in got):.2f}-"
                          f"{max(r['joint'] for r in got):.2f}, worst head "
                          f"{min(r['worst_fid'] for r in got):.2f}-"
                          f"{max(r['worst_fid'] for r in got):.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps(reports, indent=1, default=str) + "\n")


def _one(name: str, data: Path, structure: str, bayes: bool, label: str, seed: int,
         many: bool, args: argparse.Namespace, code: str, kwargs: dict[str, Any],
         reports: list[dict[str, Any]]) -> None:
    """Train (or reuse) one bundle, fit its surrogates and print its row."""
    bdir = bundle(data, structure, bayes, args.work, code, seed)
    man = measure(bdir, data, ceiling=args.ceiling, fresh=args.fresh,
                  faithful=args.faithful, **kwargs)
    r = row(man)
    reports.append({"data": name, "model": label, "seed": seed, "bundle": str(bdir),
                    **r, "manifest": man})
    cw = _worst(man["ceiling"]) if args.ceiling else 0.0
    folds = (f" (folds {min(r['worst_folds']):.2f}-{max(r['worst_folds']):.2f})"
             if r["worst_folds"] else "")
    print(f"| {name} | {label} |" + (f" {seed} |" if many else "")
          + f" {r['joint']:.2f} | {r['worst']} {r['worst_fid']:.2f}"
          f"{folds}"
          f" | {r['mean']:.2f} | {r['gate']:.2f} | {r['depths']} ({r['gate_depth']}) "
          f"| {r['fit_s']:.0f} | {'yes' if r['met'] else 'no'} |"
          + (f" ceiling: joint {man['ceiling']['joint']:.2f}, worst head "
             f"{cw:.2f}"
             f", gate {man['ceiling'].get('GATE', float('nan')):.2f}"
             if args.ceiling else "")
          + (f" fresh: joint {man['fresh']['joint']:.2f}, worst head "
             f"{_worst(man['fresh']):.2f}"
             f" ({man['fresh']['n_points']:.0f} points)" if "fresh" in man else "")
          + (f" faithful: {man['faithful']}" if "faithful" in man else ""),
          flush=True)


if __name__ == "__main__":
    _common.run(main)
