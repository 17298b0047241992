"""Hyperparameters: the paper's best configurations as defaults, overridable from a file or CLI.

Defaults come from the paper's Appendix tables ``tab:hparams-det`` (speak gate and the three
deterministic models) and ``tab:hparams-bayes`` (the three Bayesian models). Where the paper is
silent (deterministic learning rate, batch size, learning-rate decay, gradient clipping, the
validation fraction, Monte-Carlo sample counts) the value is ours and marked "not in the paper"
in ``KEYS``.

Keys (all plain JSON values):

========================  =====  ==================================================================
key                       type   meaning
========================  =====  ==================================================================
hidden_layers             int    hidden layers per embedding block
hidden_units              int    neurons per hidden layer
turn_units                int    units of a turn encoder shared by the 6 window turns (0 = none)
dropout                   float  dropout rate after each hidden activation
batch_norm                bool   batch normalisation after each hidden layer (the paper's: on)
lr                        float  Adam learning rate
weight_decay              float  L2 strength (Adam's coupled weight decay); deterministic only
weight_decay_rows         float  L2 strength x training rows (> 0: weight_decay = this / rows)
class_weighted            bool   inverse-frequency class weights in the cross-entropy
ce_weight                 float  weight of the cross-entropy term of the loss
max_class_weight          float  cap of a class weight when class_weighted
aug_copies                int    noisy copies of every training row (originals are kept)
aug_noise                 float  std of the Gaussian noise on standardised numeric features
lambda_h                  float  weight of the hierarchical penalty E_p[d_H(pred, target)]
prior_std_weight          float  std of the zero-mean Gaussian prior on weights (Bayesian)
prior_std_bias            float  std of the zero-mean Gaussian prior on biases (Bayesian)
batch_size                int    minibatch size
max_epochs                int    epoch cap
patience                  int    early-stopping patience in epochs (validation loss)
lr_decay                  float  multiplicative learning-rate decay per epoch (1 = none)
grad_clip                 float  max gradient L2 norm (0 = no clipping)
val_fraction              float  class-stratified validation fraction when none is given
predictive_samples        int    weight samples S of the posterior predictive (Bayesian)
sample_seed               int    seed of the predictive's weight draws (Bayesian)
init_scale                float  initial std of the mean-field guide (Bayesian)
svi                       str    Bayesian training step: "fused" (default) or "pyro"
early_stopping            str    Bayesian stopping criterion: "accuracy" (default) or "nll"
stop_early                bool   early stopping (off = a fixed budget of max_epochs)
n_members                 int    ensemble members, each held out on its own grouped fold
prior_mix                 bool   mix with the class prior (weight fitted on held-out rows)
linear_mix                bool   mix with an L1 logistic regression of the same inputs (ditto)
tail_keep                 int    re-rank below the top N classes towards the class frequencies
recency                   float  input weight recency**k of the window turn k turns before the last
participation             bool   append participation summaries (speaking-time shares) to the inputs
log_seconds               bool   z-score the seconds columns after a log1p
last_turn                 bool   append the last turn's grouped flags (a person spoke, act leaf)
aug_permute               bool   train on the human slots renumbered at random each epoch
========================  =====  ==================================================================

A params file (JSON or YAML) is either *flat* (keys above; they apply to the behaviour model)
or has *sections*: ``gate``, ``behaviour`` (any behaviour model) and model names such as
``flat-deterministic`` or ``addressee-first-bayesian`` (more specific wins).
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hibridge.errors import ConfigError, HyperparameterError
from hibridge.taxonomy import INFERENCES, STRUCTURES, model_name

KINDS: tuple[str, ...] = ("gate", "behaviour")

#: key -> (type, description)
KEYS: dict[str, tuple[type, str]] = {
    "hidden_layers": (int, "hidden layers per embedding block"),
    "hidden_units": (int, "neurons per hidden layer"),
    "turn_units": (int, "units of a turn encoder shared by the six window turns (Linear -> "
                        "ReLU on each turn's 23 columns, concatenated); 0 = off, the window's "
                        "columns go to the first layer as they are (not in the paper: 0)"),
    "dropout": (float, "dropout rate in [0, 1)"),
    "batch_norm": (bool, "batch normalisation after each hidden layer's dropout, as in the "
                         "paper's architecture; off = the hidden activations as they are"),
    "lr": (float, "Adam learning rate (deterministic: not in the paper, 1e-3)"),
    "weight_decay": (float, "L2 regularisation strength"),
    "weight_decay_rows": (float, "L2 strength times the training rows: > 0 sets weight_decay "
                                 "to this / the rows a net trains on, so the penalty weakens "
                                 "as data grows, as a Gaussian prior's does; 0 = weight_decay "
                                 "as given; deterministic only (not in the paper: 0)"),
    "class_weighted": (bool, "class-weighted cross-entropy"),
    "ce_weight": (float, "weight of the cross-entropy term"),
    "max_class_weight": (float, "cap of the class weights"),
    "aug_copies": (int, "noisy copies per training row"),
    "aug_noise": (float, "std of the augmentation noise"),
    "lambda_h": (float, "hierarchical penalty coefficient"),
    "prior_std_weight": (float, "prior std of weights"),
    "prior_std_bias": (float, "prior std of biases"),
    "batch_size": (int, "minibatch size (not in the paper: 128 deterministic, 64 Bayesian)"),
    "max_epochs": (int, "maximum number of epochs"),
    "patience": (int, "early-stopping patience in epochs"),
    "lr_decay": (float, "per-epoch learning-rate decay factor (not in the paper)"),
    "grad_clip": (float, "max gradient norm, 0 = off (not in the paper, 5.0)"),
    "val_fraction": (float, "validation fraction (paper: 0.2)"),
    "predictive_samples": (int, "posterior predictive weight samples (not in the paper, 100)"),
    "sample_seed": (int, "seed of the posterior predictive's weight draws (not in the paper)"),
    "init_scale": (float, "initial guide std (not in the paper, 0.03)"),
    "svi": (str, "Bayesian SVI step: fused (one flat-vector step, closed-form KL) or pyro "
                 "(Pyro Trace_ELBO per site); not in the paper, fused"),
    "stop_early": (bool, "early stopping on the validation split (restoring the best epoch); "
                         "off = a fixed budget of max_epochs, keeping the last epoch (not in "
                         "the paper: on)"),
    "n_members": (int, "ensemble members, each trained on its own grouped validation fold "
                       "and averaged (not in the paper: 1)"),
    "prior_mix": (bool, "mix the prediction with the class prior, weight fitted on the "
                        "members' held-out validation predictions (not in the paper: off)"),
    "linear_mix": (bool, "mix the prediction with an L1 logistic regression (C = 0.3) of the "
                         "same inputs, one fitted beside each ensemble member on its training "
                         "part; its weight fitted with the prior's on the members' held-out "
                         "predictions; behaviour models only (not in the paper: off)"),
    "tail_keep": (int, "keep the top N classes of every prediction as they are and share the "
                       "mass of the rest as p^(1-t) x the smoothed class frequencies^t, t "
                       "fitted on the members' held-out predictions, so a 4th or 5th choice "
                       "is not ranked on a network's noise; 0 = off; behaviour models only "
                       "(not in the paper: 0)"),
    "recency": (float, "input weight of a window turn k turns older than the last one is "
                       "recency**k (after standardisation; a prior that older turns matter "
                       "less); 1 = all turns alike (not in the paper: 1)"),
    "participation": (bool, "append participation summaries to the inputs: each participant's "
                            "share of the seconds spoken and addressed, the humans' shares "
                            "sorted, how many have spoken, the spread between the most and "
                            "least active (hibridge.features.PARTICIPATION_FEATURES); not in "
                            "the paper: off"),
    "log_seconds": (bool, "z-score the 32 seconds columns (durations, pauses, graph totals) "
                          "after a log1p: they are heavy-tailed (not in the paper: off)"),
    "last_turn": (bool, "append the last turn's grouped flags to the inputs: a person (any "
                        "slot) spoke / was addressed, its act was a question, an answer or an "
                        "acknowledgement of any kind (hibridge.features.LAST_TURN_FEATURES); "
                        "not in the paper: off"),
    "aug_permute": (bool, "each epoch, every training row with its human slots renumbered at "
                          "random (the numbering is arbitrary; same cost per epoch); not in the "
                          "paper: off"),
    "early_stopping": (str, "Bayesian early-stopping criterion on the validation split: "
                            "accuracy (top-1 error of the predictive mean, NLL breaks ties) or "
                            "nll; not in the paper, accuracy (measured: nll can stop at the "
                            "initialisation on small folds)"),
}

#: Allowed values of the string-valued keys.
CHOICES: dict[str, tuple[str, ...]] = {"svi": ("fused", "pyro"),
                                        "early_stopping": ("accuracy", "nll")}

# Shared training defaults that the paper does not state (documented above).
_DET_TRAINING: dict[str, Any] = {
    "lr": 1e-3, "batch_size": 128, "max_epochs": 1000, "patience": 15, "lr_decay": 0.99,
    "grad_clip": 5.0, "val_fraction": 0.2, "n_members": 1, "prior_mix": False,
    "stop_early": True, "recency": 1.0, "aug_permute": False, "participation": False,
    "log_seconds": False, "last_turn": False, "batch_norm": True, "weight_decay_rows": 0.0,
}
_BAYES_TRAINING: dict[str, Any] = {
    "batch_size": 64, "max_epochs": 1000, "patience": 100, "lr_decay": 0.999,
    "grad_clip": 5.0, "val_fraction": 0.2, "predictive_samples": 100, "sample_seed": 0,
    "init_scale": 0.03, "svi": "fused", "early_stopping": "accuracy", "n_members": 1,
    "prior_mix": False, "stop_early": True, "recency": 1.0, "aug_permute": False,
    "participation": False, "log_seconds": False, "last_turn": False, "batch_norm": True,
}
#: Behaviour models only (the gate has no turn encoder).
_BEHAVIOUR_ONLY: dict[str, Any] = {"turn_units": 0, "linear_mix": False, "tail_keep": 0}

#: Speak/no-speak gate (tab:hparams-det, first column).
GATE_DEFAULTS: dict[str, Any] = {
    "hidden_layers": 1, "hidden_units": 75, "dropout": 0.2, "weight_decay": 0.1,
    "aug_copies": 3, "aug_noise": 0.05, **_DET_TRAINING,
}

_DET_TABLE: dict[str, dict[str, Any]] = {
    "flat": {"hidden_layers": 1, "hidden_units": 25, "dropout": 0.6, "weight_decay": 0.1,
             "class_weighted": False, "ce_weight": 0.5, "max_class_weight": 2.0,
             "aug_copies": 3, "aug_noise": 0.05, "lambda_h": 0.0},
    "addressee-first": {"hidden_layers": 1, "hidden_units": 50, "dropout": 0.4,
                        "weight_decay": 1e-4, "class_weighted": False, "ce_weight": 0.5,
                        "max_class_weight": 2.0, "aug_copies": 3, "aug_noise": 0.02,
                        "lambda_h": 0.0},
    "dialogue-act-first": {"hidden_layers": 1, "hidden_units": 50, "dropout": 0.4,
                           "weight_decay": 1e-4, "class_weighted": False, "ce_weight": 0.5,
                           "max_class_weight": 2.0, "aug_copies": 3, "aug_noise": 0.02,
                           "lambda_h": 0.0},
}

_BAYES_TABLE: dict[str, dict[str, Any]] = {
    "flat": {"hidden_layers": 1, "hidden_units": 50, "dropout": 0.6, "lr": 1e-3,
             "prior_std_weight": 4.0, "prior_std_bias": 2.0, "aug_copies": 2,
             "aug_noise": 0.04, "ce_weight": 1.0, "lambda_h": 4.0},
    "addressee-first": {"hidden_layers": 2, "hidden_units": 75, "dropout": 0.2, "lr": 1e-4,
                        "prior_std_weight": 3.0, "prior_std_bias": 5.0, "aug_copies": 3,
                        "aug_noise": 0.04, "ce_weight": 0.5, "lambda_h": 8.0},
    "dialogue-act-first": {"hidden_layers": 2, "hidden_units": 25, "dropout": 0.4, "lr": 2e-4,
                           "prior_std_weight": 3.0, "prior_std_bias": 2.0, "aug_copies": 2,
                           "aug_noise": 0.04, "ce_weight": 1.0, "lambda_h": 8.0},
}
# Class weighting is not in the Bayesian table: off by default, available (not in the paper).
_BAYES_EXTRA: dict[str, Any] = {"class_weighted": False, "max_class_weight": 2.0}

#: The fallback for user-defined hierarchies: the hierarchical (addressee-first) settings.
_CUSTOM_STRUCTURE = "addressee-first"


#: The sections of the six behaviour models (each also reads ``behaviour``).
MODEL_SECTIONS: tuple[str, ...] = tuple(model_name(s, i) for s in STRUCTURES for i in INFERENCES)
#: Section names allowed in a params file.
SECTIONS: tuple[str, ...] = ("gate", "behaviour", *MODEL_SECTIONS)


def default_params(kind: str, structure: str | None = None,
                   inference: str = "deterministic") -> dict[str, Any]:
    """A fresh copy of the defaults of the gate or of one behaviour model. A structure that is
    not built in (a user-defined hierarchy) gets the hierarchical defaults."""
    if kind == "gate":
        return dict(GATE_DEFAULTS)
    if kind != "behaviour":
        raise ConfigError(f"unknown model kind {kind!r}; choose one of {', '.join(KINDS)}")
    if inference not in INFERENCES:
        raise ConfigError(
            f"unknown inference {inference!r}; choose one of {', '.join(INFERENCES)}")
    key = structure if structure in STRUCTURES else _CUSTOM_STRUCTURE
    if inference == "deterministic":
        return {**_DET_TABLE[key], **_DET_TRAINING, **_BEHAVIOUR_ONLY}
    return {**_BAYES_TABLE[key], **_BAYES_EXTRA, **_BAYES_TRAINING, **_BEHAVIOUR_ONLY}


def coerce_value(value: Any, typ: type) -> Any:
    """``value`` read as ``typ`` (bool, int, float or str), or None when it is not one; the
    ONE reading of a hyperparameter's type, for the nets (``KEYS``) and the baselines (each
    key as its default's type). A whole float (``200.0``) is an int, an int is a float, the
    string ``"1e-3"`` is a float (YAML 1.1 reads it as a string), numpy scalars count as the
    Python kind they stand for, and a bool is never a number. A float may come back NaN or
    infinite: each caller refuses that in its own words."""
    if typ is bool:
        return bool(value) if isinstance(value, bool | np.bool_) else None
    if typ is str:
        return value if isinstance(value, str) else None
    if typ not in (int, float):
        raise TypeError(f"no reading of hyperparameters of type {typ.__name__}")
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, numbers.Integral):
        try:
            return typ(value)
        except OverflowError:  # an int too large for a float
            return None
    if isinstance(value, float | np.floating):
        if typ is float:
            return float(value)
        return int(value) if float(value).is_integer() else None
    if typ is float and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _coerce(key: str, value: Any, where: str) -> Any:
    typ = KEYS[key][0]
    out = coerce_value(value, typ)
    if out is None:
        raise HyperparameterError(f"{where}: {key} must be {typ.__name__}, got {value!r}")
    if typ is float and not math.isfinite(out):
        raise HyperparameterError(f"{where}: {key} must be a finite number, got {value!r}")
    return out


#: Upper bounds of the size hyperparameters: far above any sensible setting, low enough that a
#: typo (or a forged file) is refused before it tries to allocate gigabytes.
MAX_SIZES: dict[str, int] = {
    "hidden_layers": 64, "hidden_units": 65_536, "batch_size": 1_000_000, "aug_copies": 1_000,
    "predictive_samples": 100_000, "max_epochs": 1_000_000, "patience": 1_000_000,
    "turn_units": 65_536, "tail_keep": 1_000,
}


def _check_range(key: str, value: Any, where: str) -> None:
    bad = None
    if key in MAX_SIZES and isinstance(value, int) and value > MAX_SIZES[key]:
        raise HyperparameterError(f"{where}: {key} must be <= {MAX_SIZES[key]:,}, got {value!r}")
    if key == "dropout" and not 0.0 <= value < 1.0:
        bad = "in [0, 1)"
    elif key == "val_fraction" and not 0.0 < value < 1.0:
        bad = "in (0, 1)"
    elif key in ("hidden_layers", "hidden_units", "batch_size", "max_epochs", "patience",
                 "predictive_samples", "n_members") and value < 1:
        bad = ">= 1"
    elif key in ("lr", "prior_std_weight", "prior_std_bias", "max_class_weight",
                 "init_scale") and value <= 0:
        bad = "> 0"
    elif key in ("lr_decay", "recency") and not 0.0 < value <= 1.0:
        bad = "in (0, 1]"
    elif key in ("weight_decay", "weight_decay_rows", "aug_copies", "aug_noise", "lambda_h",
                 "grad_clip", "ce_weight", "sample_seed", "turn_units", "tail_keep") and value < 0:
        bad = ">= 0"
    elif key in CHOICES and value not in CHOICES[key]:
        bad = f"one of {', '.join(CHOICES[key])}"
    if bad:
        raise HyperparameterError(f"{where}: {key} must be {bad}, got {value!r}")


def check_consistent(params: Mapping[str, Any], where: str = "params") -> None:
    """Refuse settings that contradict each other: ``weight_decay_rows`` replaces
    ``weight_decay``, so both above 0 would silently ignore one of them."""
    if float(params.get("weight_decay", 0.0)) > 0 and \
            float(params.get("weight_decay_rows", 0.0)) > 0:
        raise HyperparameterError(
            f"{where}: weight_decay {params['weight_decay']:g} and weight_decay_rows "
            f"{params['weight_decay_rows']:g} are both set, and weight_decay_rows replaces "
            "weight_decay; set weight_decay_rows=0 to use weight_decay (the ours preset "
            "sets weight_decay_rows for the deterministic behaviour nets), or weight_decay=0")


def validate_params(values: Mapping[str, Any], allowed: Iterable[str],
                    where: str = "params") -> dict[str, Any]:
    """Type-check and range-check ``values``; unknown keys name the allowed ones."""
    allowed = list(allowed)
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key not in allowed:
            raise ConfigError(f"{where}: unknown hyperparameter {key!r}; allowed: "
                              f"{', '.join(allowed)}")
        v = _coerce(key, value, where)
        _check_range(key, v, where)
        out[key] = v
    return out


def load_params(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a JSON or YAML params file into sections ``{section: {key: value}}``.

    A flat file becomes the ``behaviour`` section. Every key is checked against the keys any
    model knows (the model-specific check happens in ``resolve_params``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: params file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: cannot read params file: {e}") from e
    is_json = p.suffix.lower() == ".json"
    try:
        data = None if not text.strip() else json.loads(text) if is_json else yaml.safe_load(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{p}:{e.lineno}: invalid JSON: {e.msg}") from e
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{p}{line}: invalid YAML: {getattr(e, 'problem', e)}") from e
    if data is None:  # no text, or only comments: a mistake (a wrong or truncated file)
        raise ConfigError(f"{p}: params file is empty; give hyperparameters (e.g. "
                          f"'hidden_units: 64') or leave out --params")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p}: a params file must hold a mapping of hyperparameters")
    # JSON is YAML (its tabs expanded: JSON has none inside strings), so one finder serves both
    return normalise_sections(data, str(p),
                              _yaml_key_lines(text.expandtabs() if is_json else text, str(p)))


#: Where each key of a params file is: (key,) or (section, key) -> line (1-based).
KeyLines = Mapping[tuple[str, ...], int]


def _yaml_key_lines(text: str, where: str = "params") -> dict[tuple[str, ...], int]:
    """The line of each top-level key and of each key of a top-level mapping, from the node
    marks of PyYAML's ``compose``, of a YAML or a JSON text. A key given twice in one mapping
    (at any depth) is a ConfigError ``where:LINE: duplicate key 'k' (first at line N)``:
    ``safe_load`` and ``json.loads`` would silently keep the last one."""
    out: dict[tuple[str, ...], int] = {}
    try:
        root = yaml.compose(text)
    except yaml.YAMLError:  # safe_load read it; lines are a courtesy
        return out
    _refuse_duplicate_keys(root, where)
    if not isinstance(root, yaml.MappingNode):
        return out
    for key, value in root.value:
        out[(str(key.value),)] = key.start_mark.line + 1
        if isinstance(value, yaml.MappingNode):
            for k2, _ in value.value:
                out[(str(key.value), str(k2.value))] = k2.start_mark.line + 1
    return out


def _refuse_duplicate_keys(node: Any, where: str, section: str | None = None) -> None:
    """Raise a ConfigError at the second occurrence of a key within any mapping of ``node``
    (a composed YAML/JSON tree), naming the line of the first."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            name = str(key.value)
            line = key.start_mark.line + 1
            if isinstance(key, yaml.ScalarNode) and name in seen:
                inside = f" in section {section!r}" if section is not None else ""
                raise ConfigError(f"{where}:{line}: duplicate key {name!r}{inside} (first at "
                                  f"line {seen[name]}); keep only one of them")
            seen.setdefault(name, line)
            _refuse_duplicate_keys(value, where, name)
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            _refuse_duplicate_keys(item, where, section)


def normalise_sections(data: Mapping[str, Any], where: str = "params",
                       lines: KeyLines | None = None) -> dict[str, dict[str, Any]]:
    """Flat mapping -> ``{"behaviour": ...}``; sectioned mapping checked section by section.
    ``lines``: where each key is in the file ``where`` (:func:`load_params`), so a problem
    with a key is ``file:line: ...``."""
    if not data:
        return {}
    lines = lines or {}

    def at(*path: Any) -> str:
        """``where``, with the line of the key at ``path`` when known (``file:line``)."""
        line = lines.get(tuple(str(k) for k in path))
        return where if line is None else f"{where}:{line}"

    baselines = _baseline_sections()
    known = (*SECTIONS, *baselines)
    sectioned = [k for k in data if k in known]
    if sectioned and len(sectioned) != len(data):
        odd = [k for k in data if k not in known]
        raise ConfigError(f"{at(odd[0])}: mixes sections and plain keys "
                          f"({', '.join(map(str, odd))}); put every key in a section: "
                          f"{', '.join(known)}")
    flat = not sectioned
    if flat:
        data = {"behaviour": data}
    out: dict[str, dict[str, Any]] = {}
    for section, values in data.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"{at(section)}: section {section!r} must be a mapping")
        if section in baselines:  # checked against the baseline's own defaults when built
            out[section] = dict(values)
            continue
        allowed = GATE_DEFAULTS if section == "gate" else list(KEYS)
        # key by key, so that a problem names the line of its key
        out[section] = {}
        for key, value in values.items():
            loc = at(*((key,) if flat else (section, key)))
            label = f"{where} [{section}]" if loc == where else f"{loc}: [{section}]"
            out[section].update(validate_params({key: value}, allowed, label))
    return out


def check_sections_apply(path: str | Path, sections: Mapping[str, Any],
                         runs: Sequence[str]) -> None:
    """Refuse a params file none of whose sections applies to what a command runs (``runs``:
    its model names, ``gate`` included when it trains one): ``tune --model flat-bayesian``
    writes a ``flat-bayesian:`` section, and ``train`` of another model trained the defaults
    without a word. The message says how to run what the file is for."""
    applies = set(runs) | ({"behaviour"} if set(runs) & set(MODEL_SECTIONS) else set())
    if not sections or applies & set(sections):
        return
    hints = []
    for name in sorted(sections):
        if name == "gate":
            hints.append("the gate section needs the speak gate (leave out --no-gate)")
        elif name in MODEL_SECTIONS:
            structure, inference = name.rsplit("-", 1)
            flag = " --bayesian" if inference == "bayesian" else ""
            hints.append(f"{name} is what `train --structure {structure}{flag}` trains")
        elif name == "behaviour":
            hints.append("the behaviour section is for the six behaviour models")
        else:
            hints.append(f"{name} is a baseline: `evaluate --baselines {name}` runs it")
    given, ran = ", ".join(sorted(sections)), ", ".join(sorted(runs))
    what = (f"none of its sections ({given}) applies to what this runs ({ran})"
            if len(sections) > 1 else
            f"its section ({given}) applies to none of what this runs ({ran})")
    raise ConfigError(f"{path}: {what}; {'; '.join(hints)}")


def _baseline_sections() -> tuple[str, ...]:
    """Baseline names, also allowed as params-file sections (e.g. ``gillet:`` from
    ``hibridge tune``); imported lazily because the baselines import this module."""
    from hibridge.estimators import baseline_names

    return baseline_names()


def resolve_params(kind: str, structure: str | None = None, inference: str = "deterministic",
                   overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Defaults of one model updated by ``overrides``.

    ``overrides`` is a flat mapping of keys, or the sections returned by ``load_params``
    (``gate`` for the gate; ``behaviour`` then the model's own section for a behaviour
    model). Keys the model does not use are a ConfigError naming the allowed ones."""
    params = default_params(kind, structure, inference)
    if not overrides:
        return params
    sections = (*SECTIONS, *_baseline_sections())
    if all(k in sections for k in overrides):
        if kind == "gate":
            chosen = [overrides.get("gate", {})]
        else:
            chosen = [overrides.get("behaviour", {})]
            if structure is not None:
                chosen.append(overrides.get(model_name(structure, inference), {}))
    else:
        chosen = [overrides]
    label = "gate" if kind == "gate" else model_name(structure or "custom", inference)
    for values in chosen:
        params.update(validate_params(values, params, f"params for {label}"))
    check_consistent(params, f"params for {label}")
    return params


def parse_set(items: Iterable[str], check: bool = True) -> dict[str, Any]:
    """CLI ``--set key=value`` pairs; values are parsed as YAML scalars (``64``, ``0.1``,
    ``true``) and, with ``check``, checked against the proposed models' and the gate's keys
    (a baseline's keys are its own: the caller checks those)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        if not check:
            out[key] = value
            continue
        if key not in KEYS:
            raise ConfigError(f"--set: unknown hyperparameter {key!r}; allowed: "
                              f"{', '.join(KEYS)}")
        out[key] = _coerce(key, value, "--set")
    return out


# -- presets ---------------------------------------------------------------------------------

#: ``paper``: the paper's Appendix tables exactly; ``ours``: chosen by the documented selection
#: of ``benchmarks/defaults.py`` over several datasets (README, "Choosing the defaults").
PRESETS: tuple[str, ...] = ("ours", "paper")
DEFAULT_PRESET = "ours"

#: What ``ours`` changes relative to ``paper``, by (kind, inference); applied to every structure
#: unless a structure-specific entry exists under (kind, inference, structure).
#: Why (README, "Choosing the defaults"): early stopping on the small grouped validation folds
#: of HRI corpora stops the paper's nets after ~20 epochs, under-fitted; a fixed budget with an
#: L2 of logistic regression's size, an ensemble whose members are each held out on their own
#: grouped fold, and a prior mixture fitted on those held-out predictions generalised better
#: on SPRING, AMI and the simulator. Bayesian: a tempered ELBO (likelihood x 3, i.e. KL / 3;
#: round 1-3: x 10) with a N(0, 0.5^2) prior. Older window turns weighted recency**age (0.35)
#: and the human slots renumbered at random each epoch (their numbering is arbitrary) helped
#: on every dataset, and so did the participation summaries (shares of speaking time) as extra
#: inputs; then (round 4) seconds after a log1p and the last turn's grouped flags as inputs.
_OURS_COMMON: dict[str, Any] = {
    "hidden_layers": 1, "hidden_units": 32, "lr": 1e-2, "lr_decay": 1.0, "lambda_h": 0.0,
    "aug_copies": 0, "batch_size": 64, "max_epochs": 100, "stop_early": False, "n_members": 5,
    "prior_mix": True, "recency": 0.35, "aug_permute": True, "participation": True,
    "log_seconds": True, "last_turn": True,
    # round 11: below the top 3 the tail re-ranked towards the class frequencies, its
    # exponent fitted on the members' held-out rows (Hit@1-3 unchanged by construction;
    # fewer models below the prior's Hit@5; docs/decisions.md, round 11)
    "tail_keep": 3,
}
_OURS: dict[tuple[str, ...], dict[str, Any]] = {
    # the gate keeps the paper's settings but for the recency prior (ROC-AUC up on SPRING,
    # AMI and mall/moderator/clinic at 20 conversations; balanced accuracy within 0.005 on the
    # real data, +0.02-0.03 on the simulator), and (round 4) seconds after a log1p with the
    # last turn's grouped flags (README, "Choosing the defaults")
    ("gate", "deterministic"): {"recency": 0.35, "log_seconds": True, "last_turn": True},
    # round 13: the L2 weakens with the data, weight_decay = 12 / the rows a member trains on
    # (SPRING ~0.05, mall60 ~0.02; round 1-12: a fixed 0.01): the best mean of the selection,
    # fewer nets below the prior's Hit@5, smoother nets the surrogate trees imitate better
    ("behaviour", "deterministic"): {**_OURS_COMMON, "dropout": 0.3, "weight_decay": 0.0,
                                     "weight_decay_rows": 12.0, "ce_weight": 1.0,
                                     "class_weighted": False},
    ("behaviour", "bayesian"): {**_OURS_COMMON, "dropout": 0.0, "ce_weight": 3.0,
                                "prior_std_weight": 0.5, "prior_std_bias": 0.5,
                                "init_scale": 0.05, "grad_clip": 50.0,
                                "class_weighted": False},
    # round 7: the flat Bayesian net reads each window turn through one shared 8-unit
    # encoder (better on 8 of 10 selection datasets; neutral or worse for the hierarchies and
    # the deterministic nets, which keep the plain first layer; README, "Choosing the defaults")
    ("behaviour", "bayesian", "flat"): {"turn_units": 8},
}


def preset_params(preset: str, kind: str, structure: str | None = None,
                  inference: str = "deterministic") -> dict[str, Any]:
    """The defaults of one model under ``preset`` (a fresh dict)."""
    if preset not in PRESETS:
        raise HyperparameterError(f"unknown preset {preset!r}; choose one of "
                                  f"{', '.join(PRESETS)}")
    params = default_params(kind, structure, inference)
    if preset == "ours":
        key = structure if structure in STRUCTURES else _CUSTOM_STRUCTURE
        params.update(_OURS.get((kind, inference), {}))
        params.update(_OURS.get((kind, inference, key), {}))
    return params
