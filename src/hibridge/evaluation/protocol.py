"""The offline evaluation protocol (paper Sec. 5.3-5.5) as one resumable job.

For every fold of a stratified k-fold split over all decision points (grouped by conversation by
default, by turn to reproduce the paper), and inside it an 80/20 train/validation split:

1. a ``Standardizer`` is fitted on the fold's training rows only;
2. the speak gate is trained on every training point and scored on the fold's test points;
3. every proposed model (structure x inference) and every baseline is trained on the training
   points that carry a behaviour label and scored on the test points that do;
4. each finished (fold, model) is checkpointed at once, so a crashed or interrupted run
   resumes from its finished work (``Checkpoints`` refuses to mix different settings).

Then the per-fold numbers, the end-to-end figure (gate + model), the statistics of Sec. 5.4
and the report are computed from the checkpoints. Work runs in a pool of worker processes
(one torch thread each) when ``workers > 1``.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.data.schema import Dataset
from hibridge.errors import ConfigError
from hibridge.evaluation import metrics as M
from hibridge.evaluation.names import GATE, INFERENCES, parse_proposed, proposed_name
from hibridge.evaluation.results import (
    CheckpointEntry,
    Checkpoints,
    Predictions,
    Results,
    save_results,
)
from hibridge.evaluation.splits import fold_summary, stratified_folds, train_validation_split
from hibridge.features import DecisionPoints, Standardizer, decision_points
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import JOINT_CLASSES, STRUCTURES

#: Baselines that need no external service (the default set).
OFFLINE_BASELINES: tuple[str, ...] = ("majority", "prior", "logreg", "boosting", "gillet")


@dataclass
class ProtocolSettings:
    """Everything that defines a run; stored with the checkpoints so a resume cannot mix runs."""

    structures: tuple[str, ...] = STRUCTURES
    inferences: tuple[str, ...] = INFERENCES
    baselines: tuple[str, ...] = OFFLINE_BASELINES
    n_folds: int = 10
    unit: str = "conversation"
    seed: int = 0
    gate: bool = True
    #: hyperparameter overrides by section: ``gate``, ``behaviour`` (every proposed model), a
    #: model name such as ``flat-bayesian`` (more specific wins), or a baseline name
    params: dict[str, Any] = field(default_factory=dict)
    val_fraction: float = 0.2
    workers: int = 1

    def __post_init__(self) -> None:
        self.structures = tuple(self.structures)
        self.inferences = tuple(self.inferences)
        self.baselines = tuple(self.baselines)
        for inf in self.inferences:
            if inf not in INFERENCES:
                raise ConfigError(f"unknown inference {inf!r}; choose from {', '.join(INFERENCES)}")
        for s in self.structures:
            if s not in STRUCTURES:
                raise ConfigError(f"unknown structure {s!r}; choose from {', '.join(STRUCTURES)}")
        from hibridge.baselines import available_baselines

        known = available_baselines()
        for b in self.baselines:
            if b not in known:
                raise ConfigError(f"unknown baseline {b!r}; choose from {', '.join(known)}")
        if self.workers < 1:
            raise ConfigError("workers must be >= 1")

    @property
    def proposed(self) -> tuple[str, ...]:
        return tuple(proposed_name(s, i) for i in self.inferences for s in self.structures)

    @property
    def models(self) -> tuple[str, ...]:
        return ((GATE,) if self.gate else ()) + self.proposed + self.baselines

    def identity(self) -> dict[str, Any]:
        """The settings that change results (``workers`` does not)."""
        d = asdict(self)
        d.pop("workers")
        return d

    def deviations_from_paper(self) -> list[str]:
        """Human-readable list of every setting that differs from the paper's protocol."""
        out: list[str] = []
        if self.unit == "conversation":
            out.append("folds are grouped by conversation (no conversation in two folds); the "
                       "paper split by turn (use --split turn to reproduce it)")
        if self.n_folds != 10:
            out.append(f"{self.n_folds} folds instead of the paper's 10")
        out.append("numeric features are standardised with statistics of each fold's training "
                   "rows; the paper used whole-dataset statistics")
        for key, over in sorted(self.params.items()):
            if over:
                shown = ", ".join(f"{k}={v}" for k, v in sorted(over.items()))
                out.append(f"hyperparameters of {key} differ from the paper's best: {shown}")
        missing = [b for b in ("gillet", "llm") if b not in self.baselines]
        if missing:
            out.append(f"paper baselines not run: {', '.join(missing)}"
                       + (" (llm needs an endpoint: HIBRIDGE_LLM_BASE_URL)" if "llm" in missing
                          else ""))
        extra = [b for b in self.baselines if b not in ("gillet", "llm")]
        if extra:
            out.append(f"baselines beyond the paper: {', '.join(extra)}")
        return out


def model_params(settings_params: Mapping[str, Any], model: str) -> dict[str, Any]:
    """Overrides for one model. The gate and the proposed models get the sections of
    ``hibridge.models.params`` (``gate``, ``behaviour``, ``<model name>``; the model resolves
    which apply); a baseline gets its own section."""
    if model == GATE or parse_proposed(model) is not None:
        from hibridge.models.params import SECTIONS

        return {k: dict(v) for k, v in settings_params.items() if k in SECTIONS}
    return dict(settings_params.get(model, {}))


def dataset_fingerprint(dp: DecisionPoints) -> str:
    """Hash of the decision points, so a resume on different data is refused."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(dp.X).tobytes())
    h.update(dp.speak.tobytes())
    h.update(dp.behaviour.tobytes())
    h.update("\x00".join(map(str, dp.conversation_id)).encode())
    return h.hexdigest()[:16]


# -- one unit of work --------------------------------------------------------------------------


@dataclass
class _Task:
    fold: int
    model: str
    X_train: np.ndarray
    X_val: np.ndarray
    X_test: np.ndarray
    s_train: np.ndarray
    s_val: np.ndarray
    y_train: np.ndarray
    y_val: np.ndarray
    test_rows: np.ndarray       # indices into the whole dataset
    s_test: np.ndarray
    y_test: np.ndarray
    params: dict[str, Any]
    seed: int
    standardizer: dict[str, Any]
    keys_train: tuple[np.ndarray, np.ndarray] | None = None
    keys_test: tuple[np.ndarray, np.ndarray] | None = None


def _run_task(task: _Task, dataset: Dataset | None = None) -> CheckpointEntry:
    """Train and score one model on one fold (runs in a worker process)."""
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if task.model == GATE:
        from hibridge.models import SpeakGate

        gate = SpeakGate(params=task.params or None, seed=task.seed)
        gate.fit(task.X_train, task.s_train, X_val=task.X_val, s_val=task.s_val)
        p = gate.predict_proba(task.X_test)
        metrics = M.gate_metrics(p, task.s_test, gate.threshold)
        return CheckpointEntry(GATE, task.fold, metrics, time.perf_counter() - t0,
                               rows=task.test_rows, arrays={"p_speak": p},
                               threshold=float(gate.threshold))

    lab_tr, lab_va, lab_te = task.y_train >= 0, task.y_val >= 0, task.y_test >= 0
    Xtr, ytr = task.X_train[lab_tr], task.y_train[lab_tr]
    Xva, yva = task.X_val[lab_va], task.y_val[lab_va]
    Xte, yte = task.X_test[lab_te], task.y_test[lab_te]
    rows = task.test_rows[lab_te]
    parsed = parse_proposed(task.model)
    arrays: dict[str, np.ndarray] = {}
    if parsed is not None:
        from hibridge.models import make_model

        model = make_model(parsed[0], parsed[1], params=task.params or None, seed=task.seed)
        model.fit(Xtr, ytr, X_val=Xva if len(yva) else None, y_val=yva if len(yva) else None)
        pred = model.predict(Xte)
        proba = pred.proba
        arrays["entropy"] = pred.entropy
        if parsed[1] == "bayesian":
            arrays["mutual_information"] = pred.mutual_information
        heads = pred.head_proba
    else:
        from hibridge.baselines import make_baseline

        std = Standardizer.from_dict(task.standardizer)
        if task.model == "llm":
            from hibridge.baselines import make_llm_baseline_for

            model = make_llm_baseline_for(dataset, seed=task.seed, params=task.params or None)
            ktr = tuple(k[lab_tr] for k in task.keys_train)  # type: ignore[union-attr]
            kte = tuple(k[lab_te] for k in task.keys_test)  # type: ignore[union-attr]
            model.fit(Xtr, ytr, keys=ktr)
            proba = model.predict_proba(Xte, keys=kte)
            heads = {model.hierarchy.root: proba}
        else:
            model = make_baseline(task.model, seed=task.seed, standardizer=std,
                                  params=task.params or None)
            model.fit(Xtr, ytr, X_val=Xva if len(yva) else None, y_val=yva if len(yva) else None)
            proba = model.predict_proba(Xte)
            heads = model.head_proba(Xte)
    arrays["proba"] = proba
    metrics = M.behaviour_metrics(proba, yte)
    if parsed is not None and len(model.hierarchy.internal_nodes) > 1:
        for head, acc in M.head_accuracy(heads, yte, model.hierarchy).items():
            metrics[f"head_acc:{head}"] = acc
    return CheckpointEntry(task.model, task.fold, metrics, time.perf_counter() - t0,
                           rows=rows, arrays=arrays)


# -- the protocol ------------------------------------------------------------------------------


def _tasks_for_fold(dp: DecisionPoints, fold: int, train: np.ndarray, test: np.ndarray,
                    settings: ProtocolSettings, todo: Sequence[str]) -> list[_Task]:
    groups = dp.conversation_id
    tr_pos, va_pos = train_validation_split(dp.behaviour[train], groups[train],
                                            fraction=settings.val_fraction,
                                            seed=settings.seed + fold, unit=settings.unit)
    tr, va = train[tr_pos], train[va_pos]
    std = Standardizer().fit(dp.X[train])
    Xtr, Xva, Xte = std.transform(dp.X[tr]), std.transform(dp.X[va]), std.transform(dp.X[test])
    std_d = std.to_dict()
    out = []
    for model in todo:
        out.append(_Task(
            fold=fold, model=model, X_train=Xtr, X_val=Xva, X_test=Xte,
            s_train=dp.speak[tr], s_val=dp.speak[va], y_train=dp.behaviour[tr],
            y_val=dp.behaviour[va], test_rows=test, s_test=dp.speak[test],
            y_test=dp.behaviour[test], params=model_params(settings.params, model),
            seed=settings.seed * 1000 + fold, standardizer=std_d,
            keys_train=(dp.conversation_id[tr], dp.after_turn[tr]) if model == "llm" else None,
            keys_test=(dp.conversation_id[test], dp.after_turn[test]) if model == "llm" else None,
        ))
    return out


def run_protocol(dataset: Dataset, settings: ProtocolSettings, out_dir: str | Path, *,
                 progress: ProgressCallback | None = None) -> Results:
    """Run (or resume) the whole protocol and write results.json, folds.csv, predictions.npz
    and the checkpoints into ``out_dir``. The report is rendered by ``render_report``."""
    report = progress or (lambda task, done, total: None)
    out = Path(out_dir)
    t_start = time.perf_counter()
    dp = decision_points(dataset)
    folds = stratified_folds(dp.behaviour, dp.conversation_id, settings.n_folds,
                             settings.seed, settings.unit)  # type: ignore[arg-type]
    identity = settings.identity() | {"data": dataset_fingerprint(dp)}
    store = Checkpoints(out, identity)

    models = settings.models
    total = len(folds) * len(models)
    pending = {(f, m) for f in range(len(folds)) for m in models if not store.done(f, m)}
    done_count = total - len(pending)
    report("protocol", done_count, total)

    use_pool = settings.workers > 1 and len(pending) > 1
    if use_pool:
        ctx = get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=settings.workers, mp_context=ctx)
    try:
        running: set[Future] = set()
        for fold, (train, test) in enumerate(folds):
            todo = [m for m in models if (fold, m) in pending]
            if not todo:
                continue
            for task in _tasks_for_fold(dp, fold, train, test, settings, todo):
                if use_pool:
                    while len(running) >= 2 * settings.workers:
                        finished, running = wait(running, return_when=FIRST_COMPLETED)
                        for fut in finished:
                            store.save(fut.result())
                            done_count += 1
                            report("protocol", done_count, total)
                    running.add(pool.submit(_run_task, task,
                                            dataset if task.model == "llm" else None))
                else:
                    report(f"fold {fold + 1}/{len(folds)} {task.model}", 0, 1)
                    store.save(_run_task(task, dataset if task.model == "llm" else None))
                    report(f"fold {fold + 1}/{len(folds)} {task.model}", 1, 1)
                    done_count += 1
                    report("protocol", done_count, total)
        for fut in running:
            store.save(fut.result())
            done_count += 1
            report("protocol", done_count, total)
    finally:
        if use_pool:
            pool.shutdown(wait=True, cancel_futures=True)

    results = collect(dataset, dp, folds, settings, store)
    results.timings["run_seconds"] = round(time.perf_counter() - t_start, 2)
    return results


def collect(dataset: Dataset, dp: DecisionPoints, folds: Sequence[tuple[np.ndarray, np.ndarray]],
            settings: ProtocolSettings, store: Checkpoints) -> Results:
    """Build results from the checkpoints: per-fold metrics, end-to-end, statistics; save."""
    from hibridge.evaluation.statistics import run_statistics

    fold_of = np.empty(len(dp), dtype=np.int64)
    for k, (_, te) in enumerate(folds):
        fold_of[te] = k
    preds = Predictions.empty(fold_of, dp.speak, dp.behaviour, dp.conversation_id, len(folds))
    results = Results(settings=settings.identity() | {"workers": settings.workers},
                      dataset=_dataset_summary(dataset, dp),
                      deviations_from_paper=settings.deviations_from_paper(),
                      folds=fold_summary(folds, dp.behaviour, dp.conversation_id))
    seconds: dict[str, float] = {}
    for entry in store.entries():
        if entry.model not in settings.models or entry.fold >= len(folds):
            continue
        results.add(entry.model, entry.fold, entry.metrics)
        preds.absorb(entry, gate_model=GATE)
        seconds[entry.model] = seconds.get(entry.model, 0.0) + entry.seconds
    if settings.gate:
        uniform = np.full(len(JOINT_CLASSES), 1.0 / len(JOINT_CLASSES))
        for model in settings.proposed + settings.baselines:
            if model not in preds.proba:
                continue
            for k, (_, te) in enumerate(folds):
                if np.isnan(preds.threshold[k]):
                    continue
                proba = preds.proba[model][te]
                proba = np.where(np.isnan(proba), uniform, proba)
                results.add(model, k, {"end_to_end": M.end_to_end(
                    preds.p_speak[te], float(preds.threshold[k]), proba, dp.speak[te],
                    dp.behaviour[te])})
    results.statistics = run_statistics(results.scores(), proposed=list(settings.proposed),
                                        baselines=list(settings.baselines)).to_dict()
    results.timings["train_seconds_per_model"] = {k: round(v, 2) for k, v in seconds.items()}
    save_results(results, store.directory.parent, preds)
    return results


def _dataset_summary(dataset: Dataset, dp: DecisionPoints) -> dict[str, Any]:
    counts = np.bincount(dp.behaviour[dp.behaviour >= 0], minlength=len(JOINT_CLASSES))
    return {
        "name": dataset.name,
        "source": dataset.source,
        "conversations": len(dataset),
        "turns": dataset.n_turns,
        "decision_points": len(dp),
        "speak_points": int(dp.speak.sum()),
        "behaviour_points": int((dp.behaviour >= 0).sum()),
        "class_counts": {c: int(n) for c, n in zip(JOINT_CLASSES, counts, strict=True)},
    }
