"""Contrastive explanations (the paper's future work): why the chosen behaviour rather than the
runner-up.

The two behaviours' hierarchy paths share a prefix and part at one head (for a flat model, the
root). At that head's surrogate tree we look for the *nearest* leaf predicting the runner-up's
branch: among all leaves predicting it, the one whose root-to-leaf conditions the point violates
fewest times (ties: smallest total distance of the point's values to the violated thresholds, in
raw units). The violated conditions are the splits that separate the two behaviours: change those
features past their thresholds and the surrogate would choose the alternative.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hibridge.errors import DataError
from hibridge.explain.explanation import Explanation
from hibridge.explain.inputs import is_numeric
from hibridge.explain.narrate import act_phrase, addressee_phrase, condition_phrase, decision_parts
from hibridge.explain.paths import PathStep, display_label, nearest_route
from hibridge.explain.surrogates import SurrogateSet
from hibridge.explain.trees import TreeModel


@dataclass(frozen=True)
class ContrastSplit:
    """A split the point would have to cross (``needed`` direction) to reach the alternative."""

    step: PathStep  # the split as the point takes it now
    needed: str  # "left" or "right"

    def render(self, units: bool = True) -> str:
        s = self.step
        v, t = s.shown(units)
        op = "<=" if self.needed == "left" else ">"
        return (f"Node {s.node}: {s.feature} = {v}, would need {op} {t} "
                f"-> go {self.needed}")

    def to_dict(self) -> dict[str, Any]:
        return {**self.step.to_dict(), "needed": self.needed}


@dataclass(frozen=True)
class Contrast:
    """Why ``chosen`` rather than ``alternative``.

    ``head`` is where their hierarchy paths part, ``chosen_branch``/``alternative_branch`` the
    children taken there, ``head_p_*`` the head's conditional probabilities of the two branches
    and ``p_*`` the joint probabilities. ``leaf`` is where the point lands in the head's
    surrogate, ``target_leaf`` the nearest leaf predicting the alternative branch (None if the
    surrogate never predicts it) and ``splits`` the conditions separating the two."""

    chosen: str
    alternative: str
    p_chosen: float
    p_alternative: float
    head: str
    chosen_branch: str
    alternative_branch: str
    head_p_chosen: float
    head_p_alternative: float
    leaf: int
    target_leaf: int | None
    splits: tuple[ContrastSplit, ...]

    def render_text(self, units: bool = True) -> str:
        lines = [
            f"Why {display_label(self.chosen)} rather than {display_label(self.alternative)}?",
            f"Joint probabilities: {self.p_chosen:.3f} vs {self.p_alternative:.3f}",
            f"They part at head '{self.head}': {display_label(self.chosen_branch)} "
            f"(p = {self.head_p_chosen:.3f}) vs {display_label(self.alternative_branch)} "
            f"(p = {self.head_p_alternative:.3f})",
        ]
        if self.target_leaf is None:
            lines.append(f"The surrogate of head '{self.head}' never predicts "
                         f"{display_label(self.alternative_branch)}.")
        elif not self.splits:
            lines.append(f"The surrogate itself already lands in a leaf predicting "
                         f"{display_label(self.alternative_branch)} (leaf {self.leaf}).")
        else:
            lines.append(f"Splits that separate them (leaf {self.leaf} -> leaf "
                         f"{self.target_leaf}, which predicts "
                         f"{display_label(self.alternative_branch)}):")
            lines += [s.render(units) for s in self.splits]
        return "\n".join(lines)

    def narrate(self, names: Mapping[str, str] | None = None) -> str:
        """One plain-language paragraph (no model labels)."""
        def what(behaviour: str) -> str:
            act, addr = decision_parts(behaviour)
            return f"{addressee_phrase(addr, dict(names or {}))} and {act_phrase(act)}"

        base = (f"The robot chose to {what(self.chosen)} ({self.p_chosen:.0%}) rather than to "
                f"{what(self.alternative)} ({self.p_alternative:.0%})")
        if self.target_leaf is None:
            return base + ", and its simplified rules never pick the other option here."
        if not self.splits:
            return base + ", although its simplified rules lean the other way here."
        conds = [condition_phrase(s.step, s.needed == "left", dict(names or {}))
                 for s in self.splits]
        if len(conds) == 1:
            joined = conds[0]
        else:
            joined = ", ".join(conds[:-1]) + " and " + conds[-1]
        return base + f". It would have chosen the other option if {joined}."

    def to_dict(self) -> dict[str, Any]:
        return {"chosen": self.chosen, "alternative": self.alternative,
                "p_chosen": self.p_chosen, "p_alternative": self.p_alternative,
                "head": self.head, "chosen_branch": self.chosen_branch,
                "alternative_branch": self.alternative_branch,
                "head_p_chosen": self.head_p_chosen,
                "head_p_alternative": self.head_p_alternative, "leaf": self.leaf,
                "target_leaf": self.target_leaf, "splits": [s.to_dict() for s in self.splits]}


def _step(tree: TreeModel, node: int, x: np.ndarray, depth: int) -> PathStep:
    f = int(tree.feature[node])
    name = tree.feature_names[f]
    v = float(np.float32(x[f]))
    thr = float(tree.threshold[node])
    return PathStep(node=node, feature=name, value=v, threshold=thr, went_left=v <= thr,
                    numeric=is_numeric(name), depth=depth)


def nearest_leaf(tree: TreeModel, x: np.ndarray, target: str
                 ) -> tuple[int | None, list[ContrastSplit]]:
    """The leaf predicting ``target`` reachable by changing the fewest splits, and those splits
    (root first)."""
    near = nearest_route(tree, x, target)
    if near is None:
        return None, []
    leaf, route, _ = near
    xf = TreeModel._as_float32(tree.inputs(np.asarray(x, dtype=np.float64).reshape(-1)))
    splits = [ContrastSplit(_step(tree, n, xf, depth), "left" if left else "right")
              for depth, (n, left) in enumerate(route)
              if (xf[tree.feature[n]] <= tree.threshold[n]) != left]
    return leaf, splits


def contrast(explanation: Explanation, surrogates: SurrogateSet, *,
             alternative: str | None = None) -> Contrast:
    """Why the explanation's chosen behaviour rather than ``alternative`` (default: the
    runner-up of its top-k)."""
    d = explanation.decision
    h = surrogates.hierarchy
    x = (explanation.extras or {}).get("x")
    if x is None:
        raise DataError("the explanation carries no feature vector; build it with "
                        "hibridge.explain.explain_point/explain_features")
    x = np.asarray(x, dtype=np.float64)
    probs = {**dict((explanation.extras or {}).get("proba", {})), **dict(d.top)}
    if alternative is None:
        if len(d.top) < 2:
            raise DataError("a contrast needs the top-2 behaviours; build the explanation "
                            "with k >= 2")
        alternative = d.top[1][0]
    if alternative not in h.class_index:
        raise DataError(f"unknown behaviour {alternative!r}; expected one of {list(h.classes)}")
    if alternative == d.behaviour:
        raise DataError(f"{alternative!r} is the chosen behaviour; pick another one")
    da, db = h.decisions(d.behaviour), h.decisions(alternative)
    head, ca, cb = next(((a[0], a[1], b[1]) for a, b in zip(da, db, strict=False) if a != b))
    kids = h.nodes[head].children
    branch_a, branch_b = h.nodes[kids[ca]].label, h.nodes[kids[cb]].label
    head_p = (explanation.extras or {}).get("head_proba", {}).get(head, {})
    tree = surrogates.tree(head)
    leaf = tree.node_path(x)[-1]
    if tree.node_class(leaf) == branch_b:
        target_leaf: int | None = leaf
        splits: list[ContrastSplit] = []
    else:
        target_leaf, splits = nearest_leaf(tree, x, branch_b)
    return Contrast(chosen=d.behaviour, alternative=alternative,
                    p_chosen=float(probs.get(d.behaviour, float("nan"))),
                    p_alternative=float(probs.get(alternative, float("nan"))), head=head,
                    chosen_branch=branch_a, alternative_branch=branch_b,
                    head_p_chosen=float(head_p.get(branch_a, float("nan"))),
                    head_p_alternative=float(head_p.get(branch_b, float("nan"))), leaf=leaf,
                    target_leaf=target_leaf, splits=tuple(splits))
