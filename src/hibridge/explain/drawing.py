"""PNG drawings of the surrogates: one tree, and held-out fidelity vs depth for every tree.

Drawn from :class:`~hibridge.explain.trees.TreeModel` itself (not from a scikit-learn object),
so a stored, cut tree is drawn exactly as it is used. Thresholds are raw, in each input's unit
(:func:`hibridge.explain.inputs.format_value`: seconds, percentages, counts, with the
precision the text prints); a flag's left branch reads ``is not set``.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hibridge._plotting import step_below
from hibridge.explain.inputs import format_value, is_numeric
from hibridge.explain.trees import TreeModel


def _plt() -> Any:
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def _png(fig: Any, dpi: int = 150) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def _split_text(tree: TreeModel, node: int) -> str:
    name = tree.feature_names[int(tree.feature[node])]
    thr = float(tree.threshold[node])
    if is_numeric(name):
        return f"{name}\n<= {format_value(name, thr)}"
    return f"{name}\nis not set"


#: How to read the inputs' names, under every tree.
_KEY = ("left branch: the condition holds (yes). Slots: 0 / ROBOT = the robot, 1-3 / part_1-3 = "
        "the people in order of first appearance. Window turns: _5_ = the last turn, _4_ = the "
        "one before, ... _0_ = six turns ago. Points: real and synthetic points the tree was "
        "fitted on.")


def draw_tree(tree: TreeModel, title: str) -> bytes:
    """One tree, root on top, left branch = condition true."""
    plt = _plt()
    pos: dict[int, tuple[float, int]] = {}
    order = [0]

    def place(node: int, depth: int) -> float:
        if tree.is_leaf(node):
            x = float(order[0])
            order[0] += 1
        else:
            xl = place(int(tree.children_left[node]), depth + 1)
            xr = place(int(tree.children_right[node]), depth + 1)
            x = (xl + xr) / 2
        pos[node] = (x, depth)
        return x

    place(0, 0)
    n_leaves = order[0]
    depth = max(d for _, d in pos.values())
    fig, ax = plt.subplots(figsize=(min(60.0, max(6.0, 1.9 * n_leaves)),
                                    min(30.0, max(3.0, 1.6 * (depth + 1)))))
    try:
        ax.set_axis_off()
        colours = plt.get_cmap("tab10")
        for node, (x, d) in pos.items():
            if not tree.is_leaf(node):
                for child, lab in ((int(tree.children_left[node]), "yes"),
                                   (int(tree.children_right[node]), "no")):
                    cx, cd = pos[child]
                    ax.plot([x, cx], [-d, -cd], color="0.6", lw=0.8, zorder=1)
                    ax.text((x + cx) / 2, -(d + cd) / 2, lab, fontsize=6, color="0.4",
                            ha="center", va="center")
        for node, (x, d) in pos.items():
            if tree.is_leaf(node):
                k = int(np.argmax(tree.value[node]))
                # n counts the synthetic points too (the tree is fitted on both)
                text = f"{tree.classes[k]}\n{int(tree.n_node_samples[node])} points"
                face = colours(k % 10)
            else:
                text = _split_text(tree, node)
                face = "white"
            ax.text(x, -d, text, fontsize=7, ha="center", va="center", zorder=2,
                    bbox={"boxstyle": "round", "fc": face, "alpha": 0.35 if face != "white"
                          else 1.0, "ec": "0.5"})
        ax.set_xlim(-0.7, n_leaves - 0.3)
        ax.set_ylim(-depth - 0.6, 0.6)
        ax.set_title(title, fontsize=9)
        ax.text(0.0, -0.02, _KEY, transform=ax.transAxes, fontsize=7, color="0.3",
                ha="left", va="top")
        return _png(fig)
    finally:
        plt.close(fig)


def curve_floor(values: Sequence[float]) -> float:
    """Lower y-limit of the fidelity curve: a grid step below the lowest finite value, at
    least 0 (:func:`hibridge._plotting.step_below`; a fixed 0.5 left the top fifth of the
    plot for every tree that matters)."""
    finite = [v for v in values if np.isfinite(v)]
    return max(0.0, step_below(min(finite))) if finite else 0.0


def draw_curve(reports: Mapping[str, Any], target: float, max_depth: int,
               joint: float | None = None, folds: int = 1) -> bytes:
    """Held-out fidelity vs depth, one line per tree, the stored depth marked with a circle
    (``folds`` > 1: cross-fitted, every real point held out once; the circle is then the
    pooled fidelity of each fold's trees at the depth that fold chose, which can lie off the
    line). The y-axis starts a step below the lowest value or the target (see
    :func:`curve_floor`)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    try:
        values = [target] + [float(v) for rep in reports.values()
                             for v in (*rep.depth_table.values(), rep.fidelity)]
        for name, rep in reports.items():
            ds = sorted(rep.depth_table)
            line, = ax.plot(ds, [rep.depth_table[d] for d in ds], marker=".", lw=1.2,
                            label=f"{name} (depth {rep.depth}: {rep.fidelity:.1%})")
            ax.plot([rep.depth], [rep.fidelity], "o", ms=8, mfc="none",
                    color=line.get_color())
        ax.axhline(target, color="0.3", ls="--", lw=0.8, label=f"target {target:.0%}")
        ax.axvline(max_depth, color="0.6", ls=":", lw=0.8, label=f"max depth {max_depth}")
        notes = [] if folds <= 1 else [f"{folds} folds: each real point held out once"]
        if joint is not None and np.isfinite(joint):
            notes.append(f"joint {joint:.0%}")
        title = ("surrogate fidelity on held-out real decision points"
                 + (f" ({'; '.join(notes)})" if notes else ""))
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("tree depth")
        ax.set_ylabel("agreement with the network")
        ax.set_ylim(curve_floor(values), 1.005)
        if folds > 1:
            ax.plot([], [], "o", ms=8, mfc="none", color="0.3",
                    label="stored depth (pooled over the folds' own depths)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        return _png(fig, dpi=110)
    finally:
        plt.close(fig)
