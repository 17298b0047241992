"""Bundles: everything a dialogue manager needs, trained together and saved in ONE directory.

``train_bundle`` turns a dataset into decision points and fits two estimators
(:mod:`hibridge.estimators`) with :func:`~hibridge.estimators.fit_and_score`: the speak gate on
every point and the behaviour model on the points with a behaviour label. Each estimator owns
its standardiser (fitted on its own training rows) and early-stops on a validation split
grouped by conversation, exactly as ``hibridge evaluate`` trains it.

Directory layout (format 2)::

    bundle.json         format, created, hibridge version, structure, inference, preset, params,
                        feature names, classes + hierarchy, training-data summary, checksums
    gate/               the speak gate estimator (estimator.json + engine/)
    model/              the behaviour estimator (estimator.json + engine/)
    surrogates/         optional, written later by the explanation code (ignored here)

Format-1 bundles (one ``standardizer.json`` shared by gate and model) still load: both
estimators get that standardiser. ``load_bundle`` verifies the format and every checksum, and
that the features and classes are the ones this hibridge computes, so a tampered, truncated or
foreign directory is refused.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hibridge import __version__
from hibridge._atomic import atomic_write_text
from hibridge.data.schema import Dataset
from hibridge.errors import BundleDamagedError, BundleError, DataError
from hibridge.estimators.base import ESTIMATOR_FILE
from hibridge.features import FEATURE_NAMES, DecisionPoints, Standardizer, decision_points
from hibridge.models.base import Prediction
from hibridge.models.params import DEFAULT_PRESET, normalise_sections
from hibridge.models.persistence import (
    CONFIG_FILE,
    atomic_directory,
    check_format,
    read_json,
    retrain_remedy,
    sha256_file,
    sha256_json,
)
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import (
    GATE_CLASSES,
    JOINT_CLASSES,
    Hierarchy,
    builtin_hierarchy,
    in_joint_order,
)

BUNDLE_FORMAT_NAME = "hibridge-bundle"
BUNDLE_FORMAT_VERSION = 2
BUNDLE_FILE = "bundle.json"
STANDARDIZER_FILE = "standardizer.json"
GATE_DIR = "gate"
MODEL_DIR = "model"
SURROGATES_DIR = "surrogates"


@dataclass
class BundlePrediction:
    """Gate and behaviour outputs for a batch of decision points."""

    p_speak: np.ndarray       #: (n,) p(robot speaks next)
    speak: np.ndarray         #: (n,) 0/1 at the gate's threshold
    behaviour: Prediction     #: joint distribution + uncertainty (computed for every row)


@dataclass
class Bundle:
    """A trained gate + behaviour estimator and the config describing them. Both take RAW
    decision points (they own their standardisation)."""

    gate: Any            #: hibridge.estimators.SpeakGateNet (fitted)
    model: Any           #: a fitted behaviour estimator (one of the six, or a baseline)
    config: dict[str, Any]
    directory: Path | None = None

    @property
    def hierarchy(self) -> Hierarchy:
        h = getattr(self.model, "hierarchy", None)
        return h if isinstance(h, Hierarchy) else builtin_hierarchy("flat")

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.model.classes_)

    @property
    def threshold(self) -> float:
        return float(self.gate.threshold_)

    def predict(self, X_raw: np.ndarray) -> BundlePrediction:
        """Gate and behaviour predictions for raw feature rows (n, 158)."""
        p = self.gate.p_speak(X_raw)
        return BundlePrediction(p, (p >= self.threshold).astype(np.int64),
                                self.model.predict_uncertainty(X_raw))

    def save(self, directory: str | Path) -> None:
        """Write the bundle atomically into ``directory`` (replacing an older bundle)."""
        d = Path(directory)
        with atomic_directory(d) as tmp:
            self.gate.save(tmp / GATE_DIR)
            self.model.save(tmp / MODEL_DIR)
            files = {f"{GATE_DIR}/{ESTIMATOR_FILE}": sha256_file(tmp / GATE_DIR / ESTIMATOR_FILE),
                     f"{MODEL_DIR}/{ESTIMATOR_FILE}": sha256_file(tmp / MODEL_DIR
                                                                  / ESTIMATOR_FILE)}
            cfg = dict(self.config)
            doc = {"format": f"{BUNDLE_FORMAT_NAME}/{BUNDLE_FORMAT_VERSION}", **cfg,
                   "config_sha256": sha256_json(cfg), "files": files}
            atomic_write_text(tmp / BUNDLE_FILE, json.dumps(doc, indent=2) + "\n")
        self.directory = d


def _hierarchy_of(structure: str | Hierarchy) -> Hierarchy:
    """The behaviour model's hierarchy in the joint classes' order (checked before the gate
    is trained)."""
    return in_joint_order(structure if isinstance(structure, Hierarchy)
                          else builtin_hierarchy(structure))


def _summary(ds: Dataset, dp: DecisionPoints, classes: tuple[str, ...],
             y: np.ndarray, source: str | None) -> dict[str, Any]:
    counts = np.bincount(y, minlength=len(classes))
    return {"source": source or ds.source, "dataset": ds.name,
            "robot": ds.conversations[0].robot if ds.conversations else None,
            "conversations": len(ds), "turns": ds.n_turns, "decision_points": len(dp),
            "speak_points": int(dp.speak.sum()), "behaviour_points": int(len(y)),
            "class_counts": {c: int(n) for c, n in zip(classes, counts, strict=True)}}


def _history(engine: Any) -> dict[str, Any] | None:
    h = getattr(engine, "history_", None)
    if h is None:
        return None
    d = h.to_dict() if hasattr(h, "to_dict") else dict(h)
    return {k: d[k] for k in ("epochs_run", "best_epoch", "best_val_loss", "stopped_early")
            if k in d}


def train_bundle(dataset: Dataset, structure: str | Hierarchy = "addressee-first",
                 inference: str = "deterministic", params: Mapping[str, Any] | None = None,
                 seed: int = 0, progress: ProgressCallback | None = None,
                 source: str | None = None, preset: str = DEFAULT_PRESET) -> Bundle:
    """Train the gate and one behaviour model on all of ``dataset``.

    ``params`` is a flat mapping (applies to the behaviour model) or the sections of a params
    file (``gate``, ``behaviour``, ``<structure>-<inference>``)."""
    from hibridge.estimators import (
        BehaviourNet,
        DecisionBatch,
        SpeakGateNet,
        fit_and_score,
        hyperparameters_for,
    )

    hierarchy = _hierarchy_of(structure)
    sections = normalise_sections(params or {}, "params")
    dp = decision_points(dataset, progress=progress)
    mask = dp.behaviour_mask
    if len(dp) < 10 or int(dp.speak.sum()) < 2 or int(mask.sum()) < 10:
        raise DataError(f"{source or dataset.source or dataset.name}: too little data to train "
                        f"({len(dp)} decision points, {int(dp.speak.sum())} robot turns, "
                        f"{int(mask.sum())} with a behaviour label; need >= 10 labelled)")
    batch = DecisionBatch(dp.X, dp.conversation_id, dp.after_turn, dataset)
    name = f"{hierarchy.name}-{inference}"
    gate = SpeakGateNet(seed=seed, preset=preset, **hyperparameters_for("gate", sections))
    speak = np.asarray([GATE_CLASSES[int(v)] for v in dp.speak], dtype=object)
    fit_and_score(gate, batch, speak, progress=progress)

    model = BehaviourNet(structure=hierarchy, bayesian=inference == "bayesian", seed=seed,
                         preset=preset, **hyperparameters_for(name, sections))
    y = dp.behaviour[mask]
    labels = np.asarray([JOINT_CLASSES[b] for b in y], dtype=object)
    fit_and_score(model, batch[mask], labels, progress=progress)
    classes = tuple(model.classes_)
    y_model = np.array([classes.index(JOINT_CLASSES[b]) for b in y], dtype=np.int64)

    config = {
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "hibridge_version": __version__,
        "structure": hierarchy.name,
        "inference": inference,
        "model_name": name,
        "preset": preset,
        "seed": int(seed),
        "params": {"gate": dict(gate.params_), "behaviour": dict(model.params_)},
        "feature_names": list(FEATURE_NAMES),
        "classes": list(classes),
        "hierarchy": hierarchy.to_dict(),
        "training_data": _summary(dataset, dp, classes, y_model, source),
        "validation": {
            "gate": {**gate.validation_, "threshold": gate.threshold_,
                     "history": _history(gate.engine_)},
            "model": {**model.validation_, "history": _history(model.engine_)},
        },
    }
    return Bundle(gate, model, config)


def _load_v1(d: Path, cfg: Mapping[str, Any]) -> tuple[Any, Any]:
    """Gate and model of a format-1 bundle (one shared standardizer.json), as estimators."""
    from hibridge.estimators import BehaviourNet, SpeakGateNet
    from hibridge.estimators.base import adopt_engine_hierarchy, restore
    from hibridge.models import load_model
    from hibridge.models.gate import SpeakGate

    try:
        std = Standardizer.from_dict(json.loads((d / STANDARDIZER_FILE).read_text("utf-8")))
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise BundleError(f"{d / STANDARDIZER_FILE} is damaged: {e}") from e
    g_engine = load_model(d / GATE_DIR)
    m_engine = load_model(d / MODEL_DIR)
    if not isinstance(g_engine, SpeakGate) or isinstance(m_engine, SpeakGate):
        raise BundleError(f"{d}: gate/ and model/ hold the wrong kinds of model")
    gate = restore(SpeakGateNet(threshold=g_engine.threshold, preset="paper"), g_engine, std)
    gate.params_ = dict(g_engine.params)
    model = BehaviourNet(structure=m_engine.hierarchy, preset="paper",
                         bayesian=cfg.get("inference") == "bayesian")
    adopt_engine_hierarchy(model, m_engine, d / MODEL_DIR)
    model = restore(model, m_engine, std)
    model.params_ = dict(m_engine.params)
    return gate, model


def _restore(d: Path) -> str:
    """What to do about a damaged bundle ``d``."""
    return retrain_remedy(d, "train", "the bundle", " (and the options it was trained with)")


def load_bundle(directory: str | Path) -> Bundle:
    """Read and verify a bundle written by ``Bundle.save`` (format 2, or format 1)."""
    from hibridge.estimators import load_estimator

    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise BundleError(f"{d} is a file, not a hibridge bundle directory; give the directory "
                          "written by `hibridge train`")
    if not d.is_dir():
        raise BundleError(f"{d} is not a hibridge bundle directory (it does not exist)")
    if not (d / BUNDLE_FILE).exists() and ((d / CONFIG_FILE).exists()
                                           or (d / ESTIMATOR_FILE).exists()):
        raise BundleError(f"{d} is a single model directory, not a bundle; give the directory "
                          "written by `hibridge train`")
    doc = read_json(d / BUNDLE_FILE, "hibridge bundle")
    check_format(doc.get("format"), str(d / BUNDLE_FILE), BUNDLE_FORMAT_NAME,
                 BUNDLE_FORMAT_VERSION)
    version = int(str(doc["format"]).split("/", 1)[1])
    cfg = {k: v for k, v in doc.items() if k not in ("format", "config_sha256", "files")}
    if sha256_json(cfg) != doc.get("config_sha256"):
        raise BundleDamagedError(f"{d} was modified: checksum mismatch for {BUNDLE_FILE}; "
                                 f"{_restore(d)}")
    expected = ({STANDARDIZER_FILE, f"{GATE_DIR}/{CONFIG_FILE}", f"{MODEL_DIR}/{CONFIG_FILE}"}
                if version == 1 else
                {f"{GATE_DIR}/{ESTIMATOR_FILE}", f"{MODEL_DIR}/{ESTIMATOR_FILE}"})
    files = doc.get("files")
    if not isinstance(files, Mapping) or set(files) != expected:
        raise BundleError(f"{d / BUNDLE_FILE} is damaged: file checksums missing")
    for name, digest in files.items():
        p = d / name
        if not p.is_file():
            raise BundleDamagedError(f"{d} is incomplete: {name} is missing; {_restore(d)}")
        if sha256_file(p) != digest:
            raise BundleDamagedError(f"{d} was modified or truncated: checksum mismatch for "
                                     f"{name}; {_restore(d)}")
    if cfg.get("feature_names") != list(FEATURE_NAMES):
        raise BundleError(f"{d}: the bundle's feature names differ from this hibridge's; "
                          "retrain it with this version")
    try:
        if version == 1:
            gate, model = _load_v1(d, cfg)
        else:
            gate = load_estimator(d / GATE_DIR)
            model = load_estimator(d / MODEL_DIR)
    except BundleDamagedError as e:  # a member's file: the bundle is what to restore
        raise BundleDamagedError(f"{e}; {_restore(d)}") from None
    if gate.hibridge_tags().task != "gate" or model.hibridge_tags().task != "behaviour":
        raise BundleError(f"{d}: gate/ and model/ hold the wrong kinds of model")
    if list(model.classes_) != cfg.get("classes"):
        raise BundleError(f"{d}: the model's classes differ from {BUNDLE_FILE}")
    return Bundle(gate, model, cfg, d)
