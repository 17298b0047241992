"""The objective (one configuration scored with the protocol's own per-fold training) and
the Optuna studies that run it, in one process or several sharing a storage."""

from __future__ import annotations

import logging
import math
import os
import re
import signal
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import optuna

from hibridge._processes import start_deaf_to_ctrl_c
from hibridge._seeds import sklearn_seed
from hibridge.data.schema import Dataset
from hibridge.errors import ConfigError, DataError
from hibridge.evaluation.splits import stratified_folds
from hibridge.features import DecisionPoints, decision_points
from hibridge.progress import ProgressCallback
from hibridge.tuning.settings import (
    PAPER_TRIALS,
    TuneSettings,
    check_storage,
    default_study_name,
    journal_path,
    open_storage,
    redact,
)
from hibridge.tuning.spaces import section_of, suggest_params, to_model_params


@dataclass
class TuningData:
    """Decision points, their folds (fixed for the whole study) and a data fingerprint."""

    dp: DecisionPoints
    folds: list[tuple[np.ndarray, np.ndarray]]
    fingerprint: str


def tuning_data(dp: DecisionPoints, settings: TuneSettings) -> TuningData:
    """Build the study's folds once (a too-small dataset fails here, before any trial)."""
    from hibridge.evaluation.protocol import dataset_fingerprint

    if len(dp) == 0 or not (dp.behaviour >= 0).any():
        raise DataError("no decision point has a robot behaviour label: nothing to tune on")
    folds = stratified_folds(dp.behaviour, dp.conversation_id, settings.n_folds,
                             settings.seed, settings.unit)  # type: ignore[arg-type]
    return TuningData(dp, folds, dataset_fingerprint(dp))


def fold_score(data: TuningData, settings: TuneSettings, fold: int, params: Mapping[str, Any],
               progress: ProgressCallback | None = None) -> float:
    """Train ``settings.model`` with ``params`` on one fold exactly as ``hibridge evaluate``
    does and return its validation metric (Hit@1, or balanced accuracy for the gate);
    ``progress`` gets the fit's epochs as :data:`TRAINING_TASK`."""
    from hibridge.evaluation.protocol import ProtocolSettings, _run_task, _tasks_for_fold

    params = {**dict(settings.base), **dict(params)}
    if settings.max_epochs is not None:
        params["max_epochs"] = settings.max_epochs
    model = settings.model
    proto = ProtocolSettings(baselines=(), n_folds=settings.n_folds, unit=settings.unit,
                             seed=settings.seed, val_fraction=settings.val_fraction,
                             preset=settings.preset)
    train, test = data.folds[fold]
    (task,) = _tasks_for_fold(data.dp, fold, train, test, proto, [model], params=params)
    if progress is not None:  # every member's epochs under one name: one bar, not 5 per fold
        task.fit_progress = lambda _task, done, total: progress(TRAINING_TASK, done, total)
    entry = _run_task(task)
    return float(entry.metrics[metric_key(task.estimator)])


def metric_key(estimator: Any) -> str:
    """The metric a tuning trial maximises: balanced accuracy for a gate, else Hit@1."""
    return "balanced_accuracy" if estimator.hibridge_tags().task == "gate" else "hit@1"


def metric_name(model: str) -> str:
    from hibridge.estimators import make_estimator

    return "balanced accuracy" if metric_key(make_estimator(model)) == "balanced_accuracy" \
        else "Hit@1"


#: The progress task of the running trial's folds (one trial of 10 folds can take minutes).
FOLDS_TASK = "folds of this trial"
#: ... and of the running fold's training (each member's epochs in turn).
TRAINING_TASK = "training this fold"


def make_objective(data: TuningData, settings: TuneSettings,
                   progress: ProgressCallback | None = None) -> Callable[[optuna.Trial], float]:
    """The Optuna objective: mean metric over the folds, reported after each fold so the
    pruner can stop a trial early (and to ``progress`` as :data:`FOLDS_TASK`, restarting at 0
    with each trial)."""
    report = progress or (lambda task, done, total: None)

    def objective(trial: optuna.Trial) -> float:
        params = suggest_params(trial, settings.model, pinned=dict(settings.base))
        scores: list[float] = []
        report(FOLDS_TASK, 0, len(data.folds))
        for k in range(len(data.folds)):
            s = fold_score(data, settings, k, params, progress)
            report(FOLDS_TASK, k + 1, len(data.folds))
            scores.append(s if math.isfinite(s) else 0.0)
            trial.set_user_attr("fold_scores", scores)
            mean = float(np.mean(scores))
            trial.report(mean, k)
            if k < len(data.folds) - 1 and trial.should_prune():
                raise optuna.TrialPruned(f"pruned after fold {k + 1}: mean {mean:.4f}")
        return float(np.mean(scores))

    return objective


def make_sampler(seed: int) -> optuna.samplers.TPESampler:
    """Seeded TPE; its RandomState takes seeds below 2**32, and a study's are derived (seed +
    1000 x the trials before + worker, fold seeds in ``evaluate --tune``)."""
    return optuna.samplers.TPESampler(seed=sklearn_seed(seed))


def make_pruner() -> optuna.pruners.MedianPruner:
    """Median pruning once 5 trials finished, from the second fold on."""
    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1)


# -- studies -----------------------------------------------------------------------------------


class _Stopped(Exception):
    """Raised in a worker's trial once the parent asked it to stop (SIGTERM): Optuna records
    the trial as FAIL, so it does not stay RUNNING in the study."""


class _InterruptedTrialFilter(logging.Filter):
    """Drops Optuna's report of a trial stopped by Ctrl-C or by the parent stopping its
    worker: its "failed with parameters" warning carries the exception's traceback, and its
    "failed with value None" line follows. The interruption is reported once, by the caller
    (the CLI's ``interrupted`` line); a trial failing with an ordinary exception is still
    logged as Optuna logs it."""

    _FAILED = re.compile(r"Trial (\d+) failed with parameters")
    _VALUE = re.compile(r"Trial (\d+) failed with value ")

    def __init__(self) -> None:
        super().__init__()
        self._interrupted: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        message = str(record.msg)
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, (KeyboardInterrupt, _Stopped)):
            m = self._FAILED.match(message)
            if m:
                self._interrupted.add(m.group(1))
            return False
        m = self._VALUE.match(message)
        if m and m.group(1) in self._interrupted:
            self._interrupted.discard(m.group(1))
            return False
        return True


#: Optuna's logger that reports finished and failed trials (records are filtered where they
#: are made, so every handler -- Optuna's own stderr one or a user's -- sees the same).
_TRIAL_LOGGERS = ("optuna.study._optimize", "optuna")


def quiet_optuna() -> None:
    """Optuna logs warnings only, and not the traceback of a trial interrupted by Ctrl-C."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for name in _TRIAL_LOGGERS:
        log = logging.getLogger(name)
        if not any(isinstance(f, _InterruptedTrialFilter) for f in log.filters):
            log.addFilter(_InterruptedTrialFilter())



_IDENTITY_ATTR = "hibridge_settings"
_DATA_ATTR = "hibridge_data"
_CODE_ATTR = "hibridge_code"


#: The ``tune`` option that sets each key of :meth:`TuneSettings.identity`.
_OPTION = {"model": "--model", "n_folds": "--folds", "unit": "--split", "seed": "--seed",
           "max_epochs": "--max-epochs", "preset": "--preset", "base": "--params/--set",
           "val_fraction": "the validation fraction"}


def _setting(key: str, value: Any) -> str:
    """A setting of a study as the user gave it (``--set n_members=1``, no --max-epochs)."""
    if key == "base":
        return ", ".join(f"{k}={v}" for k, v in sorted(dict(value).items())) if value \
            else "none"
    if key == "max_epochs" and value is None:
        return "none (the model's default)"
    return str(value) if isinstance(value, (int, float)) else repr(value)


def _create_or_load(settings: TuneSettings, storage: optuna.storages.BaseStorage | None,
                    study_name: str, join: bool, fingerprint: str, sampler_seed: int,
                    where: str) -> optuna.Study:
    from hibridge.evaluation.protocol import code_fingerprint

    sampler, pruner = make_sampler(sampler_seed), make_pruner()
    if join:
        try:
            study = optuna.load_study(study_name=study_name, storage=storage, sampler=sampler,
                                      pruner=pruner)
        except KeyError:
            raise ConfigError(f"--join: no study {study_name!r} in {where}; start it without "
                              "--join first (or check --study-name)") from None
        theirs = study.user_attrs.get(_IDENTITY_ATTR)
        mine = settings.identity()
        if theirs is not None and theirs != mine:
            keys = [k for k in sorted(set(mine) | set(theirs)) if theirs.get(k) != mine.get(k)]
            diff = ", ".join(f"{_OPTION.get(k, k)}: study {_setting(k, theirs.get(k))} vs "
                             f"yours {_setting(k, mine.get(k))}" for k in keys)
            options = "/".join(dict.fromkeys(_OPTION.get(k, k) for k in keys))
            raise ConfigError(f"--join: study {study_name!r} was started with other settings "
                              f"({diff}); use the same {options} or another --study-name")
        if study.user_attrs.get(_DATA_ATTR) not in (None, fingerprint):
            raise ConfigError(f"--join: study {study_name!r} was started on different data; "
                              "every worker must tune on the same file")
        code, mine_code = study.user_attrs.get(_CODE_ATTR), code_fingerprint()
        if code not in (None, mine_code):  # trials scored by two versions of a model would mix
            raise ConfigError(f"--join: study {study_name!r} was started by other hibridge "
                              f"model code ({code} vs yours {mine_code}): install the same "
                              "version on every machine, or start another --study-name")
        return study
    try:
        study = optuna.create_study(study_name=study_name, storage=storage, sampler=sampler,
                                    pruner=pruner, direction="maximize")
    except optuna.exceptions.DuplicatedStudyError:
        raise ConfigError(f"study {study_name!r} already exists in {where}: pass --join to add "
                          "trials to it, or choose another --study-name") from None
    study.set_user_attr(_IDENTITY_ATTR, settings.identity())
    study.set_user_attr(_DATA_ATTR, fingerprint)
    study.set_user_attr(_CODE_ATTR, code_fingerprint())
    return study


#: The user attribute a worker of one ``run_study`` marks its trials with: the parent counts
#: what it added from the study itself (a shared counter's semaphore, unpickled by a worker
#: still starting when Ctrl-C ended the parent, was a traceback).
_RUN_ATTR = "hibridge_run"


def _save_points(dp: DecisionPoints, path: Path) -> None:
    """The decision points a worker reads (:func:`_load_points`). Handing them to
    ``Process`` instead made each ``start`` wait until that worker had imported hibridge and
    read them from the pipe, so the workers started one after another and a Ctrl-C waited
    for the last."""
    np.savez(path, X=dp.X, speak=dp.speak, behaviour=dp.behaviour,
             conversation_id=np.asarray(dp.conversation_id, dtype=str),
             after_turn=dp.after_turn)


def _load_points(path: str) -> DecisionPoints:
    with np.load(path, allow_pickle=False) as z:
        return DecisionPoints(z["X"], z["speak"], z["behaviour"],
                              z["conversation_id"].astype(object), z["after_turn"])


def _worker(points: str, settings: TuneSettings, spec: str, study_name: str,
            n_trials: int, sampler_seed: int, run: str) -> None:
    """One local worker process: join the shared study and run its share of trials on the
    decision points saved at ``points``, each trial marked with ``run``. It is deaf to Ctrl-C
    (the parent started it with SIGINT blocked, so not even an import is interrupted with a
    traceback); SIGTERM stops it with exit code :data:`_STOPPED_EXIT`. Before it touches the
    study, that is at once; from then on SIGTERM only sets a flag, never ending the process
    inside a storage write (the journal's lock would stay taken and the trial RUNNING): the
    running trial raises :class:`_Stopped` at its next epoch or fold, outside any storage
    call, so Optuna records it as FAIL, and no trial is started after it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (it started with SIGINT blocked)
    may_exit = [True]
    stopping = [False]

    def on_term(_signum: int, _frame: Any) -> None:
        if may_exit[0]:
            os._exit(_STOPPED_EXIT)
        stopping[0] = True

    def check(_task: str, _done: int, _total: int) -> None:
        if stopping[0]:
            raise _Stopped

    signal.signal(signal.SIGTERM, on_term)
    try:
        quiet_optuna()
        data = tuning_data(_load_points(points), settings)
        may_exit[0] = False  # the study's storage from here on
        study = _create_or_load(settings, open_storage(spec), study_name, True,
                                data.fingerprint, sampler_seed, spec)
        check("", 0, 0)
        objective = make_objective(data, settings, check)

        def marked(trial: optuna.Trial) -> float:
            trial.set_user_attr(_RUN_ATTR, run)
            check("", 0, 0)
            return objective(trial)

        def stop_if_asked(st: optuna.Study, _t: optuna.trial.FrozenTrial) -> None:
            if stopping[0]:  # (asked while Optuna was storing the trial's result)
                st.stop()

        study.optimize(marked, n_trials=n_trials, callbacks=[stop_if_asked])
    except (KeyboardInterrupt, _Stopped):
        sys.exit(_STOPPED_EXIT)
    if stopping[0]:
        sys.exit(_STOPPED_EXIT)


#: A tuning worker's exit code when SIGTERM stopped it (128 + SIGTERM, as a shell reports
#: it): a worker stopped by anyone but its parent is reported as failed.
_STOPPED_EXIT = 143
#: Seconds the parent waits for stopped workers to fail their running trials (one epoch, or
#: one fold of a model trained without epochs) before it kills them.
_STOP_WAIT = 15.0


def _stop_workers(procs: Sequence[Any], study: optuna.Study, run: str, spec: str,
                  report: ProgressCallback) -> None:
    """Stop ``procs`` (SIGTERM, then SIGKILL after :data:`_STOP_WAIT`; ``report`` gets them
    as they end) and mark a trial of ``run`` still RUNNING as FAIL, unless a worker may hold
    the journal's lock (its file is there; writing would wait for Optuna's grace period)."""
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + _STOP_WAIT
    report(STOPPING_TASK, 0, len(procs))
    for k, p in enumerate(procs, start=1):
        p.join(max(0.0, deadline - time.monotonic()))
        report(STOPPING_TASK, k, len(procs))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join()
    journal = journal_path(spec)
    if journal is not None and journal.with_name(journal.name + ".lock").exists():
        return
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if t.user_attrs.get(_RUN_ATTR) == run:
            study.tell(t.number, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)


#: The progress task of the workers being stopped after Ctrl-C (each ends its trial first).
STOPPING_TASK = "stopping the tuning workers"


def _added_by(study: optuna.Study, run: str) -> int:
    """Trials of ``run`` (its workers' mark) that finished, however they ended."""
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
              optuna.trial.TrialState.FAIL)
    return sum(1 for t in study.get_trials(deepcopy=False, states=states)
               if t.user_attrs.get(_RUN_ATTR) == run)


@dataclass
class TrialRow:
    number: int
    state: str
    value: float | None
    seconds: float | None
    params: dict[str, Any]
    fold_scores: list[float] = field(default_factory=list)


@dataclass
class TuneResult:
    """The outcome of a (possibly shared) study."""

    settings: TuneSettings
    study_name: str
    storage: str
    best_value: float
    best_number: int
    best_params: dict[str, Any]
    trials: list[TrialRow]
    added: int
    seconds: float

    @property
    def seconds_per_trial(self) -> float:
        return self.seconds / self.added if self.added else float("nan")

    def sections(self) -> dict[str, dict[str, Any]]:
        """BEST.yaml content: ``{section: params}`` in the ``load_params`` format."""
        # the epoch cap the scores were measured under travels with them, or train and
        # evaluate would fit another model than the trial that reached the stated score
        # and so do the base values the trials were trained with (``tune --params/--set``)
        cap = {} if self.settings.max_epochs is None else {"max_epochs":
                                                             self.settings.max_epochs}
        return {section_of(self.settings.model): {**dict(self.settings.base), **cap,
                                                  **dict(self.best_params)}}

    def top(self, n: int = 10) -> list[TrialRow]:
        done = [t for t in self.trials if t.state == "COMPLETE" and t.value is not None]
        return sorted(done, key=lambda t: (-float(t.value), t.number))[:n]  # type: ignore[arg-type]


def _trial_params(model: str, drawn: Mapping[str, Any], base: Mapping[str, Any]
                  ) -> dict[str, Any]:
    """What a trial trained with: its drawn values and the keys ``tune --set`` pinned (which
    Optuna never stored). A trial of a study made by other code, whose draws this space cannot
    replay, is shown as drawn."""
    try:
        return suggest_params(optuna.trial.FixedTrial(dict(drawn)), model, pinned=base)
    except (ValueError, KeyError):
        return to_model_params(model, drawn)


def _rows(study: optuna.Study, model: str, base: Mapping[str, Any]) -> list[TrialRow]:
    out = []
    for t in study.get_trials(deepcopy=False):
        secs = (t.datetime_complete - t.datetime_start).total_seconds() \
            if t.datetime_complete and t.datetime_start else None
        # a pruned trial's last report is its value; a running one's is a partial mean
        # (folds still to come), so it has none yet
        pruned = t.state == optuna.trial.TrialState.PRUNED
        value = t.value if t.value is not None else (
            t.intermediate_values[max(t.intermediate_values)]
            if pruned and t.intermediate_values else None)
        out.append(TrialRow(t.number, t.state.name, value, secs,
                            _trial_params(model, t.params, base),
                            list(t.user_attrs.get("fold_scores", []))))
    return out


def run_study(data: Dataset | DecisionPoints, settings: TuneSettings, n_trials: int = PAPER_TRIALS,
              *, storage: str | None = None, study_name: str | None = None, join: bool = False,
              workers: int = 1, progress: ProgressCallback | None = None) -> TuneResult:
    """Add ``n_trials`` trials to a study of ``settings.model`` and return its best result.

    ``storage``: see :func:`check_storage`. ``workers > 1`` spawns that many local processes
    sharing the (journal or RDB) study, each running its share of ``n_trials``. ``join`` adds
    trials to an existing study (started by another process or machine with the same
    settings). Per-process sampler seeds are ``seed + 1000 * (trials already in the study) +
    worker``, so a fresh single-process study is reproducible and parallel workers do not draw
    the same configurations."""
    if n_trials < 1:
        raise ConfigError(f"trials must be >= 1, got {n_trials}")
    spec = check_storage(storage, workers, join)
    name = study_name or default_study_name(settings.model)
    report = progress or (lambda task, done, total: None)
    quiet_optuna()  # library code never prints
    dp = data if isinstance(data, DecisionPoints) else decision_points(data)
    prepared = tuning_data(dp, settings)
    where = redact(spec) if spec else "memory"
    st = open_storage(spec)
    t0 = time.perf_counter()
    if join:
        probe = _create_or_load(settings, st, name, True, prepared.fingerprint, settings.seed,
                                where)
    else:
        probe = _create_or_load(settings, st, name, False, prepared.fingerprint,
                                settings.seed, where)
    start = len(probe.get_trials(deepcopy=False))
    base_seed = settings.seed + 1000 * start
    report("trials", 0, n_trials)
    if workers == 1:
        study = probe if start == 0 else _create_or_load(
            settings, st, name, True, prepared.fingerprint, base_seed, where)
        done = [0]

        def on_trial(_s: optuna.Study, _t: optuna.trial.FrozenTrial) -> None:
            done[0] += 1
            report("trials", done[0], n_trials)

        study.optimize(make_objective(prepared, settings, report), n_trials=n_trials,
                       callbacks=[on_trial])
    else:
        assert spec is not None
        shares = [n_trials // workers + (1 if i < n_trials % workers else 0)
                  for i in range(workers)]
        ctx = get_context("spawn")
        run = uuid.uuid4().hex
        tmp = tempfile.TemporaryDirectory(prefix="hibridge-tune-")
        points = Path(tmp.name) / "points.npz"
        _save_points(dp, points)
        procs = [ctx.Process(target=_worker, args=(str(points), settings, spec, name, k,
                                                   base_seed + i, run), daemon=False)
                 for i, k in enumerate(shares) if k > 0]

        def spawned() -> list[Any]:  # a Ctrl-C may land inside a start (another thread
            return [p for p in procs if p.pid is not None]  # takes it): a pid, a process

        try:
            start_deaf_to_ctrl_c(procs)  # its Ctrl-C is handled below
            while any(p.is_alive() for p in procs):
                report("trials", min(n_trials, _added_by(probe, run)), n_trials)
                time.sleep(0.5)
        except KeyboardInterrupt:  # the workers stop too: their finished trials are stored,
            _stop_workers(spawned(), probe, run, spec, report)  # their running ones FAIL
            raise
        finally:
            for p in spawned():
                p.join()
            tmp.cleanup()
        bad = [p.exitcode for p in procs if p.exitcode != 0]
        if bad:
            raise ConfigError(f"{len(bad)} of {len(procs)} tuning workers failed (exit codes "
                              f"{bad}); run with --workers 1 to see the error")
        study = probe
        done = [_added_by(study, run)]
        report("trials", min(n_trials, done[0]), n_trials)
    seconds = time.perf_counter() - t0
    rows = _rows(study, settings.model, dict(settings.base))
    complete = [t for t in rows if t.state == "COMPLETE"]
    if not complete:
        raise ConfigError(f"study {name!r} has no completed trial (all pruned or failed); run "
                          "more trials")
    best = study.best_trial
    return TuneResult(settings=settings, study_name=name, storage=where,
                      best_value=float(best.value),  # type: ignore[arg-type]
                      best_number=best.number,
                      best_params=_trial_params(settings.model, best.params,
                                                dict(settings.base)),
                      trials=rows, added=done[0], seconds=seconds)
