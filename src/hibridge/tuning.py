"""Hyperparameter optimisation with Optuna (paper Sec. 5.3 "Hyperparameter Optimisation").

The paper ran 75 Optuna trials per model and kept the configuration with the best average
validation accuracy over 10-fold cross-validation. Here one trial = one configuration scored
with the evaluation protocol's own per-fold training (:mod:`hibridge.evaluation.protocol`: a
stratified fold split, an 80/20 train/validation split inside each fold for early stopping, a
``Standardizer`` fitted on the fold's training rows only), scored on the fold's held-out part:
Hit@1 over the 10 joint classes for behaviour models (the paper's "validation accuracy"),
balanced accuracy for the speak gate. After each fold the running mean is reported to Optuna
(``trial.report``) and a ``MedianPruner`` may stop an unpromising trial. The sampler is TPE with
a seed, so a single-process study is reproducible (same seed, same trials, same values).

Search spaces (every paper best value of the Appendix tables lies inside its range):

=================  ==============================  =========================  ==================
model family       hyperparameter (params key)     range                      paper best values
=================  ==============================  =========================  ==================
gate               hidden_layers                   int 1..3                   1
gate               hidden_units                    25..100 step 25            75
gate               dropout                         0.0..0.7 step 0.1          0.2
gate               weight_decay (L2)               {1e-5,1e-4,1e-3,1e-2,1e-1}  0.1
gate               aug_copies                      int 0..5                   3
gate               aug_noise                       0.0..0.1 step 0.01         0.05
deterministic      hidden_layers                   int 1..3                   1
deterministic      hidden_units                    25..100 step 25            25, 50
deterministic      dropout                         0.0..0.7 step 0.1          0.6, 0.4
deterministic      weight_decay (L2)               {1e-5,1e-4,1e-3,1e-2,1e-1}  0.1, 1e-4
deterministic      class_weighted                  {False, True}              False
deterministic      ce_weight                       {0.25, 0.5, 0.75, 1.0}     0.5
deterministic      max_class_weight (if weighted)  1.0..5.0 step 0.5          2.0
deterministic      aug_copies                      int 0..5                   3
deterministic      aug_noise                       0.0..0.1 step 0.01         0.05, 0.02
deterministic      lambda_h                        0.0..10.0 step 0.5         0
bayesian           hidden_layers                   int 1..3                   1, 2
bayesian           hidden_units                    25..100 step 25            50, 75, 25
bayesian           dropout                         0.0..0.7 step 0.1          0.6, 0.2, 0.4
bayesian           lr                              log 5e-5..1e-2             1e-3, 1e-4, 2e-4
bayesian           prior_std_weight                0.5..6.0 step 0.5          4, 3
bayesian           prior_std_bias                  0.5..6.0 step 0.5          2, 5
bayesian           aug_copies                      int 0..5                   2, 3
bayesian           aug_noise                       0.0..0.1 step 0.01         0.04
bayesian           ce_weight                       {0.25, 0.5, 0.75, 1.0}     1.0, 0.5
bayesian           lambda_h                        0.0..10.0 step 0.5         4, 8
gillet             batch_size                      {32, 64, 128}              64
gillet             replications                    int 0..4                   2
gillet             noise                           0.0..0.6 step 0.1          0.4
gillet             {addressee,act}_message         {8-16, 16-32, 8-16-32}     8-16
gillet             {addressee,act}_node            {8-16-4, 16-16-4, 8-8-4}   8-16-4
gillet             {addressee,act}_second_layer    {False, True}              True / False
gillet             ..._message2 (if second)        {8-16, 16-32}              8-16
gillet             ..._node2 (if second)           {4-2, 8-2, 8-4}            4-2
gillet             {addressee,act}_dropout         0.0..0.6 step 0.1          0.5 / 0.2
gillet             {addressee,act}_lr              log 1e-4..1e-2             4e-4 / 8e-4
=================  ==============================  =========================  ==================

The deterministic learning rate is not tuned (the paper does not list it); Gillet's loss
(cross-entropy) and "use decision threshold" (False) are fixed, as in the paper's best settings
and our implementation. Unlisted keys keep their defaults (``hibridge.models.params``).

Storage (DESIGN.md "Scale"): in memory by default (one process); ``journal:PATH`` is an
``optuna.storages.JournalStorage`` over a ``JournalFileBackend`` file that several processes on
one machine share; any RDB URL (``postgresql://user:pass@host/db``) serves many machines.
SQLite is refused for parallel workers: concurrent writers lock the file and trials fail.
``trials`` is the number of trials *this call* adds (split over its local workers); to spread
75 trials over 5 machines, run ``--trials 15 --join`` on each after the study exists.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml

from hibridge._atomic import atomic_write_text
from hibridge.data.schema import Dataset
from hibridge.errors import ConfigError, DataError
from hibridge.evaluation.names import GATE
from hibridge.evaluation.splits import SPLIT_UNITS, stratified_folds
from hibridge.features import DecisionPoints, decision_points
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import INFERENCES, STRUCTURES, model_name

#: Every model ``tune`` accepts: the gate, the six proposed models and Gillet et al.'s baseline
#: (the keys of ``SEARCH_SPACES``, in this order).
TUNABLE_MODELS: tuple[str, ...] = (
    (GATE,) + tuple(model_name(s, i) for i in INFERENCES for s in STRUCTURES) + ("gillet",))

#: The paper's budget (Sec. 5.3).
PAPER_TRIALS = 75
PAPER_FOLDS = 10

_UNITS = tuple(range(25, 101, 25))
_L2 = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1)
_CE_WEIGHTS = (0.25, 0.5, 0.75, 1.0)
_MESSAGES = ("8-16", "16-32", "8-16-32")
_NODES = ("8-16-4", "16-16-4", "8-8-4")
_MESSAGES2 = ("8-16", "16-32")
_NODES2 = ("4-2", "8-2", "8-4")
#: Gillet params whose Optuna value is a width string such as "8-16".
_GILLET_WIDTHS = tuple(f"{net}_{k}" for net in ("addressee", "act")
                       for k in ("message", "node", "message2", "node2"))


def check_model(model: str) -> str:
    """The model name, or a ConfigError listing the tunable ones."""
    if model not in TUNABLE_MODELS:
        raise ConfigError(f"cannot tune {model!r}; choose one of {', '.join(TUNABLE_MODELS)}")
    return model


# -- search spaces -----------------------------------------------------------------------------


def _common(trial: optuna.Trial) -> dict[str, Any]:
    return {
        "hidden_layers": trial.suggest_int("hidden_layers", 1, 3),
        "hidden_units": trial.suggest_categorical("hidden_units", _UNITS),
        "dropout": trial.suggest_float("dropout", 0.0, 0.7, step=0.1),
    }


def _augmentation(trial: optuna.Trial) -> dict[str, Any]:
    return {"aug_copies": trial.suggest_int("aug_copies", 0, 5),
            "aug_noise": trial.suggest_float("aug_noise", 0.0, 0.1, step=0.01)}


def _space_gate(trial: optuna.Trial) -> dict[str, Any]:
    return {**_common(trial), "weight_decay": trial.suggest_categorical("weight_decay", _L2),
            **_augmentation(trial)}


def _space_gillet(trial: optuna.Trial) -> dict[str, Any]:
    p = {"batch_size": trial.suggest_categorical("batch_size", (32, 64, 128)),
         "replications": trial.suggest_int("replications", 0, 4),
         "noise": trial.suggest_float("noise", 0.0, 0.6, step=0.1)}
    for net in ("addressee", "act"):
        p[f"{net}_message"] = trial.suggest_categorical(f"{net}_message", _MESSAGES)
        p[f"{net}_node"] = trial.suggest_categorical(f"{net}_node", _NODES)
        second = trial.suggest_categorical(f"{net}_second_layer", (False, True))
        p[f"{net}_second_layer"] = second
        if second:
            p[f"{net}_message2"] = trial.suggest_categorical(f"{net}_message2", _MESSAGES2)
            p[f"{net}_node2"] = trial.suggest_categorical(f"{net}_node2", _NODES2)
        p[f"{net}_dropout"] = trial.suggest_float(f"{net}_dropout", 0.0, 0.6, step=0.1)
        p[f"{net}_lr"] = trial.suggest_float(f"{net}_lr", 1e-4, 1e-2, log=True)
    return p


def _space_deterministic(trial: optuna.Trial) -> dict[str, Any]:
    p = _common(trial)
    p["weight_decay"] = trial.suggest_categorical("weight_decay", _L2)
    p["class_weighted"] = trial.suggest_categorical("class_weighted", (False, True))
    p["ce_weight"] = trial.suggest_categorical("ce_weight", _CE_WEIGHTS)
    if p["class_weighted"]:
        p["max_class_weight"] = trial.suggest_float("max_class_weight", 1.0, 5.0, step=0.5)
    p.update(_augmentation(trial))
    p["lambda_h"] = trial.suggest_float("lambda_h", 0.0, 10.0, step=0.5)
    return p


def _space_bayesian(trial: optuna.Trial) -> dict[str, Any]:
    p = _common(trial)
    p["lr"] = trial.suggest_float("lr", 5e-5, 1e-2, log=True)
    p["prior_std_weight"] = trial.suggest_float("prior_std_weight", 0.5, 6.0, step=0.5)
    p["prior_std_bias"] = trial.suggest_float("prior_std_bias", 0.5, 6.0, step=0.5)
    p["ce_weight"] = trial.suggest_categorical("ce_weight", _CE_WEIGHTS)
    p.update(_augmentation(trial))
    p["lambda_h"] = trial.suggest_float("lambda_h", 0.0, 10.0, step=0.5)
    return p


#: model name -> its search space (module docstring): the one table the tuner reads.
SEARCH_SPACES: dict[str, Callable[[optuna.Trial], dict[str, Any]]] = {
    GATE: _space_gate,
    **{model_name(s, i): (_space_bayesian if i == "bayesian" else _space_deterministic)
       for i in INFERENCES for s in STRUCTURES},
    "gillet": _space_gillet,
}


def suggest_params(trial: optuna.Trial, model: str) -> dict[str, Any]:
    """Sample one configuration of ``model``'s search space (module docstring) and return it
    as the model's own hyperparameters."""
    return to_model_params(model, SEARCH_SPACES[check_model(model)](trial))


def to_model_params(model: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """Optuna parameter values -> the model's params: Gillet width strings ("8-16") become
    lists, floats on a grid are rounded (0.30000000000000004 -> 0.3)."""
    out: dict[str, Any] = {}
    for k, v in values.items():
        if k in _GILLET_WIDTHS:
            out[k] = [int(w) for w in str(v).split("-")]
        elif isinstance(v, float):
            out[k] = float(f"{v:.12g}")
        elif isinstance(v, np.generic):
            out[k] = v.item()
        else:
            out[k] = v
    return out


def section_of(model: str) -> str:
    """The params-file section a tuned model's values belong to (``gate``, a model name such
    as ``flat-bayesian``, or ``gillet``)."""
    return check_model(model)


# -- settings and storage ----------------------------------------------------------------------


@dataclass
class TuneSettings:
    """What defines a study (stored in the study so that joining processes agree)."""

    model: str
    n_folds: int = PAPER_FOLDS
    unit: str = "conversation"
    seed: int = 0
    #: epoch cap per training run; None = the model's default (the paper's 1000)
    max_epochs: int | None = None
    val_fraction: float = 0.2
    #: the defaults the searched values are applied on (``ours`` or ``paper``)
    preset: str = "ours"

    def __post_init__(self) -> None:
        check_model(self.model)
        if self.n_folds < 2:
            raise ConfigError(f"folds must be at least 2, got {self.n_folds}")
        if self.unit not in SPLIT_UNITS:
            raise ConfigError(f"unknown split unit {self.unit!r}; choose 'conversation' or "
                              "'turn'")
        if self.max_epochs is not None and self.max_epochs < 1:
            raise ConfigError(f"max_epochs must be >= 1, got {self.max_epochs}")

    def identity(self) -> dict[str, Any]:
        return {"model": self.model, "n_folds": self.n_folds, "unit": self.unit,
                "seed": self.seed, "max_epochs": self.max_epochs,
                "val_fraction": self.val_fraction, "preset": self.preset}

    def deviations_from_paper(self) -> list[str]:
        out = []
        if self.max_epochs is not None:
            out.append(f"training capped at {self.max_epochs} epochs per fold (the paper "
                       "trained up to 1000 with early stopping)")
        if self.n_folds != PAPER_FOLDS:
            out.append(f"{self.n_folds} folds instead of the paper's {PAPER_FOLDS}")
        if self.unit == "conversation":
            out.append("folds grouped by conversation (the paper split by turn)")
        return out


def is_parallel(workers: int, join: bool) -> bool:
    return workers > 1 or join


def check_storage(storage: str | None, workers: int = 1, join: bool = False) -> str | None:
    """Validate a storage spec before any work: ``None``/``memory`` (one process),
    ``journal:PATH`` or an RDB URL. SQLite with parallel workers is refused, with why."""
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    spec = (storage or "").strip()
    if spec in ("", "memory"):
        if is_parallel(workers, join):
            what = "--join" if join else f"--workers {workers}"
            raise ConfigError(f"{what} needs a storage the processes share; an in-memory study "
                              "lives in one process: use --storage journal:PATH (processes on "
                              "one machine) or --storage postgresql://user:pass@host/db "
                              "(many machines)")
        return None
    if spec.startswith("journal:"):
        if not spec[len("journal:"):].strip():
            raise ConfigError("--storage journal:PATH needs a file path after 'journal:'")
        return spec
    if spec.startswith("sqlite:"):
        if is_parallel(workers, join):
            raise ConfigError("SQLite cannot serve parallel workers: concurrent writers lock "
                              "the database file and trials fail with 'database is locked'. "
                              "Use --storage journal:PATH for several processes on one machine "
                              "or an RDB server such as --storage postgresql://user:pass@host/db "
                              "for many machines")
        return spec
    if "://" in spec:
        return spec
    raise ConfigError(f"unknown storage {storage!r}: use journal:PATH, an RDB URL such as "
                      "postgresql://user:pass@host/db, or leave it out (in memory)")


def open_storage(spec: str | None) -> optuna.storages.BaseStorage | None:
    """An Optuna storage for a spec accepted by :func:`check_storage`."""
    if spec is None:
        return None
    if spec.startswith("journal:"):
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        path = Path(spec[len("journal:"):]).expanduser()
        if path.parent and not path.parent.is_dir():
            raise ConfigError(f"journal storage {path}: directory {path.parent} does not exist")
        return JournalStorage(JournalFileBackend(str(path)))
    try:
        return optuna.storages.RDBStorage(spec)
    except ModuleNotFoundError as e:
        raise ConfigError(f"storage {spec.split('://')[0]}://...: the database driver is not "
                          f"installed ({e.name}); for PostgreSQL: pip install psycopg2-binary"
                          ) from e
    except Exception as e:  # sqlalchemy / driver errors: unreachable server, bad credentials
        hint = ""
        if spec.startswith("postgres") and "import" in str(e).lower():
            hint = " (the PostgreSQL driver is missing: pip install psycopg2-binary)"
        raise ConfigError(f"cannot open storage {_redact(spec)}: {e}{hint}") from e


def _redact(url: str) -> str:
    """The URL without its password (errors must not print credentials)."""
    if "://" in url and "@" in url:
        scheme, rest = url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        return f"{scheme}://{cred.split(':', 1)[0]}:***@{host}"
    return url


def default_study_name(model: str) -> str:
    return f"hibridge-{model}"


# -- the objective -----------------------------------------------------------------------------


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


def fold_score(data: TuningData, settings: TuneSettings, fold: int, params: Mapping[str, Any]
               ) -> float:
    """Train ``settings.model`` with ``params`` on one fold exactly as ``hibridge evaluate``
    does and return its validation metric (Hit@1, or balanced accuracy for the gate)."""
    from hibridge.evaluation.protocol import ProtocolSettings, _run_task, _tasks_for_fold

    params = dict(params)
    if settings.max_epochs is not None:
        params["max_epochs"] = settings.max_epochs
    model = settings.model
    proto = ProtocolSettings(baselines=(), n_folds=settings.n_folds, unit=settings.unit,
                             seed=settings.seed, val_fraction=settings.val_fraction,
                             preset=settings.preset)
    train, test = data.folds[fold]
    (task,) = _tasks_for_fold(data.dp, fold, train, test, proto, [model], params=params)
    entry = _run_task(task)
    return float(entry.metrics[metric_key(task.estimator)])


def metric_key(estimator: Any) -> str:
    """The metric a tuning trial maximises: balanced accuracy for a gate, else Hit@1."""
    return "balanced_accuracy" if estimator.hibridge_tags().task == "gate" else "hit@1"


def metric_name(model: str) -> str:
    from hibridge.estimators import make_estimator

    return "balanced accuracy" if metric_key(make_estimator(model)) == "balanced_accuracy" \
        else "Hit@1"


def make_objective(data: TuningData, settings: TuneSettings) -> Callable[[optuna.Trial], float]:
    """The Optuna objective: mean metric over the folds, reported after each fold so the
    pruner can stop a trial early."""

    def objective(trial: optuna.Trial) -> float:
        params = suggest_params(trial, settings.model)
        scores: list[float] = []
        for k in range(len(data.folds)):
            s = fold_score(data, settings, k, params)
            scores.append(s if math.isfinite(s) else 0.0)
            trial.set_user_attr("fold_scores", scores)
            mean = float(np.mean(scores))
            trial.report(mean, k)
            if k < len(data.folds) - 1 and trial.should_prune():
                raise optuna.TrialPruned(f"pruned after fold {k + 1}: mean {mean:.4f}")
        return float(np.mean(scores))

    return objective


def make_sampler(seed: int) -> optuna.samplers.TPESampler:
    return optuna.samplers.TPESampler(seed=seed)


def make_pruner() -> optuna.pruners.MedianPruner:
    """Median pruning once 5 trials finished, from the second fold on."""
    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1)


# -- studies -----------------------------------------------------------------------------------


_IDENTITY_ATTR = "hibridge_settings"
_DATA_ATTR = "hibridge_data"


def _create_or_load(settings: TuneSettings, storage: optuna.storages.BaseStorage | None,
                    study_name: str, join: bool, fingerprint: str, sampler_seed: int,
                    where: str) -> optuna.Study:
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
            diff = ", ".join(f"{k}: study {theirs.get(k)!r} vs yours {v!r}"
                             for k, v in mine.items() if theirs.get(k) != v)
            raise ConfigError(f"--join: study {study_name!r} was started with other settings "
                              f"({diff}); use the same --model/--folds/--split/--seed/"
                              "--max-epochs or another --study-name")
        if study.user_attrs.get(_DATA_ATTR) not in (None, fingerprint):
            raise ConfigError(f"--join: study {study_name!r} was started on different data; "
                              "every worker must tune on the same file")
        return study
    try:
        study = optuna.create_study(study_name=study_name, storage=storage, sampler=sampler,
                                    pruner=pruner, direction="maximize")
    except optuna.exceptions.DuplicatedStudyError:
        raise ConfigError(f"study {study_name!r} already exists in {where}: pass --join to add "
                          "trials to it, or choose another --study-name") from None
    study.set_user_attr(_IDENTITY_ATTR, settings.identity())
    study.set_user_attr(_DATA_ATTR, fingerprint)
    return study


def _worker(dp: DecisionPoints, settings: TuneSettings, spec: str, study_name: str,
            n_trials: int, sampler_seed: int) -> None:
    """One local worker process: join the shared study and run its share of trials."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    data = tuning_data(dp, settings)
    study = _create_or_load(settings, open_storage(spec), study_name, True, data.fingerprint,
                            sampler_seed, spec)
    study.optimize(make_objective(data, settings), n_trials=n_trials)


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
        return {section_of(self.settings.model): dict(self.best_params)}

    def top(self, n: int = 10) -> list[TrialRow]:
        done = [t for t in self.trials if t.state == "COMPLETE" and t.value is not None]
        return sorted(done, key=lambda t: (-float(t.value), t.number))[:n]  # type: ignore[arg-type]


def _rows(study: optuna.Study, model: str) -> list[TrialRow]:
    out = []
    for t in study.get_trials(deepcopy=False):
        secs = (t.datetime_complete - t.datetime_start).total_seconds() \
            if t.datetime_complete and t.datetime_start else None
        value = t.value if t.value is not None else (
            t.intermediate_values[max(t.intermediate_values)] if t.intermediate_values else None)
        out.append(TrialRow(t.number, t.state.name, value, secs,
                            to_model_params(model, t.params),
                            list(t.user_attrs.get("fold_scores", []))))
    return out


def _finished(study: optuna.Study) -> int:
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
              optuna.trial.TrialState.FAIL)
    return len(study.get_trials(deepcopy=False, states=states))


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
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # library code never prints
    dp = data if isinstance(data, DecisionPoints) else decision_points(data)
    prepared = tuning_data(dp, settings)
    where = _redact(spec) if spec else "memory"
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
    before = _finished(probe)
    report("trials", 0, n_trials)
    if workers == 1:
        study = probe if start == 0 else _create_or_load(
            settings, st, name, True, prepared.fingerprint, base_seed, where)
        done = [0]

        def on_trial(_s: optuna.Study, _t: optuna.trial.FrozenTrial) -> None:
            done[0] += 1
            report("trials", done[0], n_trials)

        study.optimize(make_objective(prepared, settings), n_trials=n_trials,
                       callbacks=[on_trial])
    else:
        assert spec is not None
        shares = [n_trials // workers + (1 if i < n_trials % workers else 0)
                  for i in range(workers)]
        ctx = get_context("spawn")
        procs = [ctx.Process(target=_worker, args=(dp, settings, spec, name, k, base_seed + i),
                             daemon=False)
                 for i, k in enumerate(shares) if k > 0]
        for p in procs:
            p.start()
        try:
            while any(p.is_alive() for p in procs):
                report("trials", min(n_trials, _finished(probe) - before), n_trials)
                time.sleep(0.5)
        finally:
            for p in procs:
                p.join()
        bad = [p.exitcode for p in procs if p.exitcode != 0]
        if bad:
            raise ConfigError(f"{len(bad)} of {len(procs)} tuning workers failed (exit codes "
                              f"{bad}); run with --workers 1 to see the error")
        study = probe
        report("trials", min(n_trials, _finished(study) - before), n_trials)
    seconds = time.perf_counter() - t0
    rows = _rows(study, settings.model)
    complete = [t for t in rows if t.state == "COMPLETE"]
    if not complete:
        raise ConfigError(f"study {name!r} has no completed trial (all pruned or failed); run "
                          "more trials")
    best = study.best_trial
    return TuneResult(settings=settings, study_name=name, storage=where,
                      best_value=float(best.value),  # type: ignore[arg-type]
                      best_number=best.number,
                      best_params=to_model_params(settings.model, best.params), trials=rows,
                      added=_finished(study) - before, seconds=seconds)


# -- outputs -----------------------------------------------------------------------------------


def trials_path(out: str | Path) -> Path:
    """``BEST.yaml`` -> ``BEST.trials.csv`` beside it."""
    p = Path(out)
    return p.with_name(p.stem + ".trials.csv")


def best_text(result: TuneResult, suffix: str = ".yaml") -> str:
    """The best params file text (YAML with a provenance comment, or JSON)."""
    sections = result.sections()
    if suffix.lower() == ".json":
        return json.dumps(sections, indent=2, sort_keys=True) + "\n"
    s = result.settings
    head = [f"# hibridge tune: best of {len(result.trials)} trials of study "
            f"{result.study_name!r} (trial {result.best_number}), mean {metric_name(s.model)} "
            f"{result.best_value:.4f} over {s.n_folds} folds (split by {s.unit}, seed {s.seed})"]
    head += [f"# deviation from the paper: {d}" for d in s.deviations_from_paper()]
    head.append("# pass to: hibridge train --params FILE / hibridge evaluate --params FILE")
    return "\n".join(head) + "\n" + yaml.safe_dump(sections, sort_keys=True)


def trials_csv(result: TuneResult) -> str:
    """Every trial: number, state, value, seconds, per-fold scores and each parameter."""
    keys = sorted({k for t in result.trials for k in t.params})
    n_folds = result.settings.n_folds
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["number", "state", "value", "seconds"]
               + [f"fold_{k}" for k in range(n_folds)] + [f"param_{k}" for k in keys])
    for t in result.trials:
        folds = [repr(v) for v in t.fold_scores] + [""] * (n_folds - len(t.fold_scores))
        params = [json.dumps(t.params[k]) if isinstance(t.params.get(k), list)
                  else ("" if k not in t.params else str(t.params[k])) for k in keys]
        w.writerow([t.number, t.state, "" if t.value is None else repr(float(t.value)),
                    "" if t.seconds is None else f"{t.seconds:.3f}"] + folds[:n_folds] + params)
    return buf.getvalue()


def write_outputs(result: TuneResult, out: str | Path) -> tuple[Path, Path]:
    """Write BEST (YAML, or JSON by suffix) and BEST.trials.csv atomically."""
    p = Path(out)
    csv_path = trials_path(p)
    text = best_text(result, p.suffix)
    table = trials_csv(result)
    atomic_write_text(csv_path, table)
    atomic_write_text(p, text)
    return p, csv_path


def check_out(out: str | Path) -> Path:
    """Refuse an output path ``load_params`` could not read back (before any work)."""
    p = Path(out)
    if p.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise ConfigError(f"--out {p}: use a .yaml, .yml or .json file (hibridge train --params "
                          "reads those)")
    if not p.parent.is_dir():
        raise ConfigError(f"--out {p}: directory {p.parent} does not exist")
    return p


__all__ = [
    "PAPER_FOLDS", "PAPER_TRIALS", "TUNABLE_MODELS", "TrialRow", "TuneResult", "TuneSettings",
    "TuningData", "best_text", "check_model", "check_out", "check_storage",
    "default_study_name", "fold_score", "make_objective", "make_pruner", "make_sampler",
    "metric_name", "open_storage", "run_study", "section_of", "suggest_params",
    "to_model_params", "trials_csv", "trials_path", "tuning_data", "write_outputs",
]
