"""The results of an evaluation run and their files.

A results directory holds:

* ``results.json`` - everything: settings, dataset summary, per-fold numbers, summary mean/SD,
  statistics, ``deviations_from_paper`` (list of strings), timings. Strict JSON (NaN -> null).
* ``folds.csv`` - the same per-fold numbers in long format, one row per number:
  ``model,fold,metric,value`` (empty ``value`` = not defined on that fold).
* ``predictions.npz`` - out-of-fold predictions (numeric/unicode arrays only, written with
  ``np.savez_compressed`` and read with ``allow_pickle=False``) so plots can be redrawn.
* ``checkpoints/`` - one JSON per finished (fold, model) plus ``run.json`` (the settings), so an
  interrupted run resumes from its finished work and refuses to mix different settings.

Every file is written atomically. Summary SDs are sample SDs (``ddof=1``), as usual for
cross-validation tables.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import time
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge import __version__
from hibridge._atomic import atomic_open, atomic_write_text
from hibridge._json import jsonable, nan_if_none
from hibridge.data.io import StrictCsvReader, decode_utf8
from hibridge.errors import ConfigError, DataError, Problem, RunMismatchError
from hibridge.taxonomy import JOINT_CLASSES

RESULTS_FORMAT = 1
RESULTS_JSON = "results.json"
FOLDS_CSV = "folds.csv"
PREDICTIONS_NPZ = "predictions.npz"
CHECKPOINT_DIR = "checkpoints"
FOLDS_COLUMNS: tuple[str, ...] = ("model", "fold", "metric", "value")


def _dump(obj: Any) -> str:
    return json.dumps(jsonable(obj), indent=2, allow_nan=False, sort_keys=False) + "\n"


# -- results container ----------------------------------------------------------------------


@dataclass
class Results:
    """Per-fold numbers plus everything needed to publish them.

    ``per_fold[model][metric][fold] = value`` (NaN allowed). ``statistics`` is the
    ``StatisticsReport.to_dict()`` of :mod:`hibridge.evaluation.statistics`.
    ``settings["folds"]`` (the number of folds) fixes the length of the per-fold lists, so a
    model that failed on some folds still lines up with the others.
    """

    settings: dict[str, Any] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    per_fold: dict[str, dict[str, dict[int, float]]] = field(default_factory=dict)
    statistics: dict[str, Any] = field(default_factory=dict)
    deviations_from_paper: list[str] = field(default_factory=list)
    timings: dict[str, Any] = field(default_factory=dict)
    folds: list[dict[str, Any]] = field(default_factory=list)  # per-fold sizes (fold_summary)
    #: ``tuned[model][fold] = {params, value, trials}`` when the run tuned inside each fold
    tuned: dict[str, dict[str, Any]] = field(default_factory=dict)
    created: str = field(default_factory=lambda: time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                               time.gmtime()))
    version: str = __version__
    #: :func:`hibridge.evaluation.protocol.code_fingerprint` of the code that computed the
    #: numbers ("" in a results file written before it was stored)
    code: str = ""

    # -- building ------------------------------------------------------------------------

    def add(self, model: str, fold: int, metrics: Mapping[str, float]) -> None:
        """Record the metrics of ``model`` on test fold ``fold`` (replacing earlier ones)."""
        by_metric = self.per_fold.setdefault(model, {})
        for name, value in metrics.items():
            by_metric.setdefault(name, {})[int(fold)] = float(value)

    # -- reading -------------------------------------------------------------------------

    @property
    def n_folds(self) -> int:
        declared = self.settings.get("folds")
        seen = [f for m in self.per_fold.values() for v in m.values() for f in v]
        return max(int(declared) if declared else 0, (max(seen) + 1) if seen else 0)

    def models(self) -> list[str]:
        return list(self.per_fold)

    def metrics(self, model: str | None = None) -> list[str]:
        """Metric names of one model, or of all models in first-seen order."""
        out: dict[str, None] = {}
        for m, by_metric in self.per_fold.items():
            if model is None or m == model:
                out.update(dict.fromkeys(by_metric))
        return list(out)

    def values(self, model: str, metric: str) -> np.ndarray:
        """(n_folds,) values ordered by fold; NaN where a fold has no value."""
        out = np.full(self.n_folds, np.nan)
        for f, v in self.per_fold.get(model, {}).get(metric, {}).items():
            out[f] = v
        return out

    def scores(self) -> dict[str, dict[str, np.ndarray]]:
        """``scores[model][metric] -> per-fold array``: the input of ``run_statistics``."""
        return {m: {k: self.values(m, k) for k in by} for m, by in self.per_fold.items()}

    def summary(self) -> dict[str, dict[str, dict[str, float | int]]]:
        """Mean, sample SD and number of folds of every (model, metric), NaNs ignored."""
        out: dict[str, dict[str, dict[str, float | int]]] = {}
        for m, by in self.per_fold.items():
            for k in by:
                v = self.values(m, k)
                v = v[np.isfinite(v)]
                out.setdefault(m, {})[k] = {
                    "mean": float(v.mean()) if v.size else float("nan"),
                    "sd": float(v.std(ddof=1)) if v.size > 1 else float("nan"),
                    "n": int(v.size),
                }
        return out

    def rows(self) -> list[tuple[str, int, str, float]]:
        """The long-format rows of ``folds.csv`` (model, fold, metric, value)."""
        return [(m, f, k, v) for m, by in self.per_fold.items() for k, fv in by.items()
                for f, v in sorted(fv.items())]

    # -- serialisation -------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        n = self.n_folds
        per_fold = {m: {k: [fv.get(f, float("nan")) for f in range(n)] for k, fv in by.items()}
                    for m, by in self.per_fold.items()}
        return jsonable({
            "format": RESULTS_FORMAT, "hibridge": self.version, "code": self.code,
            "created": self.created, "settings": self.settings, "dataset": self.dataset,
            "folds": self.folds,
            "per_fold": per_fold, "summary": self.summary(), "statistics": self.statistics,
            "deviations_from_paper": self.deviations_from_paper, "timings": self.timings,
            "tuned": self.tuned,
        })

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = RESULTS_JSON) -> Results:
        if not isinstance(d, Mapping) or d.get("format") != RESULTS_FORMAT:
            found = d.get("format") if isinstance(d, Mapping) else type(d).__name__
            raise DataError(Problem(source, None,
                                    f"not a hibridge results file (format {found!r}, "
                                    f"expected {RESULTS_FORMAT})"))
        def bad(key: str, should: str, got: Any) -> DataError:
            directory = Path(source).parent if source != RESULTS_JSON else Path("DIR")
            return DataError(Problem(
                source, None,
                f"malformed results file: {key!r} must be {should}, got {_kind_of(got)}; "
                f"recompute it by running the same `hibridge evaluate ... --out {directory}` "
                f"again (finished folds are read from the checkpoints, nothing is retrained)"))

        def get(key: str, kind: type, should: str, default: Any) -> Any:
            value = d.get(key)
            if value is None:
                return default
            if not isinstance(value, kind) or isinstance(value, str):
                raise bad(key, should, value)
            return value

        # 'summary' and 'folds' are not read back: the summary is recomputed from 'per_fold'
        # and the fold sizes are informative only, so a damaged one changes no report
        raw = get("per_fold", Mapping, "a mapping of model -> metric -> per-fold numbers", {})
        per_fold: dict[str, dict[str, dict[int, float]]] = {}
        for m, by in raw.items():
            if not isinstance(by, Mapping):
                raise bad(f"per_fold.{m}", "a mapping of metric -> per-fold numbers", by)
            per_fold[str(m)] = {}
            for k, vals in by.items():
                if (not isinstance(vals, list) or not all(
                        v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                        for v in vals)):
                    raise bad(f"per_fold.{m}.{k}", "a list of numbers (null for a missing "
                                                   "fold)", vals)
                per_fold[str(m)][str(k)] = {f: nan_if_none(v) for f, v in enumerate(vals)}
        tuned = get("tuned", Mapping, "a mapping of model -> fold -> tuned values", {})
        for k, v in tuned.items():
            if not isinstance(v, Mapping):
                raise bad(f"tuned.{k}", "a mapping of fold -> tuned values", v)
        deviations = get("deviations_from_paper", list, "a list of strings", [])
        if not all(isinstance(s, str) for s in deviations):
            raise bad("deviations_from_paper", "a list of strings", deviations)
        return cls(settings=dict(get("settings", Mapping, "a mapping of setting -> value", {})),
                   dataset=dict(get("dataset", Mapping, "a mapping of dataset facts", {})),
                   per_fold=per_fold,
                   statistics=dict(get("statistics", Mapping, "a mapping (the statistics "
                                                              "report)", {})),
                   deviations_from_paper=list(deviations),
                   timings=dict(get("timings", Mapping, "a mapping of timings", {})),
                   folds=list(d["folds"]) if isinstance(d.get("folds"), list) else [],
                   tuned={str(k): dict(v) for k, v in tuned.items()},
                   created=str(d.get("created", "")), version=str(d.get("hibridge", "")),
                   code=str(d.get("code") or ""))


def _kind_of(value: Any) -> str:
    """How a malformed JSON value is shown: its JSON type, with a short value for scalars."""
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    text = json.dumps(value)
    return f"{text[:40]}..." if len(text) > 40 else text


# -- folds.csv --------------------------------------------------------------------------------


def folds_csv_text(rows: Iterable[tuple[str, int, str, float]]) -> str:
    """``folds.csv`` content; floats use ``repr`` so values round-trip exactly."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(FOLDS_COLUMNS)
    for model, fold, metric, value in rows:
        w.writerow([model, int(fold), metric, "" if not math.isfinite(value) else repr(value)])
    return buf.getvalue()


def read_folds_csv(path: str | Path) -> list[tuple[str, int, str, float]]:
    """Read ``folds.csv``; every malformed line is reported as ``file:line: problem``."""
    p = Path(path)
    file = str(p)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DataError(Problem(file, None, "file not found")) from None
    problems: list[Problem] = []
    records = StrictCsvReader(decode_utf8(data, file, problems), file, problems, FOLDS_COLUMNS)
    header = records.header
    if header is None:
        raise DataError(problems)
    if tuple(h.strip() for h in header) != FOLDS_COLUMNS:  # rows are not judged against it
        problems.append(Problem(file, 1, f"header must be {','.join(FOLDS_COLUMNS)}, "
                                         f"got {','.join(header)}"))
        raise DataError(problems)
    out: list[tuple[str, int, str, float]] = []
    for line, rec in records:
        if len(rec) != 4:
            problems.append(Problem(file, line, f"expected 4 fields, got {len(rec)}"))
            continue
        model, fold, metric, value = rec
        try:
            f = int(fold)
            v = float(value) if value.strip() else float("nan")
        except ValueError:
            problems.append(Problem(file, line, f"fold must be an integer and value a number, "
                                               f"got {fold!r}, {value!r}"))
            continue
        if not model or not metric or f < 0:
            problems.append(Problem(file, line, "model and metric must be non-empty and "
                                               "fold >= 0"))
            continue
        out.append((model, f, metric, v))
    if problems:
        raise DataError(problems)
    return out


# -- out-of-fold predictions ------------------------------------------------------------------


_KEY = re.compile(r"^[A-Za-z0-9_.@:+\-]+$")


@dataclass
class Predictions:
    """Out-of-fold predictions of every model on every decision point.

    Rows are decision points. ``fold`` is each point's test fold; ``proba[model]`` is
    ``(n, C)`` with NaN rows where the model made no prediction (e.g. a baseline run only on
    labelled points); ``extra[name]`` holds per-point numbers such as
    ``"entropy:flat-bayesian"`` or ``"mutual_information:flat-bayesian"``; ``threshold[f]``
    is the gate threshold of fold ``f``.
    """

    fold: np.ndarray
    speak: np.ndarray
    behaviour: np.ndarray
    conversation: np.ndarray
    p_speak: np.ndarray
    threshold: np.ndarray
    proba: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    classes: tuple[str, ...] = JOINT_CLASSES

    @classmethod
    def empty(cls, fold: Sequence[int] | np.ndarray, speak: Sequence[int] | np.ndarray,
              behaviour: Sequence[int] | np.ndarray, conversation: Sequence[str] | np.ndarray,
              n_folds: int, classes: Sequence[str] = JOINT_CLASSES) -> Predictions:
        """The skeleton for ``n`` decision points before any model has predicted."""
        f = np.asarray(fold, dtype=np.int64)
        n = f.size
        return cls(f, np.asarray(speak, dtype=np.int64), np.asarray(behaviour, dtype=np.int64),
                   np.asarray(conversation).astype(str), np.full(n, np.nan),
                   np.full(int(n_folds), np.nan), classes=tuple(classes))

    @property
    def n(self) -> int:
        return int(self.fold.size)

    def set_proba(self, model: str, rows: np.ndarray, proba: np.ndarray) -> None:
        if model not in self.proba:
            self.proba[model] = np.full((self.n, len(self.classes)), np.nan)
        self.proba[model][np.asarray(rows, dtype=np.int64)] = proba

    def set_extra(self, name: str, rows: np.ndarray, values: np.ndarray) -> None:
        if name not in self.extra:
            self.extra[name] = np.full(self.n, np.nan)
        self.extra[name][np.asarray(rows, dtype=np.int64)] = values

    def absorb(self, entry: CheckpointEntry, gate_model: str = "gate") -> None:
        """Copy a checkpoint's predictions into place: ``p_speak`` (+ threshold) for the gate,
        ``proba`` for behaviour models, every other array as ``extra['<name>:<model>']``."""
        if entry.rows is None:
            return
        for name, arr in entry.arrays.items():
            if name == "p_speak" and entry.model == gate_model:
                self.p_speak[entry.rows] = arr
            elif name == "proba":
                self.set_proba(entry.model, entry.rows, arr)
            else:
                self.set_extra(f"{name}:{entry.model}", entry.rows, arr)
        if entry.model == gate_model and entry.threshold is not None:
            self.threshold[entry.fold] = entry.threshold

    def save(self, path: str | Path) -> None:
        """Atomic ``np.savez_compressed`` of plain arrays (no pickled objects)."""
        arrays: dict[str, np.ndarray] = {
            "format": np.array([RESULTS_FORMAT]), "fold": self.fold, "speak": self.speak,
            "behaviour": self.behaviour, "conversation": np.asarray(self.conversation).astype(str),
            "p_speak": self.p_speak, "threshold": self.threshold,
            "classes": np.array(self.classes, dtype=str)}
        for kind, d in (("proba", self.proba), ("extra", self.extra)):
            for name, a in d.items():
                if not _KEY.match(name):
                    raise ConfigError(f"prediction name {name!r} may only use letters, digits "
                                      f"and _.@:+-")
                arrays[f"{kind}/{name}"] = np.asarray(a, dtype=np.float64)
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | Path) -> Predictions:
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise DataError(Problem(str(p), None, "file not found")) from None
        except (ValueError, OSError, zipfile.BadZipFile, EOFError):
            # numpy's own words ("contains pickled (object) data ... allow_pickle") would
            # suggest loading it unsafely; say what it is and how to get it back
            raise DataError(Problem(
                str(p), None,
                "is damaged: not a readable predictions file (not one hibridge wrote, or "
                "truncated); recompute it by running the same `hibridge evaluate ... --out DIR` "
                "again (finished folds are read from DIR's checkpoints, nothing is retrained), "
                "or delete it to render the report without the reliability diagrams and the "
                "gate ROC")) from None
        if "format" not in data or int(data["format"][0]) != RESULTS_FORMAT:
            raise DataError(Problem(str(p), None, "not a hibridge predictions file"))
        missing = [k for k in ("fold", "speak", "behaviour", "conversation", "p_speak",
                               "threshold", "classes") if k not in data]
        if missing:
            raise DataError(Problem(str(p), None, f"missing arrays {missing}"))
        out = cls(data["fold"].astype(np.int64), data["speak"].astype(np.int64),
                  data["behaviour"].astype(np.int64), data["conversation"].astype(str),
                  data["p_speak"].astype(np.float64), data["threshold"].astype(np.float64),
                  classes=tuple(str(c) for c in data["classes"]))
        for k, a in data.items():
            if k.startswith("proba/"):
                out.proba[k[len("proba/"):]] = a
            elif k.startswith("extra/"):
                out.extra[k[len("extra/"):]] = a
        return out


# -- checkpoints ------------------------------------------------------------------------------


def _encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.asarray(a)
    kind = "int" if np.issubdtype(a.dtype, np.integer) else "float"
    return {"dtype": kind, "shape": list(a.shape), "data": jsonable(a.ravel())}


def _decode_array(d: Mapping[str, Any]) -> np.ndarray:
    if d["dtype"] == "int":
        return np.asarray(d["data"], dtype=np.int64).reshape(d["shape"])
    vals = [nan_if_none(v) for v in d["data"]]
    return np.asarray(vals, dtype=np.float64).reshape(d["shape"])


@dataclass
class CheckpointEntry:
    """One finished (fold, model): its metrics, wall time and test-row predictions.

    ``rows`` are decision-point indices into the full dataset; ``arrays`` are aligned with them
    (``"proba"`` (m, C) for behaviour models, ``"p_speak"`` (m,) for the gate, anything else
    per row, e.g. ``"entropy"``, ``"mutual_information"``).
    """

    model: str
    fold: int
    metrics: dict[str, float]
    seconds: float = 0.0
    rows: np.ndarray | None = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    threshold: float | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return jsonable({
            "format": RESULTS_FORMAT, "model": self.model, "fold": self.fold,
            "metrics": self.metrics, "seconds": self.seconds, "threshold": self.threshold,
            "rows": None if self.rows is None else _encode_array(self.rows),
            "arrays": {k: _encode_array(v) for k, v in self.arrays.items()}, "info": self.info})

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CheckpointEntry:
        if d.get("format") != RESULTS_FORMAT:
            raise ValueError("foreign checkpoint format")
        return cls(str(d["model"]), int(d["fold"]),
                   {str(k): nan_if_none(v) for k, v in d["metrics"].items()},
                   float(d.get("seconds", 0.0)),
                   None if d.get("rows") is None else _decode_array(d["rows"]),
                   {str(k): _decode_array(v) for k, v in d.get("arrays", {}).items()},
                   None if d.get("threshold") is None else float(d["threshold"]),
                   dict(d.get("info", {})))


#: Protocol settings that only say which models run. They are not part of a run's shared
#: settings (each model has its own identity), so a run can grow; a run.json written before
#: runs could grow held them, and every model's hyperparameters, among its settings.
MODEL_SET_SETTINGS = ("structures", "inferences", "baselines", "gate")


#: How a changed shared setting is named in the refusal (by its key otherwise).
_SETTING_NAMES = {"code": "the code: another hibridge version or a local change to a model",
                  "data": "the data"}


class Checkpoints:
    """Per-(fold, model) checkpoints under ``<results dir>/checkpoints``.

    ``run.json`` stores the run's shared ``settings`` (folds, seed, data, preset, ...) and each
    model's own identity in ``models`` (its resolved hyperparameters). Opening the store with
    other shared settings, or with another identity for a model it already holds, raises
    ``RunMismatchError``: resuming must not mix two protocols. A model it does not hold yet is
    added, so a finished run can grow by a model or a baseline and compute only that model's
    folds; a model left out of a run keeps its checkpoints for a later run that asks for it
    again. An unreadable checkpoint counts as not done, so that piece of work is redone.
    """

    def __init__(self, results_dir: str | Path, settings: Mapping[str, Any],
                 models: Mapping[str, Any] | None = None):
        self.directory = Path(results_dir) / CHECKPOINT_DIR
        self.settings = jsonable(dict(settings))
        mine = jsonable(dict(models or {}))
        run = self.directory / "run.json"
        if run.exists():
            try:
                stored = json.loads(run.read_text(encoding="utf-8"))
                old, old_models = self._read_run(stored, mine)
            except (ValueError, OSError, AttributeError, TypeError, KeyError):
                old, old_models = None, {}
            if old != self.settings:
                changed = [] if old is None else sorted(
                    k for k in set(old) | set(self.settings) if old.get(k) != self.settings.get(k))
                changed = [_SETTING_NAMES.get(k, k) for k in changed]
                raise RunMismatchError(
                    f"{self.directory.parent} holds a run with different settings "
                    f"({', '.join(changed) or 'unreadable run.json'}): use another --out "
                    f"directory or delete {self.directory} to start afresh")
            differ = sorted(m for m in mine if m in old_models and old_models[m] != mine[m])
            if differ:
                raise RunMismatchError(
                    f"{self.directory.parent} holds a run with different settings "
                    f"(hyperparameters of {', '.join(differ)}): use another --out directory, "
                    f"or delete {self.directory} to start afresh")
            self.models = {**old_models, **mine}
            if self.models != old_models or "models" not in stored:
                self._write(run)
        else:
            self.models = mine
            self._write(run)

    def _write(self, run: Path) -> None:
        atomic_write_text(run, _dump({"format": RESULTS_FORMAT, "settings": self.settings,
                                      "models": self.models}))

    @staticmethod
    def _read_run(stored: Mapping[str, Any], mine: Mapping[str, Any]
                  ) -> tuple[dict[str, Any], dict[str, Any]]:
        """(shared settings, models) of a run.json; a legacy one (no ``models``) is read as
        its shared settings and the hyperparameters of the models it ran."""
        old = dict(stored["settings"])
        if "models" in stored:
            return old, dict(stored["models"])
        if not mine:  # a store without model identities: the settings are everything
            return old, {}
        for k in MODEL_SET_SETTINGS:
            old.pop(k, None)
        return old, dict(old.pop("hyperparameters", None) or {})

    def path(self, fold: int, model: str) -> Path:
        if not _KEY.match(model):
            raise ConfigError(f"model name {model!r} may only use letters, digits and _.@:+-")
        return self.directory / f"fold{int(fold):02d}__{model}.json"

    def load(self, fold: int, model: str) -> CheckpointEntry | None:
        """The finished entry, or None if absent or unreadable."""
        p = self.path(fold, model)
        try:
            return CheckpointEntry.from_dict(json.loads(p.read_text(encoding="utf-8")))
        except (FileNotFoundError, ValueError, KeyError, TypeError, OSError):
            return None

    def done(self, fold: int, model: str) -> bool:
        return self.load(fold, model) is not None

    def save(self, entry: CheckpointEntry) -> Path:
        p = self.path(entry.fold, entry.model)
        atomic_write_text(p, json.dumps(entry.to_dict(), allow_nan=False) + "\n")
        return p

    def entries(self) -> list[CheckpointEntry]:
        """Every readable entry, ordered by fold then model name."""
        out = []
        for p in sorted(self.directory.glob("fold*__*.json")):
            try:
                out.append(CheckpointEntry.from_dict(json.loads(p.read_text(encoding="utf-8"))))
            except (ValueError, KeyError, TypeError, OSError):
                continue
        return sorted(out, key=lambda e: (e.fold, e.model))


# -- results directory ------------------------------------------------------------------------


def save_results(results: Results, directory: str | Path,
                 predictions: Predictions | None = None) -> list[Path]:
    """Write ``results.json``, ``folds.csv`` and (if given) ``predictions.npz`` atomically."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_text(d / RESULTS_JSON, _dump(results.to_dict()))
    atomic_write_text(d / FOLDS_CSV, folds_csv_text(results.rows()))
    written = [d / RESULTS_JSON, d / FOLDS_CSV]
    if predictions is not None:
        predictions.save(d / PREDICTIONS_NPZ)
        written.append(d / PREDICTIONS_NPZ)
    return written


def load_results(directory: str | Path) -> Results:
    """Read ``results.json`` of a results directory (clear error if it is not one)."""
    d = Path(directory)
    p = d / RESULTS_JSON
    if not d.is_dir():
        raise DataError(Problem(str(d), None, "no such results directory"))
    if not p.exists():
        raise DataError(Problem(str(p), None, "missing: run `hibridge evaluate ... --out "
                                              f"{d}` first"))
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise DataError(Problem(str(p), e.lineno, f"invalid JSON: {e.msg}")) from None
    except UnicodeDecodeError as e:
        raise DataError(Problem(str(p), None, f"not UTF-8 text ({e.reason})")) from None
    results = Results.from_dict(data, source=str(p))
    if not results.code:
        results.code = _checkpointed_code(d)
    return results


def _checkpointed_code(directory: Path) -> str:
    """The model code recorded by the run's checkpoints (``run.json``), "" when there is none:
    a results file written before results files stored the code was collected from
    checkpoints that did (a resume with other code is refused, so it is every fold's)."""
    try:
        stored = json.loads((directory / CHECKPOINT_DIR / "run.json").read_text(encoding="utf-8"))
        code = stored["settings"]["code"]
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    return code if isinstance(code, str) else ""


def load_predictions(directory: str | Path) -> Predictions | None:
    """``predictions.npz`` of a results directory, or None if the run saved none."""
    p = Path(directory) / PREDICTIONS_NPZ
    return Predictions.load(p) if p.exists() else None
