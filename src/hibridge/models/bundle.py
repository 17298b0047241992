"""Bundles: everything a dialogue manager needs, trained together and saved in ONE directory.

``train_bundle`` turns a dataset into decision points, fits the Standardizer on them (they are
the training rows), trains the speak gate on every point and the behaviour model on the points
with a behaviour label, each with a class-stratified 80/20 validation split for early stopping.

Directory layout::

    bundle.json         format, created, hibridge version, structure, inference, params,
                        feature names, classes + hierarchy, training-data summary, checksums
    standardizer.json   the fitted Standardizer
    gate/               the speak gate (model.json + weights.safetensors)
    model/              the behaviour model (model.json + weights.safetensors)
    surrogates/         optional, written later by the explanation code (ignored here)

``load_bundle`` verifies the format, every checksum (the standardiser, the gate's and the
model's ``model.json`` which in turn checksum their tensors) and that the features and classes
are the ones this hibridge computes, so a tampered, truncated or foreign directory is refused.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hibridge import __version__
from hibridge._atomic import atomic_write_text
from hibridge.data.schema import Dataset
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.features import FEATURE_NAMES, DecisionPoints, Standardizer, decision_points
from hibridge.models.base import BehaviourModel, Prediction
from hibridge.models.gate import SpeakGate
from hibridge.models.params import normalise_sections
from hibridge.models.persistence import (
    CONFIG_FILE,
    atomic_directory,
    check_format,
    read_json,
    sha256_file,
    sha256_json,
)
from hibridge.models.training import stratified_split
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import JOINT_CLASSES, Hierarchy, builtin_hierarchy

BUNDLE_FORMAT_NAME = "hibridge-bundle"
BUNDLE_FORMAT_VERSION = 1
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
class Decision:
    """One live decision: whether to speak, and the top behaviours with uncertainty."""

    speak: bool
    p_speak: float
    top: list[tuple[str, float]]
    entropy: float
    mutual_information: float
    head_proba: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class Bundle:
    """A trained gate + behaviour model + standardiser and the config describing them."""

    gate: SpeakGate
    model: BehaviourModel
    standardizer: Standardizer
    config: dict[str, Any]
    directory: Path | None = None

    @property
    def hierarchy(self) -> Hierarchy:
        return self.model.hierarchy

    @property
    def classes(self) -> tuple[str, ...]:
        return self.model.classes

    def transform(self, X_raw: np.ndarray) -> np.ndarray:
        """Raw (n, 158) features -> standardised float32, with this bundle's statistics."""
        return self.standardizer.transform(X_raw)

    def predict(self, X_raw: np.ndarray) -> BundlePrediction:
        """Gate and behaviour predictions for raw feature rows."""
        X = self.transform(X_raw)
        p = self.gate.predict_proba(X)
        return BundlePrediction(p, (p >= self.gate.threshold).astype(np.int64),
                                self.model.predict(X))

    def decide(self, x_raw: np.ndarray, k: int = 3) -> Decision:
        """One decision from one raw feature row (158,)."""
        x = np.asarray(x_raw, dtype=np.float64).reshape(1, -1)
        out = self.predict(x)
        pr = out.behaviour
        order = np.argsort(-pr.proba[0], kind="stable")[:k]
        return Decision(bool(out.speak[0]), float(out.p_speak[0]),
                        [(self.classes[j], float(pr.proba[0, j])) for j in order],
                        float(pr.entropy[0]), float(pr.mutual_information[0]),
                        {h: v[0] for h, v in pr.head_proba.items()})

    def save(self, directory: str | Path) -> None:
        """Write the bundle atomically into ``directory`` (replacing an older bundle)."""
        d = Path(directory)
        with atomic_directory(d) as tmp:
            atomic_write_text(tmp / STANDARDIZER_FILE,
                              json.dumps(self.standardizer.to_dict(), indent=1) + "\n")
            self.gate.save(tmp / GATE_DIR)
            self.model.save(tmp / MODEL_DIR)
            files = {STANDARDIZER_FILE: sha256_file(tmp / STANDARDIZER_FILE),
                     f"{GATE_DIR}/{CONFIG_FILE}": sha256_file(tmp / GATE_DIR / CONFIG_FILE),
                     f"{MODEL_DIR}/{CONFIG_FILE}": sha256_file(tmp / MODEL_DIR / CONFIG_FILE)}
            cfg = dict(self.config)
            doc = {"format": f"{BUNDLE_FORMAT_NAME}/{BUNDLE_FORMAT_VERSION}", **cfg,
                   "config_sha256": sha256_json(cfg), "files": files}
            atomic_write_text(tmp / BUNDLE_FILE, json.dumps(doc, indent=2) + "\n")
        self.directory = d


def _hierarchy_of(structure: str | Hierarchy) -> Hierarchy:
    h = structure if isinstance(structure, Hierarchy) else builtin_hierarchy(structure)
    if sorted(h.classes) != sorted(JOINT_CLASSES):
        raise ConfigError(f"hierarchy {h.name!r} must have the 10 joint classes as leaves to be "
                          "trained from a dataset's behaviour labels")
    return h


def _summary(ds: Dataset, dp: DecisionPoints, classes: tuple[str, ...],
             y: np.ndarray, source: str | None) -> dict[str, Any]:
    counts = np.bincount(y, minlength=len(classes))
    return {"source": source or ds.source, "dataset": ds.name,
            "robot": ds.conversations[0].robot if ds.conversations else None,
            "conversations": len(ds), "turns": ds.n_turns, "decision_points": len(dp),
            "speak_points": int(dp.speak.sum()), "behaviour_points": int(len(y)),
            "class_counts": {c: int(n) for c, n in zip(classes, counts, strict=True)}}


def _history(model: Any) -> dict[str, Any] | None:
    h = getattr(model, "history_", None)
    if h is None:
        return None
    d = h.to_dict() if hasattr(h, "to_dict") else dict(h)
    return {k: d[k] for k in ("epochs_run", "best_epoch", "best_val_loss", "stopped_early")
            if k in d}


def train_bundle(dataset: Dataset, structure: str | Hierarchy = "addressee-first",
                 inference: str = "deterministic", params: Mapping[str, Any] | None = None,
                 seed: int = 0, progress: ProgressCallback | None = None,
                 source: str | None = None) -> Bundle:
    """Train the gate and one behaviour model on all of ``dataset``.

    ``params`` is a flat mapping (applies to the behaviour model) or the sections of a params
    file (``gate``, ``behaviour``, ``<structure>-<inference>``)."""
    from hibridge.models import make_model

    hierarchy = _hierarchy_of(structure)
    sections = normalise_sections(params or {}, "params")
    dp = decision_points(dataset, progress=progress)
    mask = dp.behaviour_mask
    if len(dp) < 10 or int(dp.speak.sum()) < 2 or int(mask.sum()) < 10:
        raise DataError(f"{source or dataset.source or dataset.name}: too little data to train "
                        f"({len(dp)} decision points, {int(dp.speak.sum())} robot turns, "
                        f"{int(mask.sum())} with a behaviour label; need >= 10 labelled)")
    std = Standardizer().fit(dp.X)
    X = std.transform(dp.X)

    gate = SpeakGate(sections, seed)
    gtr, gva = stratified_split(dp.speak, gate.params["val_fraction"], seed)
    gate.fit(X[gtr], dp.speak[gtr], X_val=X[gva], s_val=dp.speak[gva], progress=progress)
    p_val = gate.predict_proba(X[gva])
    s_val = dp.speak[gva]
    tpr = float(np.mean(p_val[s_val == 1] >= gate.threshold)) if (s_val == 1).any() else 0.0
    tnr = float(np.mean(p_val[s_val == 0] < gate.threshold)) if (s_val == 0).any() else 0.0

    model = make_model(hierarchy, inference, sections, seed)
    y = np.array([hierarchy.class_index[JOINT_CLASSES[b]] for b in dp.behaviour[mask]],
                 dtype=np.int64)
    Xb = X[mask]
    val_fraction = float(getattr(model, "params", {}).get("val_fraction", 0.2))
    btr, bva = stratified_split(y, val_fraction, seed)
    model.fit(Xb[btr], y[btr], X_val=Xb[bva], y_val=y[bva], progress=progress)
    hit1 = float(np.mean(model.predict_proba(Xb[bva]).argmax(1) == y[bva])) if len(bva) else 0.0

    structure_name = hierarchy.name
    config = {
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "hibridge_version": __version__,
        "structure": structure_name,
        "inference": inference,
        "model_name": f"{structure_name}-{inference}",
        "seed": int(seed),
        "params": {"gate": dict(gate.params), "behaviour": dict(model.get_params())},
        "feature_names": list(FEATURE_NAMES),
        "classes": list(hierarchy.classes),
        "hierarchy": hierarchy.to_dict(),
        "training_data": _summary(dataset, dp, hierarchy.classes, y, source),
        "validation": {
            "gate": {"rows": int(len(gva)), "balanced_accuracy": 0.5 * (tpr + tnr),
                     "threshold": gate.threshold, "history": _history(gate)},
            "model": {"rows": int(len(bva)), "hit@1": hit1, "history": _history(model)},
        },
    }
    return Bundle(gate, model, std, config)


def load_bundle(directory: str | Path) -> Bundle:
    """Read and verify a bundle written by ``Bundle.save``."""
    from hibridge.models import load_model

    d = Path(directory)
    if not d.is_dir():
        raise BundleError(f"{d} is not a hibridge bundle directory (it does not exist)")
    if not (d / BUNDLE_FILE).exists() and (d / CONFIG_FILE).exists():
        raise BundleError(f"{d} is a single model directory, not a bundle; give the directory "
                          "written by `hibridge train`")
    doc = read_json(d / BUNDLE_FILE, "hibridge bundle")
    check_format(doc.get("format"), str(d / BUNDLE_FILE), BUNDLE_FORMAT_NAME,
                 BUNDLE_FORMAT_VERSION)
    cfg = {k: v for k, v in doc.items() if k not in ("format", "config_sha256", "files")}
    if sha256_json(cfg) != doc.get("config_sha256"):
        raise BundleError(f"{d} was modified: checksum mismatch for {BUNDLE_FILE}")
    files = doc.get("files")
    if not isinstance(files, Mapping) or set(files) != {
            STANDARDIZER_FILE, f"{GATE_DIR}/{CONFIG_FILE}", f"{MODEL_DIR}/{CONFIG_FILE}"}:
        raise BundleError(f"{d / BUNDLE_FILE} is damaged: file checksums missing")
    for name, digest in files.items():
        p = d / name
        if not p.is_file():
            raise BundleError(f"{d} is incomplete: {name} is missing")
        if sha256_file(p) != digest:
            raise BundleError(f"{d} was modified or truncated: checksum mismatch for {name}")
    if cfg.get("feature_names") != list(FEATURE_NAMES):
        raise BundleError(f"{d}: the bundle's feature names differ from this hibridge's; "
                          "retrain it with this version")
    try:
        std = Standardizer.from_dict(json.loads((d / STANDARDIZER_FILE).read_text("utf-8")))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise BundleError(f"{d / STANDARDIZER_FILE} is damaged: {e}") from e
    gate = load_model(d / GATE_DIR)
    model = load_model(d / MODEL_DIR)
    if not isinstance(gate, SpeakGate) or not isinstance(model, BehaviourModel):
        raise BundleError(f"{d}: gate/ and model/ hold the wrong kinds of model")
    if list(model.classes) != cfg.get("classes"):
        raise BundleError(f"{d}: the model's classes differ from {BUNDLE_FILE}")
    return Bundle(gate, model, std, cfg, d)
