"""Model and metric names used in ``folds.csv``, ``results.json`` and the report.

A proposed model is named ``<structure>-<inference>`` (``flat-bayesian``,
``addressee-first-deterministic``); the speak gate is ``gate``; baselines keep short names.
"""

from __future__ import annotations

from hibridge.taxonomy import GATE, INFERENCES, model_name, split_model_name

__all__ = ["GATE", "INFERENCES"]

#: Baselines that need no external service (the default set), in report order.
OFFLINE_BASELINES: tuple[str, ...] = ("majority", "prior", "logreg", "sparse-logreg", "boosting",
                                       "mlp-ensemble", "gillet")
#: Baselines in report order (offline ones first); any other non-proposed name is a baseline too.
BASELINES: tuple[str, ...] = (*OFFLINE_BASELINES, "llm")
#: The paper's Table 1 order of structures (flat, dialogue-act-first, addressee-first).
TABLE_STRUCTURES: tuple[str, ...] = ("flat", "dialogue-act-first", "addressee-first")

HIT_METRICS: tuple[str, ...] = ("hit@1", "hit@3", "hit@5")
CALIBRATION_METRICS: tuple[str, ...] = ("ece", "brier", "nll")
GATE_METRICS: tuple[str, ...] = ("balanced_accuracy", "f1", "roc_auc")
END_TO_END = "end_to_end"
#: Prefix of per-head accuracy metrics: ``head_acc:<head id>``.
HEAD_PREFIX = "head_acc:"
#: Metrics where lower is better (the report bolds the minimum for these).
LOWER_IS_BETTER: frozenset[str] = frozenset(CALIBRATION_METRICS)

_DISPLAY_STRUCTURE = {
    "flat": "Flat",
    "dialogue-act-first": "Hierarchical (DACT\u2192ADDR)",
    "addressee-first": "Hierarchical (ADDR\u2192DACT)",
}
_DISPLAY_BASELINE = {
    "majority": "Majority class",
    "prior": "Class prior",
    "logreg": "Logistic regression",
    "sparse-logreg": "Sparse logistic regression (our inputs)",
    "boosting": "Gradient boosting",
    "mlp-ensemble": "MLP ensemble (5 x 50)",
    "gillet": "Gillet et al.",
    "llm": "LLM prompt",
    GATE: "Speak gate",
}


#: ``("flat", "bayesian")`` -> ``"flat-bayesian"`` (the taxonomy's model naming).
proposed_name = model_name


#: The six proposed models in the paper's Table 1 order (deterministic block first).
PROPOSED: tuple[str, ...] = tuple(
    proposed_name(s, i) for i in INFERENCES for s in TABLE_STRUCTURES)


#: ``"addressee-first-bayesian"`` -> ``("addressee-first", "bayesian")``; None otherwise.
parse_proposed = split_model_name


def is_proposed(name: str) -> bool:
    return parse_proposed(name) is not None


def display_name(name: str) -> str:
    """Readable name for tables: ``flat-bayesian`` -> ``Flat Bayesian NN``."""
    parsed = parse_proposed(name)
    if parsed is None:
        return _DISPLAY_BASELINE.get(name, name)
    structure, inference = parsed
    s = _DISPLAY_STRUCTURE.get(structure, structure)
    kind = "Bayesian NN" if inference == "bayesian" else "NN"
    if s.startswith("Hierarchical"):
        return s.replace("Hierarchical", f"Hierarchical {kind}", 1)
    return f"{s} {kind}"


def order_models(names: list[str] | tuple[str, ...] | set[str]) -> list[str]:
    """Baselines (known order, then others alphabetically), then proposed models in Table-1
    order (unknown structures last). The gate is left out: it has no behaviour metrics."""
    names = set(names) - {GATE}
    base = [b for b in BASELINES if b in names]
    base += sorted(n for n in names if not is_proposed(n) and n not in BASELINES)
    prop = [p for p in PROPOSED if p in names]
    prop += sorted(n for n in names if is_proposed(n) and n not in PROPOSED)
    return base + prop
