"""Contrastive explanations (the paper's future work): why the chosen behaviour rather than the
runner-up.

The two behaviours' hierarchy paths share a prefix and part at one head (for a flat model, the
root). To reach the alternative, following the head trees from the root must take the
alternative's branch at EVERY head of its path (the shared heads above the parting one, the
parting head and the heads below it), and all these trees split on one shared input space. So
the counterfactual is searched jointly: one target leaf per head on the alternative's path,
each predicting that head's branch, whose routes (per-feature intervals ``(lo, hi]``) intersect
into a non-empty box. Among all such combinations we take the one whose box the point leaves
in the fewest features (ties: the smallest total distance of the point's values to the violated
bounds, in raw units; then the leaf ids), found depth-first with a greedy first solution as the
bound. The conditions stated are, per feature the point has outside its interval, the one
violated bound: change those features past their thresholds and the surrogate trees, followed
from the root, choose the alternative. Looking at the parting head alone is not enough: the
other trees on the path split on the same features and could route the changed point to a
third behaviour.

Only changes that could hold at that moment of the conversation are searched
(:func:`feasible_ranges`): the turns it has had are fixed (a turn it has not had has no
speaker, act or length), a participant slot nobody occupies stays empty, and no cumulative
second count exceeds the seconds spoken so far. Where no such change reaches the
alternative, the contrast says so.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hibridge.errors import DataError
from hibridge.explain.explanation import Explanation
from hibridge.explain.inputs import TREE_FEATURES, TREE_INDEX, is_numeric, tree_inputs
from hibridge.explain.narrate import (
    act_phrase,
    addressee_phrase,
    condition_phrase,
    decision_parts,
    percent_pair,
)
from hibridge.explain.paths import PathStep, display_label, leaf_routes, nearest_route
from hibridge.explain.surrogates import SurrogateSet
from hibridge.explain.trees import TreeModel
from hibridge.features import (
    ADDRESSEE_VALUES,
    EDGES,
    FEATURE_INDEX,
    FEATURE_NAMES,
    GROUP_COLUMNS,
    GROUP_FEATURES,
    N_FEATURES,
    N_SLOTS,
    POSITION_WIDTH,
    SPEAKER_VALUES,
    WINDOW,
)

#: What to say when no situation makes the surrogate trees choose the alternative.
NO_CHANGE = "No change of the situation makes its simplified rules choose the other option."


@dataclass(frozen=True)
class ContrastSplit:
    """A split the point would have to cross (``needed`` direction) to reach the alternative;
    ``head`` names the head whose tree holds the split (empty for a single-tree contrast of
    :func:`nearest_leaf`)."""

    step: PathStep  # the split as the point takes it now
    needed: str  # "left" or "right"
    head: str = ""

    def render(self, units: bool = True) -> str:
        s = self.step
        v, t = s.shown(units)
        op = "<=" if self.needed == "left" else ">"
        where = f"Head '{self.head}', node {s.node}" if self.head else f"Node {s.node}"
        return f"{where}: {s.feature} = {v}, would need {op} {t} -> go {self.needed}"

    def to_dict(self) -> dict[str, Any]:
        return {**self.step.to_dict(), "needed": self.needed, "head": self.head}


@dataclass(frozen=True)
class Contrast:
    """Why ``chosen`` rather than ``alternative``.

    ``head`` is where their hierarchy paths part, ``chosen_branch``/``alternative_branch`` the
    children taken there, ``head_p_*`` the head's conditional probabilities of the two branches
    and ``p_*`` the joint probabilities. ``leaf`` is where the point lands in the parting
    head's surrogate. ``target_leaves`` holds one (head, leaf) per head on the alternative's
    path, root first: the leaves the counterfactual reaches (the point's own leaves when its
    trees already reach the alternative); ``target_leaf`` is the parting head's one. Both are
    empty/None when no change of the features makes the trees choose the alternative
    (``never_head``: a head on its path whose tree never predicts the branch needed there, if
    that is why). ``splits`` are the conditions to change, at most one per feature."""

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
    target_leaves: tuple[tuple[str, int], ...] = ()
    never_head: str | None = None

    @property
    def reachable(self) -> bool:
        """Whether some change of the features makes the surrogate trees choose the
        alternative (none needed when ``splits`` is empty)."""
        return self.target_leaf is not None

    def _leaves(self) -> str:
        return ", ".join(f"head '{h}' leaf {n}" for h, n in self.target_leaves)

    def render_text(self, units: bool = True) -> str:
        alt = display_label(self.alternative)
        lines = [
            f"Why {display_label(self.chosen)} rather than {alt}?",
            f"Joint probabilities: {self.p_chosen:.3f} vs {self.p_alternative:.3f}",
            f"They part at head '{self.head}': {display_label(self.chosen_branch)} "
            f"(p = {self.head_p_chosen:.3f}) vs {display_label(self.alternative_branch)} "
            f"(p = {self.head_p_alternative:.3f})",
        ]
        if self.target_leaf is None:
            why = (f"the surrogate of head '{self.never_head}' never predicts the branch "
                   f"towards {alt}" if self.never_head is not None else
                   f"no leaves of the head trees on the path to {alt} that predict its "
                   f"branches are compatible")
            lines.append(f"No change of the situation makes the surrogate trees choose {alt}: "
                         f"{why}.")
        elif not self.splits:
            lines.append(f"The surrogate trees themselves already reach {alt} "
                         f"({self._leaves()}).")
        else:
            lines.append(f"Changes that lead every head tree on the path to {alt} "
                         f"({self._leaves()}):")
            lines += [s.render(units) for s in self.splits]
        return "\n".join(lines)

    def narrate(self, names: Mapping[str, str] | None = None) -> str:
        """One plain-language paragraph (no model labels)."""
        def what(behaviour: str) -> str:
            act, addr = decision_parts(behaviour)
            return f"{addressee_phrase(addr, dict(names or {}))} and {act_phrase(act)}"

        p_c, p_a = percent_pair(self.p_chosen, self.p_alternative)
        base = (f"The robot chose to {what(self.chosen)} ({p_c}) rather than to "
                f"{what(self.alternative)} ({p_a})")
        if self.target_leaf is None:
            return base + ". " + NO_CHANGE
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
                "target_leaf": self.target_leaf, "splits": [s.to_dict() for s in self.splits],
                "target_leaves": [{"head": h, "leaf": n} for h, n in self.target_leaves],
                "never_head": self.never_head}


def _step(tree: TreeModel, node: int, x: np.ndarray, depth: int) -> PathStep:
    f = int(tree.feature[node])
    name = tree.feature_names[f]
    v = float(np.float32(x[f]))
    thr = float(tree.threshold[node])
    return PathStep(node=node, feature=name, value=v, threshold=thr, went_left=v <= thr,
                    numeric=is_numeric(name), depth=depth)


def nearest_leaf(tree: TreeModel, x: np.ndarray, target: str
                 ) -> tuple[int | None, list[ContrastSplit]]:
    """The leaf of ONE tree predicting ``target`` reachable by changing the fewest splits, and
    those splits (root first). Contrasts over a hierarchy use :func:`joint_counterfactual`,
    since the other heads' trees split on the same features."""
    near = nearest_route(tree, x, target)
    if near is None:
        return None, []
    leaf, route, _ = near
    xf = TreeModel._as_float32(tree.inputs(np.asarray(x, dtype=np.float64).reshape(-1)))
    splits = [ContrastSplit(_step(tree, n, xf, depth), "left" if left else "right")
              for depth, (n, left) in enumerate(route)
              if (xf[tree.feature[n]] <= tree.threshold[n]) != left]
    return leaf, splits


# --------------------------------------------------------------------------------------
# The joint search over the heads of the alternative's path
# --------------------------------------------------------------------------------------

#: Where a bound comes from: (index of the head on the path, node, depth on the leaf's route).
_Src = tuple[int, int, int]
#: One feature's interval (lo, hi], with the smallest float32 above lo (the interval holds a
#: float32 value iff lo_up <= hi; the trees compare float32 values) and the bounds' sources.
_Bound = tuple[float, float, "_Src | None", float, "_Src | None"]
_INF = math.inf


def _float32_above(t: float) -> float:
    """The smallest float32 value strictly greater than ``t`` (as a float)."""
    f = np.float32(t)
    if float(f) <= t:
        f = np.nextafter(f, np.float32(np.inf))
    return float(f)


@dataclass(frozen=True)
class _Leaf:
    leaf: int
    bounds: dict[str, _Bound]


def _leaf_boxes(tree: TreeModel, level: int, label: str) -> list[_Leaf]:
    """Every leaf of ``tree`` predicting ``label``, as per-feature intervals of its route (a
    split's bound that equals a tighter one above it keeps the upper node)."""
    out: list[_Leaf] = []
    for leaf, route in leaf_routes(tree):
        if tree.node_class(leaf) != label:
            continue
        bounds: dict[str, _Bound] = {}
        ok = True
        for depth, (node, left) in enumerate(route):
            name = tree.feature_names[int(tree.feature[node])]
            thr = float(tree.threshold[node])
            lo, lo_up, lo_src, hi, hi_src = bounds.get(name, (-_INF, -_INF, None, _INF, None))
            if left and thr < hi:
                hi, hi_src = thr, (level, node, depth)
            elif not left and thr > lo:
                lo, lo_up, lo_src = thr, _float32_above(thr), (level, node, depth)
            if lo_up > hi:  # an unreachable leaf (only in hand-made trees)
                ok = False
                break
            bounds[name] = (lo, lo_up, lo_src, hi, hi_src)
        if ok:
            out.append(_Leaf(leaf, bounds))
    return out


def _merge(state: dict[str, _Bound], count: int, gap: float, box: dict[str, _Bound],
           values: Mapping[str, float]) -> tuple[dict[str, _Bound], int, float] | None:
    """``state`` intersected with ``box``, and the new number of features the point violates
    and total distance; None if the intersection is empty. Violations only grow as boxes are
    intersected, which is what makes the pruning exact."""
    new = dict(state)
    for name, (lo, lo_up, lo_src, hi, hi_src) in box.items():
        v = values[name]
        cur = new.get(name)
        if cur is not None:
            c_lo, c_up, c_lsrc, c_hi, c_hsrc = cur
            if v <= c_lo:
                count, gap = count - 1, gap - (c_lo - v)
            elif v > c_hi:
                count, gap = count - 1, gap - (v - c_hi)
            if c_lo >= lo:
                lo, lo_up, lo_src = c_lo, c_up, c_lsrc
            if c_hi <= hi:
                hi, hi_src = c_hi, c_hsrc
        if lo_up > hi:
            return None
        if v <= lo:
            count, gap = count + 1, gap + (lo - v)
        elif v > hi:
            count, gap = count + 1, gap + (v - hi)
        new[name] = (lo, lo_up, lo_src, hi, hi_src)
    return new, count, gap


def _violations(state: Mapping[str, _Bound], values: Mapping[str, float]
                ) -> list[tuple[str, str, float, _Src]]:
    """(feature, needed direction, distance, source of the violated bound), sorted by name."""
    out = []
    for name in sorted(state):
        lo, _, lo_src, hi, hi_src = state[name]
        v = values[name]
        if v <= lo:
            out.append((name, "right", lo - v, lo_src))
        elif v > hi:
            out.append((name, "left", v - hi, hi_src))
    return out  # type: ignore[return-value]


# --------------------------------------------------------------------------------------
# What can change at this point of the conversation
# --------------------------------------------------------------------------------------


def _humans_seen(x: np.ndarray) -> int:
    """The number of human slots with a trace in the raw point (a turn by or to them, or
    seconds on the graph): humans are numbered by first appearance, so the highest such
    slot."""
    seen = 0
    for s in range(1, N_SLOTS):
        cols = [f"seq_chunk_{role}_{k}_{SPEAKER_VALUES[s]}" for k in range(WINDOW)
                for role in ("speaker", "addressee")]
        cols += [f"global_time_edge_{i}_{j}" for i, j in EDGES if s in (i, j)]
        cols += [f"global_in_degree_{s}", f"global_out_degree_{s}"]
        if any(x[FEATURE_INDEX[c]] != 0 for c in cols):
            seen = s
    return seen


def feasible_ranges(x_raw: np.ndarray, humans: int | None = None,
                    inputs: np.ndarray | None = None) -> dict[str, tuple[float, float]]:
    """The closed range ``[lo, hi]`` each constrained tree input can take at this point of
    the conversation, for the raw point ``x_raw`` (158,) of a conversation of ``humans``
    people (default: the human slots with a trace in the point). Inputs not listed are free.

    A counterfactual may change what happened, not when the robot decides, so:

    - the turns the conversation has had are fixed (``seq_chunk_present_*``), and a window
      position it has not had keeps every column, grouped flag and timing summary at 0;
    - a slot nobody occupies is never a speaker or addressee and has no seconds;
    - every second count of the graph, a window turn's length and ``seconds_spoken`` are at
      most the seconds spoken so far, S = the sum of ``global_out_degree_*``: every turn adds
      its length to its speaker's out-degree (so a turn, an out-degree and an edge, which
      counts part of one speaker's turns, are at most S) and an in-degree sums edges from the
      others, i.e. parts of their out-degrees (at most S too);
    - ... and at least what the window's turns, as they are, put into them
      (:func:`_window_seconds`): a count cannot drop below the length of a turn it holds
      ("if Com had spoken to the robot for at most 0.1 s" while the last turn is Com's 2 s to
      the robot);
    - before anyone has spoken (S = 0) the shares, ranks, counts and spread are 0; no more
      humans than there are have spoken, and a rank or spread that needs more people is 0.

    ``inputs``: the point's row of every ``TREE_FEATURES`` input when the caller has it.
    """
    x = np.asarray(x_raw, dtype=np.float64).reshape(-1)[:N_FEATURES]
    row = tree_inputs(x, TREE_FEATURES) if inputs is None else inputs
    n = _humans_seen(x) if humans is None else humans
    empty_slots = set(range(n + 1, N_SLOTS))
    empty = {SPEAKER_VALUES[s] for s in empty_slots}
    spoken = float(np.clip(x[[FEATURE_INDEX[f"global_out_degree_{i}"] for i in range(N_SLOTS)]],
                           0.0, None).sum())
    out: dict[str, tuple[float, float]] = {}

    def fix(name: str) -> None:
        v = float(row[TREE_INDEX[name]])
        out[name] = (v, v)

    floor = _window_seconds(x, n)  # ... a window turn to ALL is counted for it anyway)

    def upto(name: str, bound: float) -> None:
        low = floor.get(name)  # (never above the point's own value: a slot that joined after
        out[name] = (-_INF if low is None else min(low, float(row[TREE_INDEX[name]])), bound)

    for k in range(WINDOW):
        fix(f"seq_chunk_present_{k}")
        columns = FEATURE_NAMES[k * POSITION_WIDTH:(k + 1) * POSITION_WIDTH]
        if x[FEATURE_INDEX[f"seq_chunk_present_{k}"]] <= 0.5:  # a turn not had yet
            for c in (*columns, *(g for g in GROUP_FEATURES if GROUP_COLUMNS[g][0] in columns)):
                fix(c)
            continue
        for c in columns:
            if any(c.endswith("_" + slot) for slot in empty):
                fix(c)
        upto(f"seq_chunk_duration_{k}", spoken)
    graph = [(f"global_time_edge_{i}_{j}", {i, j}) for i, j in EDGES]
    graph += [(f"global_{d}_degree_{i}", {i}) for d in ("in", "out") for i in range(N_SLOTS)]
    for name, slots in graph:
        if slots & empty_slots:
            fix(name)
        else:
            upto(name, spoken)
    upto("seconds_spoken", spoken)
    for s in range(N_SLOTS):
        if s in empty_slots or spoken == 0:
            fix(f"share_spoken_{s}")
            fix(f"share_addressed_{s}")
    for r, name in enumerate(("human_share_first", "human_share_second", "human_share_third")):
        if r >= n or spoken == 0:
            fix(name)
    if spoken == 0:
        fix("humans_spoken")
    else:
        upto("humans_spoken", float(n))
    if n < 2 or spoken == 0:
        fix("human_spread")
    if spoken == 0 or x[FEATURE_INDEX[f"seq_chunk_present_{WINDOW - 1}"]] <= 0.5:
        fix("last_turn_share")
        fix("last_turn_vs_recent")
    return out


def _window_seconds(x: np.ndarray, humans: int) -> dict[str, float]:
    """The seconds the window's present turns put into each graph count and into
    ``seconds_spoken``, as the encoder adds them (``ConversationState.update``: a turn's length
    to its speaker's out-degree, and to the edge and in-degree of its addressee, or of every
    other participant for a turn to ALL)."""
    seconds: dict[str, float] = {}

    def add(name: str, d: float) -> None:
        seconds[name] = seconds.get(name, 0.0) + d

    def slot(prefix: str, values: Sequence[str]) -> int | None:
        return next((i for i, v in enumerate(values)
                     if x[FEATURE_INDEX[f"{prefix}_{v}"]] > 0.5), None)

    for k in range(WINDOW):
        if x[FEATURE_INDEX[f"seq_chunk_present_{k}"]] <= 0.5:
            continue
        d = max(0.0, float(x[FEATURE_INDEX[f"seq_chunk_duration_{k}"]]))
        add("seconds_spoken", d)
        s = slot(f"seq_chunk_speaker_{k}", SPEAKER_VALUES)
        if s is None:
            continue
        add(f"global_out_degree_{s}", d)
        a = slot(f"seq_chunk_addressee_{k}", ADDRESSEE_VALUES)
        to = [j for j in range(humans + 1) if j != s] if a == N_SLOTS else \
            [a] if a is not None and a != s else []
        for j in to:
            add(f"global_time_edge_{s}_{j}", d)
            add(f"global_in_degree_{j}", d)
    return seconds


def _float32_below(t: float) -> float:
    """The largest float32 value strictly below ``t`` (as a float)."""
    f = np.float32(t)
    if float(f) >= t:
        f = np.nextafter(f, np.float32(-np.inf))
    return float(f)


def _base_state(ranges: Mapping[str, tuple[float, float]], values: Mapping[str, float]
                ) -> dict[str, _Bound]:
    """The feasible ranges of the inputs the trees read as a search state the point lies in
    (a range is widened to the point's own value, which holds by definition)."""
    state: dict[str, _Bound] = {}
    for name, (lo, hi) in ranges.items():
        v = values.get(name)
        if v is None:
            continue
        lo, hi = min(lo, v), max(hi, v)
        if lo == -_INF:
            state[name] = (-_INF, -_INF, None, hi, None)
        else:
            state[name] = (_float32_below(lo), _float32_above(_float32_below(lo)), None, hi,
                           None)
    return state


def _search(levels: Sequence[list[_Leaf]], values: Mapping[str, float],
            base: dict[str, _Bound] | None = None
            ) -> tuple[tuple[int, ...], dict[str, _Bound]] | None:
    """The combination of one leaf per level with a non-empty intersection (with ``base``,
    the feasible ranges, too) that minimises (violated features, total distance, leaf ids);
    None if there is none."""
    start: dict[str, _Bound] = dict(base or {})
    levels = [[lf for lf in lv if _merge(start, 0, 0.0, lf.bounds, values) is not None]
              for lv in levels]
    if not all(levels):
        return None
    n = len(levels)
    # a lower bound on the final count: the final box lies inside each chosen leaf's box, so
    # it violates at least as many features as the best leaf of every level on its own
    alone = [min((_merge(start, 0, 0.0, lf.bounds, values) or ({}, 0, 0.0))[1] for lf in lv)
             for lv in levels]
    suffix = [0] * (n + 1)
    for i in range(n - 1, -1, -1):
        suffix[i] = max(alone[i], suffix[i + 1])
    best: list[Any] = [None, None]  # [(count, gap, leaf ids), state]

    def consider(leaves: tuple[int, ...], state: dict[str, _Bound]) -> None:
        viol = _violations(state, values)
        key = (len(viol), math.fsum(d for _, _, d, _ in viol), leaves)
        if best[0] is None or key < best[0]:
            best[0], best[1] = key, state

    def worse(count: int, gap: float, level: int) -> bool:
        if best[0] is None:
            return False
        c = max(count, suffix[level])
        return c > best[0][0] or (c == best[0][0] and gap > best[0][1] + 1e-9)

    def children(level: int, state: dict[str, _Bound], count: int, gap: float
                 ) -> list[tuple[int, float, int, dict[str, _Bound]]]:
        kids = []
        for lf in levels[level]:
            m = _merge(state, count, gap, lf.bounds, values)
            if m is not None and not worse(m[1], m[2], level + 1):
                kids.append((m[1], m[2], lf.leaf, m[0]))
        kids.sort(key=lambda k: (k[0], k[1], k[2]))
        return kids

    # greedy first: the cheapest leaf at each level in turn gives the bound to beat
    state: dict[str, _Bound] = start
    count, gap, chosen = 0, 0.0, ()
    for level in range(n):
        kids = children(level, state, count, gap)
        if not kids:
            break
        count, gap, leaf, state = kids[0]
        chosen = (*chosen, leaf)
    else:
        consider(chosen, state)

    def dfs(level: int, state: dict[str, _Bound], count: int, gap: float,
            chosen: tuple[int, ...]) -> None:
        if level == n:
            consider(chosen, state)
            return
        for c, g, leaf, st in children(level, state, count, gap):
            if worse(c, g, level + 1):
                break
            dfs(level + 1, st, c, g, (*chosen, leaf))

    dfs(0, start, 0, 0.0, ())
    if best[0] is None:
        return None
    return best[0][2], best[1]


@dataclass(frozen=True)
class Counterfactual:
    """The result of :func:`joint_counterfactual`: ``leaves`` one (head, leaf) per head on the
    alternative's path (empty if no combination is consistent), ``splits`` the conditions to
    change (one per feature, by head on the path then depth), ``never_head`` a head whose tree
    never predicts the branch needed there."""

    leaves: tuple[tuple[str, int], ...]
    splits: tuple[ContrastSplit, ...]
    never_head: str | None = None

    @property
    def found(self) -> bool:
        return bool(self.leaves)


class _Rows:
    """A point's row in each trees' input space, computed once per input space (the
    participation summaries are the costly part of an explanation's few milliseconds)."""

    def __init__(self, x: np.ndarray):
        self.x = np.asarray(x, dtype=np.float64).reshape(-1)
        self._rows: dict[tuple[str, ...], np.ndarray] = {}

    def of(self, tree: TreeModel) -> np.ndarray:
        return self.of_names(tree.feature_names)

    def of_names(self, names: tuple[str, ...]) -> np.ndarray:
        """The row in the input space ``names`` (a prefix of ``TREE_FEATURES``, as every
        tree's): the columns of the widest space asked for so far when it covers them."""
        row = self._rows.get(names)
        if row is None:
            wider = next((r for k, r in self._rows.items() if len(k) >= len(names)
                          and k[:len(names)] == tuple(names)), None)
            row = self._rows[names] = (tree_inputs(self.x, names) if wider is None
                                       else wider[:len(names)])
        return row


def _own_leaves(surrogates: SurrogateSet, rows: _Rows) -> tuple[str, tuple[tuple[str, int], ...]]:
    """The class reached by following the head trees from the root (as
    :meth:`SurrogateSet.follow`) and the (head, leaf) of each tree on the way."""
    h = surrogates.hierarchy
    node, leaves = h.root, []
    while not h.nodes[node].is_leaf:
        t = surrogates.tree(node)
        leaf = t.node_path(rows.of(t))[-1]
        leaves.append((node, leaf))
        label = t.node_class(leaf)
        node = next(c for c in h.nodes[node].children if h.nodes[c].label == label)
    return str(h.nodes[node].class_label), tuple(leaves)


#: Leaf boxes of the trees seen, by (id of the tree, level, branch); dropped with the tree.
_BOX_CACHE: dict[tuple[int, int, str], list[_Leaf]] = {}


def _cached_boxes(tree: TreeModel, level: int, label: str) -> list[_Leaf]:
    """:func:`_leaf_boxes`, computed once per tree (a live robot explains every decision)."""
    key = (id(tree), level, label)
    boxes = _BOX_CACHE.get(key)
    if boxes is None:
        boxes = _BOX_CACHE[key] = _leaf_boxes(tree, level, label)
        weakref.finalize(tree, _BOX_CACHE.pop, key, None)
    return boxes


def joint_counterfactual(surrogates: SurrogateSet, x: np.ndarray, alternative: str,
                         *, humans: int | None = None,
                         ranges: Mapping[str, tuple[float, float]] | None = None,
                         _rows: _Rows | None = None) -> Counterfactual:
    """The fewest feature changes (module docstring) after which following every head tree
    from the root reaches ``alternative``, for one point ``x`` (158 raw features, or a row of
    the trees' inputs), among the changes that could hold at that point of a conversation of
    ``humans`` people (``ranges``, default :func:`feasible_ranges`; ``{}`` lets every input
    change)."""
    rows = _rows or _Rows(x)
    h = surrogates.hierarchy
    path = h.decisions(alternative)
    heads = [head for head, _ in path]
    trees = [surrogates.tree(head) for head in heads]
    values: dict[str, float] = {}
    inputs: dict[tuple[str, ...], np.ndarray] = {}
    for t in trees:
        if t.feature_names not in inputs:
            xf = TreeModel._as_float32(rows.of(t))
            inputs[t.feature_names] = xf
            for name, v in zip(t.feature_names, xf.tolist(), strict=True):
                values.setdefault(name, v)
    levels = []
    for i, ((head, child), t) in enumerate(zip(path, trees, strict=True)):
        label = h.nodes[h.nodes[head].children[child]].label
        boxes = _cached_boxes(t, i, label)
        if not boxes:
            return Counterfactual((), (), never_head=head)
        levels.append(boxes)
    if ranges is None:
        ranges = feasible_ranges(rows.x, humans, rows.of_names(TREE_FEATURES))
    found = _search(levels, values, _base_state(ranges, values))
    if found is None:
        return Counterfactual((), ())
    leaves, state = found
    splits = []
    for _, needed, _, (level, node, depth) in sorted(
            _violations(state, values), key=lambda v: (v[3][0], v[3][2], v[3][1])):
        t = trees[level]
        splits.append(ContrastSplit(_step(t, node, inputs[t.feature_names], depth), needed,
                                    heads[level]))
    return Counterfactual(tuple(zip(heads, leaves, strict=True)), tuple(splits))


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
    rows = _Rows(x)
    tree = surrogates.tree(head)
    leaf = tree.node_path(rows.of(tree))[-1]
    never: str | None = None
    reached, own = _own_leaves(surrogates, rows)
    if reached == alternative:
        # the point's own trees already reach the alternative: nothing to change
        targets: tuple[tuple[str, int], ...] = own
        splits: tuple[ContrastSplit, ...] = ()
    else:
        humans = sum(1 for slot in explanation.participant_names if slot != SPEAKER_VALUES[0])
        cf = joint_counterfactual(surrogates, x, alternative, humans=humans or None,
                                  _rows=rows)
        targets, splits, never = cf.leaves, cf.splits, cf.never_head
    target_leaf = dict(targets).get(head)
    return Contrast(chosen=d.behaviour, alternative=alternative,
                    p_chosen=float(probs.get(d.behaviour, float("nan"))),
                    p_alternative=float(probs.get(alternative, float("nan"))), head=head,
                    chosen_branch=branch_a, alternative_branch=branch_b,
                    head_p_chosen=float(head_p.get(branch_a, float("nan"))),
                    head_p_alternative=float(head_p.get(branch_b, float("nan"))), leaf=leaf,
                    target_leaf=target_leaf, splits=splits, target_leaves=targets,
                    never_head=never)
