"""Explanations (paper Sec. 4.4): decision-tree surrogates of the models, decision paths in the
paper's text format, narrators (template offline, LLM) and contrastive explanations."""

from hibridge.explain.contrastive import Contrast, ContrastSplit, contrast, nearest_leaf
from hibridge.explain.explainer import (
    explain_features,
    explain_point,
    participant_names,
    resolve_point,
)
from hibridge.explain.explanation import (
    WHAT_HEADING,
    WHO_HEADING,
    Decision,
    Explanation,
    Narration,
    Narrator,
)
from hibridge.explain.narrate import TemplateNarrator
from hibridge.explain.paths import (
    GATE,
    Condition,
    DecisionPath,
    Fact,
    PathStep,
    display_label,
    extract_path,
)
from hibridge.explain.surrogates import (
    SurrogateSet,
    TreeReport,
    depth_table,
    fit_bundle_surrogates,
    fit_surrogates,
    load_surrogates,
)
from hibridge.explain.trees import TreeModel

__all__ = [
    "GATE", "WHAT_HEADING", "WHO_HEADING", "Condition", "Contrast", "ContrastSplit",
    "Decision", "Fact",
    "DecisionPath", "Explanation", "Narration", "Narrator", "PathStep", "SurrogateSet",
    "TemplateNarrator", "TreeModel", "TreeReport", "contrast", "depth_table", "display_label",
    "explain_features", "explain_point", "extract_path", "fit_bundle_surrogates",
    "fit_surrogates", "load_surrogates", "nearest_leaf", "participant_names", "resolve_point",
]
