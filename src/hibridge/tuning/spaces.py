"""Search spaces of the tunable models (paper Sec. 5.3, the Appendix tables).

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
gate               recency (not in the paper)      {1, 0.5, 0.35, 0.2}        1
gate               participation (not in paper)    {False, True}              False
gate               log_seconds, last_turn (not     {False, True}              False, False
                   in the paper)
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
deterministic      recency, participation,         as the gate                1, False, False,
                   log_seconds, last_turn                                     False
deterministic      aug_permute (not in the paper)  {False, True}              False
deterministic      turn_units (not in the paper)   {0, 8, 16}                 0
bayesian           hidden_layers                   int 1..3                   1, 2
bayesian           hidden_units                    25..100 step 25            50, 75, 25
bayesian           dropout                         0.0..0.7 step 0.1          0.6, 0.2, 0.4
bayesian           lr                              log 5e-5..1e-2             1e-3, 1e-4, 2e-4
bayesian           prior_std_weight                0.5..6.0 step 0.5          4, 3
bayesian           prior_std_bias                  0.5..6.0 step 0.5          2, 5
bayesian           aug_copies                      int 0..5                   2, 3
bayesian           aug_noise                       0.0..0.1 step 0.01         0.04
bayesian           ce_weight                       {0.25, 0.5, 0.75, 1, 2,    1.0, 0.5
                                                   3, 5, 10}
bayesian           lambda_h                        0.0..10.0 step 0.5         4, 8
bayesian           recency, participation,         as the deterministic nets  1, False, False,
                   log_seconds, last_turn,                                    False, False, 0
                   aug_permute, turn_units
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

The input keys that are not in the paper (``hibridge.models.params``: recency, participation,
log_seconds, last_turn, aug_permute, turn_units; ``ours`` uses recency 0.35, turns the others
on and gives the flat Bayesian net a turn encoder of 8 units) are
searched too, so a study can confirm or overturn that choice on its own data. The
deterministic learning rate is not tuned (the paper does not list it); Gillet's loss
(cross-entropy) and "use decision threshold" (False) are fixed, as in the paper's best settings
and our implementation. Unlisted keys keep their defaults (``hibridge.models.params``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import optuna

from hibridge.errors import ConfigError
from hibridge.evaluation.names import GATE
from hibridge.taxonomy import INFERENCES, STRUCTURES, model_name

#: Every model ``tune`` accepts: the gate, the six proposed models and Gillet et al.'s baseline
#: (the keys of ``SEARCH_SPACES``, in this order).
TUNABLE_MODELS: tuple[str, ...] = (
    (GATE,) + tuple(model_name(s, i) for i in INFERENCES for s in STRUCTURES) + ("gillet",))

_UNITS = tuple(range(25, 101, 25))
_L2 = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1)
_CE_WEIGHTS = (0.25, 0.5, 0.75, 1.0)
#: The Bayesian nets' likelihood weight also above 1 (a tempered ELBO: KL / ce_weight), as
#: ``ours`` uses (not in the paper's range).
_BAYES_CE_WEIGHTS = (*_CE_WEIGHTS, 2.0, 3.0, 5.0, 10.0)
_RECENCY = (1.0, 0.5, 0.35, 0.2)
_TURN_UNITS = (0, 8, 16)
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


def _inputs(trial: optuna.Trial, behaviour: bool) -> dict[str, Any]:
    """The input choices beyond the paper (the window's recency prior, the participation
    summaries, seconds after a log1p, the last turn's grouped flags and, for behaviour models,
    training on renumbered human slots)."""
    p = {"recency": trial.suggest_categorical("recency", _RECENCY),
         "participation": trial.suggest_categorical("participation", (False, True)),
         "log_seconds": trial.suggest_categorical("log_seconds", (False, True)),
         "last_turn": trial.suggest_categorical("last_turn", (False, True))}
    if behaviour:
        p["aug_permute"] = trial.suggest_categorical("aug_permute", (False, True))
        p["turn_units"] = trial.suggest_categorical("turn_units", _TURN_UNITS)
    return p


def _space_gate(trial: optuna.Trial) -> dict[str, Any]:
    return {**_common(trial), **_inputs(trial, behaviour=False),
            "weight_decay": trial.suggest_categorical("weight_decay", _L2),
            "weight_decay_rows": 0.0, **_augmentation(trial)}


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
    p["weight_decay_rows"] = 0.0  # the paper's plain L2 is what is searched
    p["class_weighted"] = trial.suggest_categorical("class_weighted", (False, True))
    p["ce_weight"] = trial.suggest_categorical("ce_weight", _CE_WEIGHTS)
    if p["class_weighted"]:
        p["max_class_weight"] = trial.suggest_float("max_class_weight", 1.0, 5.0, step=0.5)
    p.update(_augmentation(trial))
    p["lambda_h"] = trial.suggest_float("lambda_h", 0.0, 10.0, step=0.5)
    p.update(_inputs(trial, behaviour=True))
    return p


def _space_bayesian(trial: optuna.Trial) -> dict[str, Any]:
    p = _common(trial)
    p["lr"] = trial.suggest_float("lr", 5e-5, 1e-2, log=True)
    p["prior_std_weight"] = trial.suggest_float("prior_std_weight", 0.5, 6.0, step=0.5)
    p["prior_std_bias"] = trial.suggest_float("prior_std_bias", 0.5, 6.0, step=0.5)
    p["ce_weight"] = trial.suggest_categorical("ce_weight", _BAYES_CE_WEIGHTS)
    p.update(_augmentation(trial))
    p["lambda_h"] = trial.suggest_float("lambda_h", 0.0, 10.0, step=0.5)
    p.update(_inputs(trial, behaviour=True))
    return p


#: model name -> its search space (module docstring): the one table the tuner reads.
SEARCH_SPACES: dict[str, Callable[[optuna.Trial], dict[str, Any]]] = {
    GATE: _space_gate,
    **{model_name(s, i): (_space_bayesian if i == "bayesian" else _space_deterministic)
       for i in INFERENCES for s in STRUCTURES},
    "gillet": _space_gillet,
}


class _Pinned:
    """A trial whose ``suggest_*`` give a pinned key its value instead of drawing it: the
    sampler never sees the key, and a branch it switches (``class_weighted``, Gillet's second
    layer) is the pinned one."""

    def __init__(self, trial: Any, pinned: Mapping[str, Any]):
        self._trial, self._pinned = trial, pinned

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._trial, name)
        if not name.startswith("suggest_"):
            return attr

        def suggest(param: str, *args: Any, **kwargs: Any) -> Any:
            if param not in self._pinned:
                return attr(param, *args, **kwargs)
            value = self._pinned[param]  # a model value: Gillet's widths as the space's text
            return "-".join(map(str, value)) if param in _GILLET_WIDTHS and \
                isinstance(value, list | tuple) else value

        return suggest


def suggest_params(trial: optuna.Trial, model: str,
                   pinned: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Sample one configuration of ``model``'s search space (module docstring) and return it
    as the model's own hyperparameters; a key of ``pinned`` (``tune --set``) is not drawn but
    takes its value, also where the space sets it without drawing (``weight_decay_rows``)."""
    pinned = dict(pinned or {})
    space = SEARCH_SPACES[check_model(model)]
    params = to_model_params(model, space(_Pinned(trial, pinned) if pinned else trial))
    return {k: pinned.get(k, v) for k, v in params.items()}


@functools.cache
def searched_keys(model: str) -> frozenset[str]:
    """The hyperparameters a trial of ``model`` sets (the keys of :func:`suggest_params`,
    over enough random draws to meet every branch of a conditional space; once per model
    and process)."""
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # not "A new study created"
    try:
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    finally:
        optuna.logging.set_verbosity(verbosity)
    keys: set[str] = set()
    for _ in range(32):
        keys |= set(suggest_params(study.ask(), model))
    return frozenset(keys)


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
