"""Choose the ``ours`` preset: candidates x datasets, on held-out conversations only.

    .venv/bin/python benchmarks/defaults.py [--candidates a,b|none]
                                            [--models flat-deterministic,...]
                                            [--datasets spring,ami,mall20,...] [--final]
                                            [--workers 2] [--json out.json]

Every candidate is a set of hyperparameters applied on top of the paper's tables
(``preset="paper"``); every model is fitted exactly as ``hibridge evaluate`` fits it
(``hibridge.estimators.fit_and_score``: its own standardiser and a validation split grouped by
conversation inside the training part). Datasets:

* ``spring``, ``ami``: grouped (by conversation) stratified 5-fold CV of the real data;
* ``<scenario><n>`` (by default mall/clinic/moderator at 20 and 200 training conversations; any
  scenario and size, e.g. ``tutor60``): train on one simulated dataset and test on another of
  60 conversations simulated with a different seed.
  The score is the *expected* Hit@1 under the simulator's true policy (the true probability of
  the class the model ranks first, averaged over the test behaviour points) divided by the
  Bayes-optimal expected Hit@1, which is far less noisy than the sampled labels.

Selection seeds are 101/102 (train/test) for the simulator and stratified grouped folds for the
real data; ``--final`` uses seeds 201/202 and another (random, grouped) partition of the
conversations, kept aside for the final check of the winner
(README, "Choosing the defaults"). A held-out scenario (``hibridge.simulation.HELD_OUT``: the
``guide``, whose policy is a decision list) runs with ``--final`` only: no default is chosen
on it. The table prints mean Hit@1 (or the ratio) per dataset and
the candidates' mean over datasets, then each model's tail (Hit@5 and NLL on the real data; on
the simulator the expected Hit@5 and the cross-entropy under the true policy). The winner is
the candidate with the best mean whose every model's Hit@5 is at least the class prior's on
every dataset; if none is, the best mean, then the fewest (model, dataset) pairs below it.
Last, a markdown table of every model and baseline per dataset, "Hit@1 / Hit@5" (simulator:
the fraction of the Bayes-optimal / the sampled Hit@5; the class prior: its Hit@5), the best
Hit@1 of each dataset in bold (README, "Final check").
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import _common
import numpy as np

#: Candidate hyperparameters (on top of the paper's tables). "paper" is the reference.
_FIXED_DET = {"hidden_layers": 1, "hidden_units": 32, "dropout": 0.3, "lr": 1e-2,
              "lr_decay": 1.0, "ce_weight": 1.0, "lambda_h": 0.0, "aug_copies": 0,
              "batch_size": 64, "max_epochs": 100, "stop_early": False, "n_members": 5,
              "prior_mix": True}
_FIXED_BAYES = {"hidden_layers": 1, "hidden_units": 32, "dropout": 0.0, "lr": 1e-2,
                "lr_decay": 1.0, "ce_weight": 1.0, "lambda_h": 0.0, "aug_copies": 0,
                "batch_size": 64, "max_epochs": 100, "stop_early": False, "n_members": 5,
                "prior_mix": True, "prior_std_weight": 1.0, "prior_std_bias": 1.0,
                "init_scale": 0.05}
#: Round 1's `ours`: the shipped preset without the later additions.
_ROUND1 = {"recency": 1.0, "aug_permute": False, "participation": False,
           "log_seconds": False, "last_turn": False}
_ROUND1_BAYES = _ROUND1 | {"ce_weight": 10.0}
#: Round 3's `ours`: the shipped preset without round 4's additions.
_ROUND3 = {"log_seconds": False, "last_turn": False}
_ROUND3_BAYES = _ROUND3 | {"ce_weight": 10.0, "grad_clip": 50.0}
#: Candidates on the `ours` preset get today's `ours` for every key they do not set: the older
#: rounds' rows (round3, round6, ...) therefore train the deterministic nets with round 13's
#: row-scaled L2 unless they set `weight_decay` (then the plain L2 of rounds 1-12).
CANDIDATES: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {"deterministic": {}, "bayesian": {}},
    # the shipped default (hibridge.models.params._OURS), for the final check (--final)
    "ours": {"deterministic": {}, "bayesian": {}},
    # early stopping on small grouped folds under-fits: a fixed budget with L2 of logistic
    # regression's size, 5 members each held out on its own fold, prior mixing
    "fixed-l2": {"deterministic": {**_FIXED_DET, "weight_decay": 0.03},
                 "bayesian": dict(_FIXED_BAYES)},
    "fixed-l2-weak": {"deterministic": {**_FIXED_DET, "weight_decay": 0.01},
                      "bayesian": {**_FIXED_BAYES, "prior_std_weight": 2.0}},
    # a tempered ELBO (KL x 0.1 = likelihood x 10) with a tighter prior
    "bayes-kl0.1": {"deterministic": {**_FIXED_DET, "weight_decay": 0.01},
                    "bayesian": {**_FIXED_BAYES, "ce_weight": 10.0, "prior_std_weight": 0.5,
                                 "prior_std_bias": 0.5, "grad_clip": 50.0}},
    "ens5-early": {"deterministic": {"n_members": 5, "prior_mix": True},
                   "bayesian": {"n_members": 5, "prior_mix": True}},
    # round 2, on top of round 1's `ours` (recency 1): older window turns weighted
    # recency**age
    **{f"ours-rec{r}": {"preset": "ours", "deterministic": _ROUND1 | {"recency": r},
                        "bayesian": _ROUND1_BAYES | {"recency": r}}
       for r in (1.0, 0.5, 0.35, 0.2)},
    # ... and trained on the human slots renumbered at random each epoch
    **{f"ours-rec{r}-perm": {"preset": "ours",
                             "deterministic": _ROUND1 | {"recency": r, "aug_permute": True},
                             "bayesian": _ROUND1_BAYES | {"recency": r,
                                                          "aug_permute": True}}
       for r in (1.0, 0.5, 0.35, 0.2)},
    # round 3: round 2's winner without / with the participation summaries as inputs
    "ours-nopart": {"preset": "ours", "deterministic": _ROUND3 | {"participation": False},
                    "bayesian": _ROUND3_BAYES | {"participation": False}},
    "ours-part": {"preset": "ours", "deterministic": _ROUND3 | {"participation": True},
                  "bayesian": _ROUND3_BAYES | {"participation": True}},
    # ... and round 1's capacity / regularisation / budget re-checked with the new inputs
    "ours-h64": {"preset": "ours", "deterministic": _ROUND3 | {"hidden_units": 64},
                 "bayesian": _ROUND3_BAYES | {"hidden_units": 64}},
    "ours-weak": {"preset": "ours", "deterministic": _ROUND3 | {"weight_decay": 0.003},
                  "bayesian": _ROUND3_BAYES | {"prior_std_weight": 1.0}},
    "ours-e200": {"preset": "ours", "deterministic": _ROUND3 | {"max_epochs": 200},
                  "bayesian": _ROUND3_BAYES | {"max_epochs": 200}},
    # a colder tempered posterior for the Bayesian nets (likelihood x 30, i.e. KL / 30)
    "ours-cold": {"preset": "ours", "deterministic": dict(_ROUND3),
                  "bayesian": _ROUND3_BAYES | {"ce_weight": 30.0, "grad_clip": 150.0}},
    # round 4: round 3 as shipped, then with seconds after a log1p and/or the last turn's
    # grouped flags as inputs (the Bayesian nets still at likelihood x 10) ...
    "round3": {"preset": "ours", "deterministic": dict(_ROUND3), "bayesian": dict(_ROUND3_BAYES)},
    "ours-log": {"preset": "ours", "deterministic": _ROUND3 | {"log_seconds": True},
                 "bayesian": _ROUND3_BAYES | {"log_seconds": True}},
    "ours-last": {"preset": "ours", "deterministic": _ROUND3 | {"last_turn": True},
                  "bayesian": _ROUND3_BAYES | {"last_turn": True}},
    "ours-log-last": {"preset": "ours", "deterministic": {},
                      "bayesian": {"ce_weight": 10.0, "grad_clip": 50.0}},
    # ... then the Bayesian likelihood weight (the shipped `ours`: 3) and the deterministic
    # nets' L2 and recency re-checked
    **{f"ours-ce{c:g}": {"preset": "ours", "deterministic": {}, "bayesian": {"ce_weight": c}}
       for c in (1.0, 2.0, 5.0)},
    "ours-l2-0.03": {"preset": "ours", "deterministic": {"weight_decay": 0.03}, "bayesian": {}},
    "ours-r0.2": {"preset": "ours", "deterministic": {"recency": 0.2},
                  "bayesian": {"recency": 0.2}},
    # round 9: the recency prior re-checked on the tutor scenario, whose policy reads turns
    # two and three back
    **{f"ours-r{r}": {"preset": "ours", "deterministic": {"recency": r},
                      "bayesian": {"recency": r}} for r in (0.6, 1.0)},
    # ... and the deterministic nets' L2, which does not weaken with more data (a mean loss
    # plus a fixed weight decay), at 200 conversations; round 13: a stronger one (0.1), whose
    # smoother nets the surrogate trees imitate better (ours-l2-0.03 is the step between)
    **{f"ours-wd{w}": {"preset": "ours", "deterministic": {"weight_decay": w}, "bayesian": {}}
       for w in (0.003, 0.001, 0.1)},
    # ... and one that weakens with the data, as a prior's does: weight_decay = c / the rows a
    # member trains on (SPRING's ~185 rows: c = 20 gives 0.11; mall60's ~650: 0.03)
    **{f"ours-wdn{c:g}": {"preset": "ours", "deterministic": {"weight_decay_rows": c},
                          "bayesian": {}} for c in (6.0, 12.0, 20.0)},
    # round 7: round 6 as shipped (no turn encoder), then each window turn read through one
    # shared encoder of N units (the shipped `ours`: 8 for the flat Bayesian net only), and
    # ten ensemble members instead of five
    "round6": {"preset": "ours", "deterministic": {"turn_units": 0},
               "bayesian": {"turn_units": 0}},
    **{f"ours-tu{u}": {"preset": "ours", "deterministic": {"turn_units": u},
                       "bayesian": {"turn_units": u}} for u in (8, 16, 32)},
    # round 9: without the paper's batch norm after each hidden layer's dropout
    "ours-nobn": {"preset": "ours", "deterministic": {"batch_norm": False},
                  "bayesian": {"batch_norm": False}},
    # round 10: the ensemble mixed with an L1 logistic regression of the same inputs
    "ours-lin": {"preset": "ours", "deterministic": {"linear_mix": True},
                 "bayesian": {"linear_mix": True}},
    # round 11: below the top 3, the tail re-ranked towards the class frequencies
    "ours-tail3": {"preset": "ours", "deterministic": {"tail_keep": 3},
                   "bayesian": {"tail_keep": 3}},
    # round 14: the tail re-ranked below the top 2 instead of the top 3 (a rare class the net
    # rates as low as the frequent ones no longer holds 3rd place against them)
    "ours-tail2": {"preset": "ours", "deterministic": {"tail_keep": 2},
                   "bayesian": {"tail_keep": 2}},
    # round 13: a tighter prior on the Bayesian nets' weights (its fidelity lead: the
    # ADDR→DACT BNN's surrogate trees)
    "ours-ps0.3": {"preset": "ours", "deterministic": {}, "bayesian": {"prior_std_weight": 0.3}},
    "ours-m10": {"preset": "ours", "deterministic": {"n_members": 10, "turn_units": 0},
                 "bayesian": {"n_members": 10, "turn_units": 0}},
}
PROPOSED = ("flat-deterministic", "addressee-first-deterministic",
            "dialogue-act-first-deterministic", "flat-bayesian", "addressee-first-bayesian",
            "dialogue-act-first-bayesian")
#: The class prior (for the Hit@5 check) and the trained baselines; ``sparse-logreg`` is the
#: L1 logistic regression on the nets' own inputs (the ablation "no network").
BASELINES = ("prior", "logreg", "sparse-logreg", "boosting", "mlp-ensemble")
SIM = tuple(f"{s}{n}" for s in ("mall", "clinic", "moderator") for n in (20, 200))
#: The real datasets (grouped CV); every other name is a simulated scenario and size.
REAL = ("spring", "ami")
DATASETS = (*REAL, *SIM)


def real_dataset(name: str) -> Any:
    """SPRING (``spring``) or AMI with the project manager as the robot (``ami``)."""
    from hibridge.data.importers.ami import import_ami

    if name == "spring":
        return _common.spring_dataset()
    return import_ami(_common.AMI, robot_role="PM")


def grouped_folds(y: np.ndarray, groups: np.ndarray, final: bool
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """5 folds grouped by conversation: stratified for the selection, a random assignment of
    the conversations for the final check (``final``)."""
    from sklearn.model_selection import StratifiedGroupKFold

    codes = np.unique(groups.astype(str), return_inverse=True)[1]
    if final:  # another partition of the conversations (StratifiedGroupKFold's seed
        # barely changes its greedy assignment): each conversation to a random fold
        order = np.random.default_rng(1).permutation(codes.max() + 1)
        fold_of = order[codes] % 5
        return [(np.flatnonzero(fold_of != k), np.flatnonzero(fold_of == k)) for k in range(5)]
    return list(StratifiedGroupKFold(5, shuffle=True, random_state=0)
                .split(np.zeros(len(y)), y, codes))


def simulated(name: str, final: bool) -> tuple[Any, Any, Any]:
    """``<scenario><n>``: (n training conversations, 60 test conversations, their truth)."""
    from hibridge.data.simulate import simulate

    scenario, n = name.rstrip("0123456789"), int(name[len(name.rstrip("0123456789")):])
    train_seed, test_seed = (201, 202) if final else (101, 102)
    ds, _ = simulate(scenario, n, seed=train_seed)
    test, truth = simulate(scenario, 60, seed=test_seed)
    return ds, test, truth


@functools.lru_cache(maxsize=4)
def _load(name: str, final: bool) -> dict[str, Any]:
    """Frames of one dataset: ``folds`` (real data) or ``test`` + true policy (simulator)."""
    from hibridge.estimators import behaviour_frame

    if name in REAL:
        X, y, g = behaviour_frame(real_dataset(name))
        return {"X": X, "y": y, "folds": grouped_folds(y, g, final)}
    ds, test, truth = simulated(name, final)
    X, y, _ = behaviour_frame(ds)
    Xt, yt, _ = behaviour_frame(test)
    P = {(r.conversation_id, r.after_turn): r.p_behaviour for r in truth}
    Ptrue = np.array([P[(c, int(a))] for c, a in Xt.index], dtype=np.float64)
    return {"X": X, "y": y, "Xt": Xt, "yt": yt, "P": Ptrue}


def _estimator(model: str, candidate: str, seed: int) -> Any:
    from hibridge.estimators import make_estimator

    if model in BASELINES:
        return make_estimator(model, seed=seed)
    if candidate in ("ours", "paper"):  # the presets as shipped
        return make_estimator(model, preset=candidate, seed=seed)
    cand = CANDIDATES[candidate]
    over = dict(cand["bayesian" if model.endswith("bayesian") else "deterministic"])
    if "weight_decay" in over:  # a plain L2 (rounds 1-12), not `ours`' row-scaled one
        over.setdefault("weight_decay_rows", 0.0)
    return make_estimator(model, preset=cand.get("preset", "paper"), seed=seed, **over)


def _run(job: tuple[str, str, str, bool]) -> dict[str, Any]:
    """One (dataset, candidate, model): mean metrics over folds (or the simulated test)."""
    from hibridge.estimators import fit_and_score
    from hibridge.taxonomy import JOINT_CLASSES, ranking

    dname, candidate, model, final = job
    d = _load(dname, final)
    t0 = time.perf_counter()
    if "folds" in d:
        ms = [fit_and_score(_estimator(model, candidate, k), d["X"].iloc[tr], d["y"][tr],
                            d["X"].iloc[te], d["y"][te]).metrics
              for k, (tr, te) in enumerate(d["folds"])]
        out = {k: float(np.mean([m[k] for m in ms])) for k in ("hit@1", "hit@3", "hit@5", "nll")}
    else:
        res = fit_and_score(_estimator(model, candidate, 0), d["X"], d["y"], d["Xt"], d["yt"])
        out = dict(res.metrics)
        proba = res.arrays["proba"]
        classes = list(res.estimator.classes_)
        # the model's probabilities in the true policy's column order (JOINT_CLASSES)
        q = proba[:, [classes.index(c) for c in JOINT_CLASSES]]
        rank = ranking(q)
        expected = d["P"][np.arange(len(q)), rank[:, 0]]
        out["ratio"] = float(expected.mean() / d["P"].max(axis=1).mean())
        # the tail, under the true policy: P(true class in the top 5), cross-entropy
        top5 = rank[:, :5]
        out["exp_hit@5"] = float(np.take_along_axis(d["P"], top5, axis=1).sum(axis=1).mean())
        out["xent"] = float(-(d["P"] * np.log(np.clip(q, 1e-12, None))).sum(axis=1).mean())
        out = {k: out[k] for k in ("hit@1", "hit@3", "hit@5", "nll", "ratio", "exp_hit@5",
                                   "xent")}
    out.update(dataset=dname, candidate=candidate, model=model,
               seconds=round(time.perf_counter() - t0, 1))
    return out


def dataset_name(text: str) -> str:
    """``spring``, ``ami`` or ``<scenario><n>`` (a simulator scenario, n >= 2 conversations)."""
    from hibridge.simulation import SCENARIOS

    if text in REAL:
        return text
    scenario = text.rstrip("0123456789")
    digits = text[len(scenario):]
    if scenario not in SCENARIOS or not digits or int(digits) < 2:
        raise argparse.ArgumentTypeError(
            f"unknown dataset {text!r}; choose {' or '.join(REAL)} or <scenario><n> with a "
            f"scenario among {', '.join(SCENARIOS)} and n >= 2 training conversations (e.g. "
            "mall60)")
    return text


def _candidates(text: str) -> list[str]:
    return [] if text == "none" else _common.csv_of(CANDIDATES, what="candidate")(text)


def _json_path(text: str) -> Path:
    p = Path(text)
    if not p.parent.is_dir():
        raise argparse.ArgumentTypeError(f"no such directory: {p.parent}")
    return p


def main() -> None:
    ap = _common.parser(__doc__)
    ap.add_argument("--candidates", type=_candidates, default=list(CANDIDATES),
                    metavar="A,B,...|none",
                    help="comma-separated candidate names (default: all of them: "
                         f"{', '.join(CANDIDATES)}), or 'none' for the baselines only")
    ap.add_argument("--models", type=_common.csv_of(PROPOSED, what="model"),
                    default=list(PROPOSED), metavar="A,B,...",
                    help=f"comma-separated proposed models among {', '.join(PROPOSED)} "
                         "(default: all six); the baselines always run")
    ap.add_argument("--datasets", type=_common.csv_of(item=dataset_name, what="dataset"),
                    default=list(DATASETS), metavar="A,B,...",
                    help="comma-separated datasets: spring, ami (grouped 5-fold CV) or "
                         "<scenario><n> (n simulated training conversations, e.g. mall60; "
                         f"default: {','.join(DATASETS)})")
    ap.add_argument("--final", action="store_true", help="the held-out seeds (final check)")
    ap.add_argument("--workers", type=_common.int_at_least(1), default=2, metavar="N",
                    help="worker processes, one thread each (default: %(default)s)")
    ap.add_argument("--json", type=_json_path, default=None, metavar="FILE",
                    help="also write every row here (rewritten as each row is known)")
    a = ap.parse_args()
    _common.limit_threads()
    progress = _common.Progress()
    cands, models, dsets = a.candidates, a.models, a.datasets
    from hibridge.simulation import HELD_OUT

    held = [d for d in dsets if d.rstrip("0123456789") in HELD_OUT]
    if held and not a.final:
        _common.fail(f"{', '.join(held)}: {', '.join(HELD_OUT)} is held out from choosing "
                     "defaults; run it with --final only")
    _common.require_real(dsets)
    jobs = [(d, c, m, a.final) for d in dsets for c in cands for m in models]
    jobs += [(d, "-", b, a.final) for d in dsets for b in BASELINES]
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.workers) as pool, \
            progress.step("defaults", lambda: f"{len(rows)}/{len(jobs)} fits done"):
        for r in pool.map(_run, jobs):
            rows.append(r)
            if a.json:  # every row as soon as it is known (a long run can be read early)
                a.json.write_text(json.dumps(rows, indent=1) + "\n")
            progress.say(f"[{time.perf_counter() - t0:6.0f} s] {r['dataset']:12s} "
                         f"{r['candidate']:12s} {r['model']:34s} hit@1 {r['hit@1']:.3f} "
                         f"hit@3 {r['hit@3']:.3f} hit@5 {r['hit@5']:.3f}"
                         + (f" ratio {r['ratio']:.3f}" if "ratio" in r else "")
                         + f" ({r['seconds']} s)")
    _table(rows, cands, models, dsets)
    _hits_table(rows, cands, models, dsets)


#: Row labels of the final-check table (README, "Final check"), baselines in its order.
_LABELS = {
    "prior": "class prior (Hit@5)",
    "logreg": "logistic regression (158 features)",
    "boosting": "gradient boosting",
    "mlp-ensemble": "MLP ensemble (five `MLPClassifier((50,))`)",
    "sparse-logreg": "`sparse-logreg` (L1 logistic regression on our inputs)",
    "flat-deterministic": "flat NN",
    "addressee-first-deterministic": "hier. NN (ADDR→DACT)",
    "dialogue-act-first-deterministic": "hier. NN (DACT→ADDR)",
    "flat-bayesian": "flat BNN",
    "addressee-first-bayesian": "hier. BNN (ADDR→DACT)",
    "dialogue-act-first-bayesian": "hier. BNN (DACT→ADDR)",
}
_TABLE_BASELINES = ("prior", "logreg", "boosting", "mlp-ensemble", "sparse-logreg")


def _hits_table(rows: list[dict[str, Any]], cands: list[str], models: list[str],
                dsets: list[str]) -> None:
    """The markdown table of the README's final check: a row per baseline and per (candidate,
    model), a column per dataset, "Hit@1 / Hit@5" (simulator: the fraction of the Bayes-optimal
    expected Hit@1 / the Hit@5 of the sampled labels; the class prior: Hit@5 alone), the best
    Hit@1 of each column in bold."""
    by = {(r["dataset"], r["candidate"], r["model"]): r for r in rows}
    lines = [("-", b) for b in _TABLE_BASELINES if b in BASELINES]
    lines += [(c, m) for c in cands for m in models]
    best = {}
    for d in dsets:
        got = [round(_score(by[(d, c, m)]), 3) for c, m in lines
               if m != "prior" and (d, c, m) in by]
        best[d] = max(got) if got else None
    print("\nHit@1 / Hit@5 per dataset (SPRING, AMI: Hit@1; simulator: the fraction of the "
          "Bayes-optimal expected Hit@1), best Hit@1 in bold:\n")
    print("| | " + " | ".join(dsets) + " |")
    print("|---|" + "---|" * len(dsets))
    for c, m in lines:
        label = _LABELS.get(m, m) if c == "-" or len(cands) < 2 else f"{c}: {_LABELS.get(m, m)}"
        cells = []
        for d in dsets:
            r = by.get((d, c, m))
            if r is None:
                cells.append("-")
            elif m == "prior":
                cells.append(f"{r['hit@5']:.3f}")
            else:
                h1 = f"{_score(r):.3f}"
                if best[d] is not None and round(_score(r), 3) == best[d]:
                    h1 = f"**{h1}**"
                cells.append(f"{h1} / {r['hit@5']:.3f}")
        print(f"| {label} | " + " | ".join(cells) + " |")


def _score(r: dict[str, Any]) -> float:
    return r.get("ratio", r["hit@1"])


def _table(rows: list[dict[str, Any]], cands: list[str], models: list[str],
           dsets: list[str]) -> None:
    by = {(r["dataset"], r["candidate"], r["model"]): r for r in rows}
    print("\nHit@1 (simulator: fraction of the Bayes-optimal expected Hit@1), best model per "
          "candidate; '!' = some model's Hit@5 below the class prior's")
    print(f"{'candidate':14s} " + " ".join(f"{d:>10s}" for d in dsets) + "      mean")
    means: dict[str, float] = {}
    below: dict[str, int] = {}
    for c in ["-", *cands]:
        cells, vals = [], []
        for d in dsets:
            ms = BASELINES[1:] if c == "-" else models
            best = max((by[(d, c, m)] for m in ms if (d, c, m) in by), key=_score)
            prior = by.get((d, "-", "prior"))
            n_low = 0 if c == "-" or prior is None else sum(
                by[(d, c, m)]["hit@5"] < prior["hit@5"] - 1e-9 for m in ms if (d, c, m) in by)
            below[c] = below.get(c, 0) + n_low
            low = n_low > 0
            cells.append(f"{_score(best):9.3f}{'!' if low else ' '}")
            vals.append(_score(best))
        means[c] = float(np.mean(vals))
        print(f"{'baselines' if c == '-' else c:14s} " + " ".join(cells) + f"  {means[c]:.3f}")
    print("\nper baseline (Hit@1 / ratio per dataset):")
    for m in BASELINES[1:]:
        print(f"  {m:14s} " + " ".join(
            f"{_score(by[(d, '-', m)]):10.3f}" if (d, "-", m) in by else f"{'-':>10s}"
            for d in dsets))
    if not cands:
        return
    print("\nper model (mean over datasets of Hit@1 / ratio):")
    for c in cands:
        print(f"  {c}: " + ", ".join(
            f"{m} {np.mean([_score(by[(d, c, m)]) for d in dsets]):.3f}" for m in models))
    print("\nper model, the tail (mean over datasets): Hit@5 / NLL on the real data, expected "
          "Hit@5 / cross-entropy with the true policy on the simulator:")
    real = [d for d in dsets if d in REAL]
    sim = [d for d in dsets if d not in real]
    for c in cands:
        for m in models:
            parts = []
            for keys, ds_ in ((("hit@5", "nll"), real), (("exp_hit@5", "xent"), sim)):
                got = [by[(d, c, m)] for d in ds_ if (d, c, m) in by]
                if got:
                    parts.append(" / ".join(f"{np.mean([r[k] for r in got]):.4f}" for k in keys))
            print(f"  {c:12s} {m:34s} " + "   ".join(parts))
    winner = max(cands, key=lambda c: (below[c] == 0, means[c], -below[c]))
    print("\n(model, dataset) pairs with Hit@5 below the class prior's: " + ", ".join(
        f"{c} {below[c]}" for c in cands))
    print(f"\nwinner: {winner} (mean {means[winner]:.3f}, {below[winner]} pairs below the "
          f"prior's Hit@5; best baseline per dataset, mean {means['-']:.3f})")
    tied = [c for c in cands if c != winner and round(means[c], 3) == round(means[winner], 3)]
    if tied:  # e.g. candidates that change only the tail: their Hit@1 is equal by construction
        print(f"(a tie on the mean with {', '.join(tied)}: the pairs below the prior decide, and "
              "one pair can be one held-out behaviour; compare the tail figures above)")


if __name__ == "__main__":
    _common.run(main)
