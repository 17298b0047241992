"""The offline evaluation protocol (paper Sec. 5.3-5.5) as one resumable job.

For every fold of a stratified k-fold split over all decision points (grouped by conversation by
default, by turn to reproduce the paper), and inside it an 80/20 train/validation split:

1. a ``Standardizer`` is fitted on the fold's training rows only;
2. the speak gate is trained on every training point and scored on the fold's test points;
3. every proposed model (structure x inference) and every baseline is trained on the training
   points that carry a behaviour label and scored on the test points that do;
4. each finished (fold, model) is checkpointed at once, so a crashed or interrupted run
   resumes from its finished work (``Checkpoints`` refuses to mix different settings); a
   finished run asked for one more model or baseline computes only that model's folds.

Then the per-fold numbers, the end-to-end figure (gate + model), the statistics of Sec. 5.4
and the report are computed from the checkpoints. Work runs in a pool of worker processes
(one torch thread each) when ``workers > 1``.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import multiprocessing
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from hibridge.data.schema import Dataset
from hibridge.errors import ConfigError, DataError
from hibridge.estimators.frames import DecisionBatch
from hibridge.evaluation import metrics as M
from hibridge.evaluation.names import GATE, INFERENCES, OFFLINE_BASELINES, proposed_name
from hibridge.evaluation.results import (
    MODEL_SET_SETTINGS,
    CheckpointEntry,
    Checkpoints,
    Predictions,
    Results,
    save_results,
)
from hibridge.evaluation.splits import fold_summary, stratified_folds
from hibridge.features import DecisionPoints, decision_points
from hibridge.models.params import DEFAULT_PRESET, PRESETS
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import GATE_CLASSES, JOINT_CLASSES, STRUCTURES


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
    #: hyperparameter defaults: ``ours`` (selected across datasets) or ``paper``
    preset: str = DEFAULT_PRESET
    #: Optuna trials per (fold, tunable model), run on the fold's training part only
    tune: int = 0
    #: grouped inner folds of that study
    tune_folds: int = 3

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
        from hibridge.estimators import baseline_names

        known = baseline_names()
        for b in self.baselines:
            if b not in known:
                raise ConfigError(f"unknown baseline {b!r}; choose from {', '.join(known)}")
        if self.workers < 1:
            raise ConfigError("workers must be >= 1")
        if self.tune < 0 or self.tune_folds < 2:
            raise ConfigError("tune must be >= 0 trials and tune_folds >= 2")
        if self.preset not in PRESETS:
            raise ConfigError(f"unknown preset {self.preset!r}; choose one of "
                              f"{', '.join(PRESETS)}")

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
        if self.tune:
            out.append(f"hyperparameters tuned inside each training fold ({self.tune} Optuna "
                       f"trials, {self.tune_folds} grouped inner folds); the paper tuned once "
                       "on the whole data")
        if self.preset != "paper":
            out.append(f"default hyperparameters: preset {self.preset!r} (selected across "
                       "several datasets, see the README); --preset paper uses the paper's "
                       "Appendix tables")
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


def dataset_fingerprint(dp: DecisionPoints) -> str:
    """Hash of the decision points, so a resume on different data is refused."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(dp.X).tobytes())
    h.update(dp.speak.tobytes())
    h.update(dp.behaviour.tobytes())
    h.update("\x00".join(map(str, dp.conversation_id)).encode())
    return h.hexdigest()[:16]


#: Packages whose code does not change what a model predicts (explanations, the CLI's
#: rendering, the live loop and its service), left out of :func:`code_fingerprint`.
_NOT_MODEL_CODE = ("explain", "commands", "runtime")
#: Single files likewise left out: the report and the axis limits it shares with the
#: explanations' plots render stored results (``hibridge report`` redraws them without
#: retraining), so a new plot must not make a resume start afresh.
_NOT_MODEL_FILES = ("evaluation/report.py", "_plotting.py")


@functools.cache
def code_fingerprint() -> str:
    """Hash of the code that trains and scores a model (every hibridge source file but
    :data:`_NOT_MODEL_CODE` and :data:`_NOT_MODEL_FILES`), so a resume after an upgrade or a
    local change to a model, a feature or a metric is refused instead of mixing folds
    computed by two versions. Computed once per process: the code a process runs is the code
    it loaded."""
    return source_fingerprint(Path(__file__).resolve().parents[1])


def source_fingerprint(src: Path) -> str:
    """:func:`code_fingerprint` of the package tree at ``src`` (12 hex digits)."""
    h = hashlib.sha256()
    for p in sorted(src.rglob("*.py")):
        rel = p.relative_to(src)
        if rel.parts[0] in _NOT_MODEL_CODE or rel.as_posix() in _NOT_MODEL_FILES:
            continue
        h.update(str(rel).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


# -- one unit of work --------------------------------------------------------------------------


@dataclass
class _Task:
    """One (fold, model): an unfitted estimator and its raw training and test rows."""

    fold: int
    model: str
    estimator: Any
    X_train: DecisionBatch
    y_train: np.ndarray
    X_test: DecisionBatch
    y_test: np.ndarray
    test_rows: np.ndarray       # indices into the whole dataset
    #: inner study (``settings.tune`` > 0): the fold's training points and its settings
    tune_points: DecisionPoints | None = None
    tune_settings: Any = None
    tune_trials: int = 0
    #: where the inner study reports its trials: the run's callback (in process) or a queue
    #: the parent drains (a worker process); None reports nothing
    progress: Any = None
    #: where the fit reports its epochs (a tuning trial's fold, in process); None: nowhere
    fit_progress: Any = None


def _inner_progress(task: _Task) -> ProgressCallback | None:
    sink = task.progress
    if sink is None:
        return None
    prefix = f"fold {task.fold + 1} {task.model}: tuning"  # + "trials" or the trial's folds
    if hasattr(sink, "put"):
        return lambda inner, done, total: sink.put((f"{prefix} {inner}", done, total))
    return _named(sink, prefix, sep=" ")


def _named(report: ProgressCallback, prefix: str, sep: str = ": ") -> ProgressCallback:
    """``report`` with every task name prefixed (``fold 2/10 gate: train gate``), keeping the
    callback's ``detail`` (the epoch's validation metric) under the same names."""
    def named(task: str, done: int, total: int) -> None:
        report(f"{prefix}{sep}{task}", done, total)

    detail = getattr(report, "detail", None)
    if detail is not None:
        named.detail = (  # type: ignore[attr-defined]
            lambda task, text: detail(f"{prefix}{sep}{task}", text))
    return named


def _drain(queue: Any, report: ProgressCallback) -> None:
    """Pass the workers' queued progress events on to the run's callback."""
    import queue as queues

    while queue is not None:
        try:
            report(*queue.get_nowait())
        except queues.Empty:
            return


def _tune(task: _Task) -> dict[str, Any]:
    """An Optuna study on the fold's training points only (grouped inner folds); the best
    parameters are set on the task's estimator."""
    from hibridge.tuning import run_study

    res = run_study(task.tune_points, task.tune_settings, task.tune_trials,
                    progress=_inner_progress(task))
    task.estimator.set_params(**res.best_params)
    return {"params": res.best_params, "value": res.best_value, "trials": res.added}


def _run_task(task: _Task) -> CheckpointEntry:
    """(Tune,) train and score one model on one fold (runs in a worker process)."""
    from hibridge.estimators import fit_and_score

    info = {"tuned": _tune(task)} if task.tune_trials > 0 else {}
    result = fit_and_score(task.estimator, task.X_train, task.y_train, task.X_test,
                           task.y_test, progress=task.fit_progress)
    return CheckpointEntry(task.model, task.fold, result.metrics, result.seconds,
                           rows=task.test_rows, arrays=result.arrays,
                           threshold=result.threshold, info=info)


# -- the protocol ------------------------------------------------------------------------------


def build_estimator(settings: ProtocolSettings, model: str, fold: int,
                    params: Mapping[str, Any] | None = None) -> Any:
    """The unfitted estimator of ``model`` for ``fold``: the run's preset, seed, split unit,
    validation fraction and the params-file sections that apply to it (or ``params``)."""
    from hibridge.estimators import hyperparameters_for, make_estimator

    hyper = dict(hyperparameters_for(model, settings.params) if params is None else params)
    est = make_estimator(model, **hyper)
    given = est.get_params(deep=False)
    common = {"seed": settings.seed * 1000 + fold, "val_unit": settings.unit,
              "preset": settings.preset, "n_threads": 1}
    if settings.val_fraction != 0.2:
        common["val_fraction"] = settings.val_fraction
    est.set_params(**{k: v for k, v in common.items() if k in given and k not in hyper})
    return est


def resolved_hyperparameters(settings: ProtocolSettings) -> dict[str, Any]:
    """Every model's hyperparameters as its fit will resolve them (the preset's values and the
    params file's), so a checkpoint made under another version of a preset is never resumed."""
    out: dict[str, Any] = {}
    for model in settings.models:
        est = build_estimator(settings, model, 0)
        resolved = getattr(est, "resolved_params", None)
        params = resolved() if resolved else est.get_params(deep=False)
        out[model] = {k: v for k, v in sorted(params.items()) if k not in ("seed", "n_threads")}
    return out


def _tasks_for_fold(dp: DecisionPoints, fold: int, train: np.ndarray, test: np.ndarray,
                    settings: ProtocolSettings, todo: Sequence[str],
                    dataset: Dataset | None = None,
                    params: Mapping[str, Any] | None = None) -> list[_Task]:
    """Tasks of one fold. The gate trains on every training point; behaviour models on the
    ones with a behaviour label; a model that reads the text gets the dataset."""
    out = []
    for model in todo:
        est = build_estimator(settings, model, fold, params)
        tags = est.hibridge_tags()
        ds = dataset if tags.needs_text else None
        if tags.task == "gate":
            tr, te = train, test
            labels = np.asarray([GATE_CLASSES[int(v)] for v in dp.speak], dtype=object)
        else:
            tr, te = train[dp.behaviour[train] >= 0], test[dp.behaviour[test] >= 0]
            labels = np.asarray([JOINT_CLASSES[b] if b >= 0 else "" for b in dp.behaviour],
                                dtype=object)
        tune: dict[str, Any] = {}
        if settings.tune > 0:
            from hibridge.estimators import hyperparameters_for
            from hibridge.tuning import SEARCH_SPACES, TuneSettings, base_params

            if model in SEARCH_SPACES:
                # the inner trials train the model this run scores (its params file's
                # section), only the searched keys replaced
                base = base_params(model, hyperparameters_for(model, settings.params)
                                   if params is None else params, {})
                tune = {"tune_points": dp.subset(train), "tune_trials": settings.tune,
                        "tune_settings": TuneSettings(model, n_folds=settings.tune_folds,
                                                      unit=settings.unit,
                                                      seed=settings.seed * 1000 + fold,
                                                      val_fraction=settings.val_fraction,
                                                      preset=settings.preset, base=base)}
        out.append(_Task(fold=fold, model=model, estimator=est, **tune,
                         X_train=DecisionBatch(dp.X[tr], dp.conversation_id[tr],
                                               dp.after_turn[tr], ds),
                         y_train=labels[tr],
                         X_test=DecisionBatch(dp.X[te], dp.conversation_id[te],
                                              dp.after_turn[te], ds),
                         y_test=labels[te], test_rows=te))
    return out


def _check_inner_folds(dp: DecisionPoints, folds: Sequence[tuple[np.ndarray, np.ndarray]],
                       settings: ProtocolSettings) -> None:
    """Refuse ``--tune`` before anything is written when an outer fold's training part cannot
    fill the inner study's folds (their number is ``tune_folds``, not ``--folds``)."""
    for k, (train, _) in enumerate(folds):
        try:
            stratified_folds(dp.behaviour[train], dp.conversation_id[train],
                             settings.tune_folds, settings.seed,
                             settings.unit)  # type: ignore[arg-type]
        except DataError as e:
            raise DataError(f"--tune: the training part of outer fold {k + 1} cannot hold the "
                            f"inner study's {settings.tune_folds} {settings.unit}-grouped folds "
                            f"({e}); tune on more conversations, or use --split turn") from None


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
    if settings.tune > 0:
        _check_inner_folds(dp, folds, settings)
    shared = {k: v for k, v in settings.identity().items() if k not in MODEL_SET_SETTINGS}
    store = Checkpoints(out, shared | {"data": dataset_fingerprint(dp), "code": code_fingerprint()},
                        models=resolved_hyperparameters(settings))

    models = settings.models
    total = len(folds) * len(models)
    pending = {(f, m) for f in range(len(folds)) for m in models if not store.done(f, m)}
    done_count = total - len(pending)
    report("protocol", done_count, total)

    use_pool = settings.workers > 1 and len(pending) > 1
    manager, events = None, None
    if use_pool:
        from hibridge._processes import quiet_interrupt

        ctx = get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=settings.workers, mp_context=ctx,
                                   initializer=quiet_interrupt)
        if settings.tune > 0 and progress is not None:  # inner studies report through it
            manager = ctx.Manager()
            events = manager.Queue()

    def finish(running: set[Future], until: int) -> set[Future]:
        """Save finished tasks until at most ``until`` run, passing progress on meanwhile."""
        nonlocal done_count
        while len(running) > until:
            finished, running = wait(running, timeout=0.5 if events is not None else 1.0,
                                     return_when=FIRST_COMPLETED)
            _drain(events, report)
            for fut in finished:
                store.save(fut.result())
                done_count += 1
            # also when nothing finished: a log (stderr not a terminal) then gets a line with
            # the elapsed time every few seconds, not only when a model is done (that could
            # take minutes)
            report("protocol", done_count, total)
        return running

    try:
        running: set[Future] = set()
        for fold, (train, test) in enumerate(folds):
            todo = [m for m in models if (fold, m) in pending]
            if not todo:
                continue
            for task in _tasks_for_fold(dp, fold, train, test, settings, todo, dataset):
                if task.tune_trials > 0 and progress is not None:
                    task.progress = events if use_pool else report
                if use_pool:
                    running = finish(running, 2 * settings.workers - 1)
                    running.add(pool.submit(_run_task, task))
                else:
                    name = f"fold {fold + 1}/{len(folds)} {task.model}"
                    report(name, 0, 1)
                    if progress is not None and task.fit_progress is None:  # its epochs
                        task.fit_progress = _named(report, name)
                    store.save(_run_task(task))
                    report(f"fold {fold + 1}/{len(folds)} {task.model}", 1, 1)
                    done_count += 1
                    report("protocol", done_count, total)
        running = finish(running, 0)
    except KeyboardInterrupt:  # the finished (fold, model) pairs are checkpointed already
        if use_pool:
            for proc in multiprocessing.active_children():
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            use_pool = False
        raise
    finally:
        if use_pool:
            pool.shutdown(wait=True, cancel_futures=True)
        if manager is not None:
            with contextlib.suppress(OSError, EOFError):  # ended with the pool on Ctrl-C
                manager.shutdown()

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
                      folds=fold_summary(folds, dp.behaviour, dp.conversation_id),
                      code=str(store.settings.get("code", "")))
    seconds: dict[str, float] = {}
    for entry in store.entries():
        if entry.model not in settings.models or entry.fold >= len(folds):
            continue
        results.add(entry.model, entry.fold, entry.metrics)
        if entry.info.get("tuned"):
            results.tuned.setdefault(entry.model, {})[str(entry.fold)] = entry.info["tuned"]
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
