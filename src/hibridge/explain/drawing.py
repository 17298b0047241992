"""PNG drawings of the surrogates: one tree, and held-out fidelity vs depth for every tree.

Drawn from :class:`~hibridge.explain.trees.TreeModel` itself (not from a scikit-learn object),
so a stored, cut tree is drawn exactly as it is used. Thresholds are raw, in each input's unit
(:func:`hibridge.explain.inputs.format_value`: seconds, percentages, counts, with the
precision the text prints), each split in the explanations' words
(:func:`hibridge.explain.narrate.feature_label`); a flag is a question whose "yes" branch is
where a point with the flag set goes.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hibridge._plotting import step_below
from hibridge.explain.inputs import format_pair, is_numeric, unit_of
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


#: A name longer than ``WRAP + 2`` characters is wrapped (after a ``_``, ``|`` or space) into
#: lines of about ``WRAP``.
WRAP = 20
#: Text size of the boxes (points); a wide tree is drawn smaller, down to :data:`MIN_FONT`,
#: to stay within :data:`MAX_WIDTH` inches (150 dpi: 14-15 px letters at 7 pt, 11 at 5.5).
FONT, MIN_FONT = 7.0, 5.5
MAX_WIDTH = 26.0
#: Space between two boxes on one level, and between levels (inches).
_GAP, _LEVEL_GAP = 0.12, 0.42


def _wrap(text: str, width: int = WRAP) -> str:
    """Break a long name after ``_``, ``|`` or a space into lines of about ``width``
    characters (``seq_chunk_utterance_type_5_Opinion`` -> ``seq_chunk_utterance_`` /
    ``type_5_Opinion``); one of up to ``width + 2`` is kept whole (``group_speaker_human_4``
    is not cut before its ``4``)."""
    import re

    if len(text) <= width + 2:
        return text
    lines: list[str] = []
    cur = ""
    for part in re.split(r"(?<=[_| ])", text):
        if cur and len(cur) + len(part) > width:
            lines.append(cur.rstrip(" "))
            cur = part
        else:
            cur += part
    lines.append(cur)
    return "\n".join(lines)


#: Characters per line of a split's words (a label of up to three lines).
LABEL_WRAP = 24


def branches(tree: TreeModel, node: int) -> tuple[int, int]:
    """(yes child, no child) of a split as drawn: "yes" (drawn on the left) is where a point
    goes when the box's statement holds. A quantity asks "<label> <= <value>?", which holds
    on the tree's left branch; a flag asks "<label>?" (is it set?), which holds on the right
    branch (a point with the flag set, 1 > 0.5, goes right), so its children are swapped."""
    left, right = int(tree.children_left[node]), int(tree.children_right[node])
    name = tree.feature_names[int(tree.feature[node])]
    return (left, right) if is_numeric(name) else (right, left)


def _split_text(tree: TreeModel, node: int, identifiers: bool = False) -> str:
    """A split in words (:func:`hibridge.explain.narrate.feature_label`), wrapped at word
    boundaries: ``length of the last turn ≤ 8.7 s``, a count as a whole number (``people
    who have spoken ≤ 1``), a flag as a question (``last turn: an offer?``; "yes" = set, see
    :func:`branches`). ``identifiers``: the input's name under it (for experts)."""
    import re
    import textwrap

    from hibridge.explain.narrate import feature_label

    name = tree.feature_names[int(tree.feature[node])]
    thr = float(tree.threshold[node])
    label = feature_label(name)
    if not is_numeric(name):
        text = f"{label}?"
    else:  # "≤ 8.7 s" kept on one line (no-break spaces, which textwrap does not split at)
        # a count splits at k + 0.5; a threshold under 0.1 of its unit to one significant
        # digit (format_pair: "≤ 0.02%", not "≤ 0.0%")
        value = str(int(np.floor(thr))) if unit_of(name) == "count" else \
            format_pair(name, thr, thr)[1]
        text = f"{label} " + f"\u2264 {value}".replace(" ", "\u00a0")
    text = re.sub(r"person (\d)", "person\u00a0\\1", text)  # "person" / "1?" was a line each
    lines = [line.replace("\u00a0", " ")
             for line in textwrap.wrap(text, LABEL_WRAP, break_on_hyphens=False)]
    if identifiers:
        lines.append(f"[{_wrap(name)}]".replace("\n", "\n "))
    return "\n".join(lines)


def _leaf_text(tree: TreeModel, node: int) -> str:
    """A leaf's class, the share of its fitting points with that class, and its points:
    ``INITIATIVE`` / ``92%`` / ``12 real`` / ``636 synthetic`` when the tree knows how many of
    them are real decision points (:attr:`TreeModel.n_real`), else ``648 points`` (real and
    synthetic: the tree is fitted on both)."""
    k = int(np.argmax(tree.value[node]))
    total = float(np.sum(tree.value[node]))
    share = float(tree.value[node][k]) / total if total > 0 else 1.0
    n = int(tree.n_node_samples[node])
    pct = ">99%" if share < 1.0 and round(share, 2) >= 1.0 else f"{share:.0%}"
    # the share on a line of its own: "Statement · 100%" on one line made the 48 leaves of a
    # depth-6 tree 5 inches wider than this
    head = f"{_wrap(tree.classes[k])}\n{pct}"
    if tree.n_real is None:
        return f"{head}\n{n} point{'' if n == 1 else 's'}"
    real = int(tree.n_real[node])
    return f"{head}\n{real} real\n{n - real} synthetic"


def _box_size(text: str, font: float) -> tuple[float, float]:
    """Width and height (inches) of a rounded text box of ``text`` at ``font`` points: the
    widest line as the default font renders it, 0.3 em of padding on every side."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextToPath

    props = FontProperties(size=font)
    lines = text.split("\n")
    wide = max(TextToPath().get_text_width_height_descent(line, props, ismath=False)[0]
               for line in lines)
    return (wide + 0.9 * font) / 72, (len(lines) * 1.2 + 0.9) * font / 72


def tree_layout(tree: TreeModel, widths: Mapping[int, float], gap: float = _GAP
                ) -> dict[int, tuple[float, int]]:
    """x (inches, leftmost box edge at 0) and depth of every node: a tidy layout (each parent
    centred over its two children, a subtree moved only as far right as its boxes need on
    every level it shares with its left sibling), so a leaf high up sits under the gaps of
    deeper neighbours instead of taking a column of its own (a depth-6 tree was 7005 px
    wide with one column per leaf)."""
    offset: dict[int, float] = {}  # node -> x relative to its parent
    depth_of: dict[int, int] = {}

    def build(node: int, depth: int) -> list[tuple[float, float]]:
        """Contour of the subtree: (leftmost, rightmost) box edge per level, relative to the
        node's own x."""
        depth_of[node] = depth
        half = widths[node] / 2
        if tree.is_leaf(node):
            return [(-half, half)]
        left, right = branches(tree, node)  # drawn left to right: yes, no
        cl, cr = build(left, depth + 1), build(right, depth + 1)
        shift = max(a[1] - b[0] for a, b in zip(cl, cr, strict=False)) + gap
        offset[left], offset[right] = -shift / 2, shift / 2
        below = []
        for i in range(max(len(cl), len(cr))):
            sides = ([(cl[i][0] - shift / 2, cl[i][1] - shift / 2)] if i < len(cl) else []) + \
                    ([(cr[i][0] + shift / 2, cr[i][1] + shift / 2)] if i < len(cr) else [])
            below.append((min(a for a, _ in sides), max(b for _, b in sides)))
        return [(-half, half), *below]

    contour = build(0, 0)
    pos: dict[int, tuple[float, int]] = {}

    def place(node: int, x: float) -> None:
        pos[node] = (x, depth_of[node])
        if not tree.is_leaf(node):
            for child in branches(tree, node):
                place(child, x + offset[child])

    place(0, -min(a for a, _ in contour))
    return pos


def _texts(tree: TreeModel, identifiers: bool = False) -> dict[int, str]:
    out: dict[int, str] = {}
    stack = [0]
    while stack:
        node = stack.pop()
        if tree.is_leaf(node):
            out[node] = _leaf_text(tree, node)
        else:
            out[node] = _split_text(tree, node, identifiers)
            stack += [int(tree.children_left[node]), int(tree.children_right[node])]
    return out


def _tint(colour: Any, amount: float = 0.35) -> tuple[float, float, float]:
    """``colour`` at ``amount`` over white, opaque (a translucent box let edges show through
    its text)."""
    r, g, b = colour[:3]
    return (1 - amount * (1 - r), 1 - amount * (1 - g), 1 - amount * (1 - b))


#: How to read a tree, under every drawing.
_KEY = ("Each split asks a question; \"yes\" is the left branch. Person 1-3: the people in "
        "order of first appearance. Time spoken to someone counts turns to them alone or with "
        "the whole group. A leaf: what the tree chooses there, the share of its fitting points "
        "with that choice, and how many of those are real decision points and how many "
        "synthetic ones (drawn around the real ones and labelled by the network).")
_KEY_TOTAL = _KEY.replace("and how many of those are real decision points and how many "
                          "synthetic ones (drawn around the real ones and labelled by the "
                          "network)", "and its fitting points (real decision points and "
                          "synthetic ones drawn around them; this tree does not store how "
                          "many are real)")


def tree_font(tree: TreeModel, texts: Mapping[int, str] | None = None) -> float:
    """The box text size: :data:`FONT`, smaller (to :data:`MIN_FONT`) when the tidy layout
    at that size would be wider than :data:`MAX_WIDTH`."""
    texts = texts or _texts(tree)
    font = FONT
    while True:
        widths = {n: _box_size(t, font)[0] for n, t in texts.items()}
        pos = tree_layout(tree, widths, _GAP * font / FONT)
        width = max(x + widths[n] / 2 for n, (x, _) in pos.items())
        if width <= MAX_WIDTH or font <= MIN_FONT:
            return font
        # at least 0.01 pt smaller each time: a layout a hair too wide (26.003 in against 26)
        # rounded back to the same size and looped forever
        font = max(MIN_FONT, min(round(font - 0.01, 2),
                                 round(font * max(0.85, MAX_WIDTH / width), 2)))


def class_colours(names: Sequence[str]) -> dict[str, tuple[float, float, float]]:
    """One colour per class name, in the order given (tab10, then tab20's light shades,
    cycling): the trees of one bundle are drawn with one mapping, so "Answer" has one colour
    in every tree (by each tree's own class order it was blue in one and orange in another)."""
    plt = _plt()
    palette = [tuple(float(v) for v in plt.get_cmap("tab10")(i)[:3]) for i in range(10)]
    palette += [tuple(float(v) for v in plt.get_cmap("tab20")(i)[:3]) for i in range(1, 20, 2)]
    out: dict[str, tuple[float, float, float]] = {}
    for name in names:
        if name not in out:
            out[name] = palette[len(out) % len(palette)]
    return out


def wrap_title(title: str, chars: int) -> str:
    """``title`` in lines of at most ``chars``, never broken at a hyphen ("held-" / "out")."""
    import textwrap

    return "\n".join(textwrap.wrap(title, chars, break_on_hyphens=False))


def draw_tree(tree: TreeModel, title: str,
              colours: Mapping[str, Any] | None = None, identifiers: bool = False) -> bytes:
    """One tree, root on top, splits in words (:func:`_split_text`; ``identifiers``: each
    input's name under its words, for experts), "yes" on the left (:func:`branches`), laid
    out tidily (:func:`tree_layout`) in inches, so a box is drawn at its size whatever the
    tree's width; boxes are opaque and drawn over the edges. A leaf is tinted by its class
    name's colour in ``colours`` (:func:`class_colours` of the bundle's trees; default: of
    this tree's classes)."""
    import textwrap

    plt = _plt()
    texts = _texts(tree, identifiers)
    font = tree_font(tree, texts)
    sizes = {n: _box_size(t, font) for n, t in texts.items()}
    widths = {n: w for n, (w, _) in sizes.items()}
    pos = tree_layout(tree, widths, _GAP * font / FONT)
    depth = max(d for _, d in pos.values())
    level = max(h for _, h in sizes.values()) + _LEVEL_GAP
    width = max(x + widths[n] / 2 for n, (x, _) in pos.items())
    margin = 0.1
    fig_w = width + 2 * margin
    fig_h = depth * level + max(h for _, h in sizes.values()) + 2 * margin
    fig = plt.figure(figsize=(fig_w, fig_h))
    try:
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        ax.set_xlim(-margin, width + margin)  # one data unit = one inch
        top = max(h for _, h in sizes.values()) / 2 + margin
        ax.set_ylim(-depth * level - top, top)
        colours = dict(colours) if colours is not None else class_colours(tree.classes)
        missing = [c for c in tree.classes if c not in colours]
        colours.update({c: v for c, v in class_colours([*colours, *missing]).items()
                        if c in missing})
        for node, (x, d) in pos.items():
            if tree.is_leaf(node):
                continue
            for child, lab in zip(branches(tree, node), ("yes", "no"), strict=True):
                cx, cd = pos[child]
                ax.plot([x, cx], [-d * level, -cd * level], color="0.6", lw=0.8, zorder=1)
                ax.text((x + cx) / 2, -(d + cd) * level / 2, lab, fontsize=font - 1,
                        color="0.4", ha="center", va="center", zorder=2,
                        bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none"})
        for node, (x, d) in pos.items():
            if tree.is_leaf(node):
                face = _tint(colours[tree.classes[int(np.argmax(tree.value[node]))]])
            else:
                face = (1.0, 1.0, 1.0)
            ax.text(x, -d * level, texts[node], fontsize=font, ha="center", va="center",
                    zorder=3, bbox={"boxstyle": "round", "fc": face, "ec": "0.5"})
        chars = max(40, int(fig_w * 72 / (0.55 * 7)))
        ax.set_title(wrap_title(title, chars), fontsize=9)
        key = _KEY if tree.n_real is not None else _KEY_TOTAL
        ax.text(0.0, -0.01, "\n".join(textwrap.wrap(key, chars)), transform=ax.transAxes,
                fontsize=7, color="0.3", ha="left", va="top")
        return _png(fig)
    finally:
        plt.close(fig)


def curve_floor(values: Sequence[float]) -> float:
    """Lower y-limit of the fidelity curve: a grid step below the lowest finite value, at
    least 0 (:func:`hibridge._plotting.step_below`; a fixed 0.5 left the top fifth of the
    plot for every tree that matters)."""
    finite = [v for v in values if np.isfinite(v)]
    return max(0.0, step_below(min(finite))) if finite else 0.0


#: Resolution of the fidelity curve (as the report's figures).
CURVE_DPI = 300
#: What "joint" in the curve's title means.
JOINT_NOTE = "every head on the path agrees with the network"


def draw_curve(reports: Mapping[str, Any], target: float, max_depth: int,
               joint: float | None = None, folds: int = 1) -> bytes:
    """Held-out fidelity vs depth, one line per tree (y in %), each tree's stored depth an
    open square on its line. ``folds`` > 1 (cross-fitted, every real point held out once):
    the stored tree's fidelity pools each fold's trees at the depth that fold chose (nested),
    which can lie off the line, so it is drawn in a column of its own right of the depths
    (diamonds) and the legend gives both ("stored depth 5; cross-fitted fidelity 93.2 %"):
    drawn on the line's x it looked like a point the line had missed. Depths beyond
    ``max_depth`` (the curve goes on to show what more depth would buy) are shaded. The
    y-axis starts a step below the lowest value or the target (see :func:`curve_floor`)."""
    from matplotlib.ticker import PercentFormatter

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    try:
        nested = folds > 1
        values = [target] + [float(v) for rep in reports.values()
                             for v in (*rep.depth_table.values(), rep.fidelity)]
        depths = sorted({d for rep in reports.values() for d in (*rep.depth_table, rep.depth)})
        last = max(depths) if depths else max_depth
        column = last + 1.2  # the stored trees' column
        for i, (name, rep) in enumerate(reports.items()):
            ds = sorted(rep.depth_table)
            on_line = rep.depth_table.get(rep.depth, rep.fidelity)
            label = (f"{name}: stored depth {rep.depth}; cross-fitted fidelity "
                     f"{rep.fidelity:.1%}" if nested else
                     f"{name}: stored depth {rep.depth}; fidelity {rep.fidelity:.1%}")
            line, = ax.plot(ds, [rep.depth_table[d] for d in ds], marker=".", lw=1.2,
                            label=label)
            ax.plot([rep.depth], [on_line], "s", ms=7, mfc="none", mew=1.2,
                    color=line.get_color())
            if nested:  # spread a little so equal values stay visible
                dx = (i - (len(reports) - 1) / 2) * 0.06
                ax.plot([column + dx], [rep.fidelity], "D", ms=5.5, color=line.get_color(),
                        mec="black", mew=0.4, clip_on=False)
        if last > max_depth:
            ax.axvspan(max_depth + 0.5, last + 0.5, color="0.5", alpha=0.12, lw=0,
                       label=f"beyond max depth {max_depth} (not stored)")
        ax.axhline(target, color="0.3", ls="--", lw=0.8, label=f"target {target:.0%}")
        ax.plot([], [], "s", ms=7, mfc="none", mew=1.2, color="0.3",
                label="stored depth on its tree's line")
        if nested:
            ax.axvline(last + 0.6, color="0.6", lw=0.8)
            ax.plot([], [], "D", ms=5.5, color="0.3", mec="black", mew=0.4,
                    label="stored tree, cross-fitted (each fold at its own depth)")
        notes = [] if folds <= 1 else [f"{folds} folds: each real point held out once"]
        if joint is not None and np.isfinite(joint):
            notes.append(f"joint {joint:.0%}: {JOINT_NOTE}")
        title = ("surrogate fidelity on held-out real decision points"
                 + (f"\n({'; '.join(notes)})" if notes else ""))
        ax.set_title(title, fontsize=10)
        ticks = [d for d in depths]
        labels = [str(d) for d in depths]
        if nested:
            ticks.append(column)
            labels.append("stored\ntree")
        ax.set_xticks(ticks, labels)
        ax.set_xlim(min(depths, default=0) - 0.4, (column if nested else last) + 0.6)
        ax.set_xlabel("tree depth")
        ax.set_ylabel("agreement with the network (%)")
        ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
        ax.set_ylim(curve_floor(values), 1.005)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        return _png(fig, dpi=CURVE_DPI)
    finally:
        plt.close(fig)
