"""Tree drawings: the tidy layout (no two boxes of a level overlap, a shallow leaf takes no
column of its own), leaf texts, the text size of a wide tree, and a PNG of the size it says."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import pytest

from hibridge.explain import drawing
from hibridge.explain.drawing import (
    FONT,
    MAX_WIDTH,
    MIN_FONT,
    _box_size,
    _leaf_text,
    _split_text,
    _texts,
    _wrap,
    branches,
    draw_tree,
    tree_font,
    tree_layout,
)
from hibridge.explain.inputs import TREE_FEATURES, TREE_INDEX
from hibridge.explain.trees import TreeModel
from hibridge.features import FEATURE_INDEX, N_FEATURES


def _tree(spec: Any, classes: tuple[str, ...] = ("Question", "Statement")) -> TreeModel:
    """A tree from nested tuples: ``(feature, left, right)`` is a split, ``(class, n)`` a
    leaf holding ``n`` points."""
    left: list[int] = []
    right: list[int] = []
    feature: list[int] = []
    value: list[list[float]] = []
    count: list[int] = []

    def add(node: Any) -> int:
        i = len(left)
        left.append(-1)
        right.append(-1)
        if len(node) == 2:
            feature.append(-2)
            value.append([1.0 if c == node[0] else 0.0 for c in classes])
            count.append(int(node[1]))
            return i
        feature.append(int(node[0]))
        value.append([0.5] * len(classes))
        count.append(0)
        left[i] = add(node[1])
        right[i] = add(node[2])
        count[i] = count[left[i]] + count[right[i]]
        return i

    add(spec)
    n = len(left)
    return TreeModel("T", classes, np.array(left), np.array(right), np.array(feature),
                     np.full(n, 0.5), np.array(value), np.array(count), np.zeros(n))


def _full(depth: int, n: int = 3) -> Any:
    if depth == 0:
        return ("Question" if n % 2 else "Statement", n)
    return (depth, _full(depth - 1, 2 * n), _full(depth - 1, 2 * n + 1))


def _check_no_overlap(tree: TreeModel, font: float = FONT) -> dict[int, tuple[float, int]]:
    texts = _texts(tree)
    widths = {k: _box_size(t, font)[0] for k, t in texts.items()}
    pos = tree_layout(tree, widths)
    by_level: dict[int, list[tuple[float, float]]] = {}
    for k, (x, d) in pos.items():
        by_level.setdefault(d, []).append((x - widths[k] / 2, x + widths[k] / 2))
    for boxes in by_level.values():
        boxes.sort()
        for (_, a_right), (b_left, _) in zip(boxes, boxes[1:], strict=False):
            assert b_left >= a_right + 0.1  # the gap between boxes
    assert min(lo for boxes in by_level.values() for lo, _ in boxes) == pytest.approx(0.0)
    for k, (x, _) in pos.items():  # every parent centred over its children, "yes" left
        if not tree.is_leaf(k):
            yes, no = branches(tree, k)
            xl, xr = pos[yes][0], pos[no][0]
            assert x == pytest.approx((xl + xr) / 2) and xl < xr
    return pos


def test_a_leaf_says_1_point_and_n_points() -> None:
    t = _tree((0, ("Question", 1), ("Statement", 2)))
    assert _leaf_text(t, 1) == "Question\n100%\n1 point"
    assert _leaf_text(t, 2) == "Statement\n100%\n2 points"


def _one_split(name: str, threshold: float, value: Any = ((0.92, 0.08), (0.1, 0.9)),
               counts: tuple[int, int] = (648, 20), real: Any = None) -> TreeModel:
    """A stump on tree input ``name`` (left leaf: node 1, right: node 2)."""
    val = np.array([[0.5, 0.5], *value])
    return TreeModel("T", ("INITIATIVE", "RESPONSIVE"), np.array([1, -1, -1]),
                     np.array([2, -1, -1]), np.array([TREE_INDEX[name], -2, -2]),
                     np.array([threshold, -2.0, -2.0]), val,
                     np.array([sum(counts), *counts]), np.zeros(3), TREE_FEATURES,
                     n_real=None if real is None else np.array([sum(real), *real]))


@pytest.mark.parametrize(("name", "threshold", "text"), [
    # a grouped act flag of the last turn (the Acknowledgement leaf: opinions and comments)
    ("group_act_5_Acknowledgement", 0.5, "last turn: an opinion or\na comment?"),
    ("seq_chunk_utterance_type_4_Offer", 0.5, "two turns ago: an offer?"),
    ("group_speaker_human_5", 0.5, "last turn: by one of the\npeople?"),
    # the duration of a window turn, a slot's share, a time edge between two slots
    ("seq_chunk_duration_5", 8.7, "length of the last turn\n\u2264 8.7 s"),
    ("seq_chunk_duration_3", 2.25, "length of the turn three\nturns ago \u2264 2.2 s"),
    ("share_spoken_0", 0.321, "the robot's share of the\nspeaking time \u2264 32.1%"),
    ("share_spoken_2", 0.05, "person 2's share of the\nspeaking time \u2264 5.0%"),
    ("global_time_edge_1_2", 14.6, "time person 1 spoke to\nperson 2 \u2264 14.6 s"),
    ("global_time_edge_1_0", 3.0, "time person 1 spoke to\nthe robot \u2264 3.0 s"),
    ("global_out_degree_1", 5.0, "time person 1 spoke in\nall \u2264 5.0 s"),
    ("last_turn_vs_recent", 0.4,
     "length of the last turn\nagainst the recent\nturns' mean \u2264 0.4 times"),
    ("seconds_spoken", 5.8, "time everyone has spoken\nin all \u2264 5.8 s"),
    ("humans_spoken", 1.5, "people who have spoken\n\u2264 1"),  # a count: whole
    # a tiny threshold keeps a significant digit ("≤ 0.0%" read as "never")
    ("last_turn_share", 0.00021, "last turn's share of all\nthe speaking time\n\u2264 0.02%"),
])
def test_a_split_reads_in_words(name: str, threshold: float, text: str) -> None:
    """No identifier, no name cut mid-word, at most three lines; "≤ 8.7 s" never split."""
    tree = _one_split(name, threshold)
    assert _split_text(tree, 0) == text
    assert len(text.split("\n")) <= 3
    # for experts, the input's name under the words
    assert _split_text(tree, 0, identifiers=True).startswith(text + "\n[")
    assert name.replace("_", "") in _split_text(tree, 0, True).replace("_", "").replace(
        "\n ", "")


def _raw(**flags: float) -> np.ndarray:
    x = np.zeros(N_FEATURES)
    for k, v in flags.items():
        x[FEATURE_INDEX[k]] = v
    return x


def _drawn(monkeypatch: pytest.MonkeyPatch, tree: TreeModel) -> Any:
    figs: list[Any] = []
    monkeypatch.setattr(drawing, "_png", lambda fig, dpi=150: figs.append(fig) or b"")
    draw_tree(tree, "title")
    return figs[0].axes[0]


def test_yes_under_a_flag_leads_where_a_point_with_the_flag_set_goes(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A flag reads as a question ("last turn: an opinion or a comment?"); the tree sends a
    point with the flag set right (1 > 0.5), so the drawing swaps that split's children:
    its "yes" edge (drawn left) ends at the leaf the tree routes such a point to. A
    quantity's "yes" (≤) is the tree's left branch."""
    tree = _one_split("group_act_5_Acknowledgement", 0.5)
    comment = _raw(seq_chunk_present_5=1.0, seq_chunk_utterance_type_5_Comment=1.0)
    statement = _raw(seq_chunk_present_5=1.0, seq_chunk_utterance_type_5_Statement=1.0)
    assert tree.apply(comment[None])[0] == 2 and tree.apply(statement[None])[0] == 1
    assert branches(tree, 0) == (2, 1)
    ax = _drawn(monkeypatch, tree)
    boxes = {t.get_text(): t.get_position() for t in ax.texts if t.get_bbox_patch()}
    root = boxes["last turn: an opinion or\na comment?"]
    yes, no = boxes["yes"], boxes["no"]
    set_leaf = boxes[_leaf_text(tree, 2)]  # where the comment goes
    unset_leaf = boxes[_leaf_text(tree, 1)]
    assert yes[0] < root[0] < no[0]
    assert set_leaf[0] < root[0] < unset_leaf[0]  # "yes" and the flag-set leaf on the left
    edges = [ln.get_xydata() for ln in ax.get_lines()]
    yes_edge = [e for e in edges if e[1][0] == pytest.approx(set_leaf[0])]
    assert yes_edge and min(e[0][0] for e in yes_edge[0:1]) == pytest.approx(root[0])
    assert yes_edge[0][:, 0].min() <= yes[0] <= yes_edge[0][:, 0].max()

    numeric = _one_split("seq_chunk_duration_5", 8.7)
    assert branches(numeric, 0) == (1, 2)
    short = _raw(seq_chunk_present_5=1.0, seq_chunk_duration_5=3.0)
    assert numeric.apply(short[None])[0] == 1  # 3.0 s <= 8.7 s: yes, drawn left
    ax = _drawn(monkeypatch, numeric)
    boxes = {t.get_text(): t.get_position() for t in ax.texts if t.get_bbox_patch()}
    assert boxes[_leaf_text(numeric, 1)][0] < boxes["yes"][0] < boxes["no"][0]


def test_long_names_wrap_after_a_separator() -> None:
    assert _wrap("seq_chunk_utterance_type_5_Opinion") == "seq_chunk_utterance_\ntype_5_Opinion"
    assert _wrap("group_speaker_human_4") == "group_speaker_human_4"  # 21: kept whole
    assert _wrap("Acknowledgement|INDIVIDUAL") == "Acknowledgement|\nINDIVIDUAL"


def test_the_layout_tucks_a_shallow_leaf_under_its_neighbours_gaps() -> None:
    """A leaf at depth 1 beside a depth-3 subtree: the subtree's 8 leaves set the width, the
    lone leaf adds one box, not a column per level."""
    t = _tree((0, ("Question", 5), _full(3)))
    pos = _check_no_overlap(t)
    texts = _texts(t)
    widths = {k: _box_size(s, FONT)[0] for k, s in texts.items()}
    width = max(x + widths[k] / 2 for k, (x, _) in pos.items())
    leaves = [k for k in pos if t.is_leaf(k)]
    assert width < sum(widths[k] + 0.12 for k in leaves) - 0.5  # narrower than a column each
    _check_no_overlap(_tree(_full(5)))
    _check_no_overlap(_tree((3, _full(2), (4, ("Question", 1), _full(4)))))


def test_a_wide_tree_is_drawn_smaller_down_to_the_minimum() -> None:
    small = _tree(_full(3))
    assert tree_font(small) == FONT
    wide = _tree(_full(6))  # 64 leaves: too wide at 7 pt
    font = tree_font(wide)
    assert MIN_FONT <= font < FONT


def test_the_png_is_as_wide_as_the_layout(monkeypatch: pytest.MonkeyPatch) -> None:
    """A depth-6 tree of 33 leaves (as INDIVIDUAL/INITIATIVE on the simulator, drawn 7005 px
    wide with a 1.9-inch column per leaf) fits the width cap at 150 dpi; edges lie under
    opaque boxes."""
    t = _tree((7, _full(4), (8, ("Statement", 1), (9, _full(3), _full(3)))))
    assert sum(t.is_leaf(k) for k in range(t.n_nodes)) == 33 and t.depth == 6
    png = draw_tree(t, "title")
    width, height = struct.unpack(">II", png[16:24])
    assert width <= (MAX_WIDTH + 1) * 150 and height < 12 * 150
    figs: list[Any] = []
    monkeypatch.setattr(drawing, "_png", lambda fig, dpi=150: figs.append(fig) or b"")
    draw_tree(t, "title")
    ax = figs[0].axes[0]
    boxes = [x for x in ax.texts if x.get_bbox_patch() is not None
             and x.get_text() not in ("yes", "no")]
    assert len(boxes) == t.n_nodes
    assert all(b.get_bbox_patch().get_facecolor()[3] == 1 for b in boxes)  # opaque
    assert max(ln.get_zorder() for ln in ax.get_lines()) < min(b.get_zorder() for b in boxes)
    assert "1 point" in {b.get_text().split("\n")[-1] for b in boxes}


def _leaf_faces(monkeypatch: pytest.MonkeyPatch, tree: TreeModel, **kw: Any) -> dict[str, Any]:
    """Class name -> face colour of its leaf boxes in ``draw_tree``'s figure."""
    figs: list[Any] = []
    monkeypatch.setattr(drawing, "_png", lambda fig, dpi=150: figs.append(fig) or b"")
    draw_tree(tree, "title", **kw)
    faces: dict[str, Any] = {}
    for t in figs[0].axes[0].texts:
        if t.get_bbox_patch() is not None and t.get_text().endswith(("points", "point")):
            faces.setdefault(t.get_text().split("\n")[0].split("\n")[0], set()).add(
                tuple(np.round(t.get_bbox_patch().get_facecolor()[:3], 6)))
    return faces


def test_one_class_has_one_colour_in_every_tree_of_a_bundle(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Leaf colours came from each tree's own class order: "Answer" was the first colour in a
    tree (Answer, Statement) and the second in one (Acknowledgement, Answer). With the
    bundle's mapping a class name has one colour everywhere."""
    from hibridge.explain.drawing import _tint, class_colours

    a = _tree((0, ("Answer", 3), ("Statement", 2)), classes=("Answer", "Statement"))
    b = _tree((0, ("Acknowledgement", 3), ("Answer", 2)), classes=("Acknowledgement", "Answer"))
    colours = class_colours([*a.classes, *b.classes])
    assert len(set(colours.values())) == 3 and list(colours) == [
        "Answer", "Statement", "Acknowledgement"]
    fa = _leaf_faces(monkeypatch, a, colours=colours)
    fb = _leaf_faces(monkeypatch, b, colours=colours)
    answer = {tuple(np.round(_tint(colours["Answer"]), 6))}
    assert fa["Answer"] == fb["Answer"] == answer
    assert fb["Acknowledgement"] != answer
    # without a mapping each tree is coloured by its own classes (the old, mismatched way)
    assert _leaf_faces(monkeypatch, b)["Answer"] != answer


def test_a_title_is_not_broken_at_the_hyphen_of_held_out() -> None:
    from hibridge.explain.drawing import wrap_title

    title = "surrogate 'ALL/RESPONSIVE' (depth 0, held-out fidelity 100.0%)"
    for chars in range(20, 60):
        lines = wrap_title(title, chars).split("\n")
        assert not any(line.endswith("held-") for line in lines), chars
        assert " ".join(lines) == title


def _report(name: str, depth: int, fidelity: float, table: dict[int, float]) -> Any:
    from hibridge.explain.surrogates import TreeReport

    return TreeReport(name=name, classes=("a", "b"), depth=depth, n_leaves=2 ** depth,
                      fidelity=fidelity, train_fidelity=1.0, routed_fidelity=float("nan"),
                      n_train=10, n_holdout=10, n_routed=0, depth_table=table)


def test_the_fidelity_curve_keeps_cross_fitted_values_off_the_lines(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A cross-fitted tree's fidelity pools each fold's own depth, so it lies off its line at
    the stored depth and read as an error: the stored depth is a square ON the line, the
    cross-fitted value a diamond in a column right of the depths, and the legend says both;
    depths beyond the max depth are shaded; the y axis is in %; "joint" is defined; 300 dpi."""
    from matplotlib.patches import Rectangle

    from hibridge.explain.drawing import CURVE_DPI, JOINT_NOTE, draw_curve

    table = {d: 0.80 + 0.02 * d for d in range(1, 9)}
    reports = {"GATE": _report("GATE", 5, 0.932, table),
               "ALL": _report("ALL", 2, 0.97, {d: 0.95 for d in range(1, 9)})}
    figs: list[Any] = []
    monkeypatch.setattr(drawing, "_png", lambda fig, dpi=150: figs.append((fig, dpi)) or b"")
    draw_curve(reports, 0.9, 6, joint=0.94, folds=4)
    (fig, dpi), = figs
    assert dpi == CURVE_DPI == 300
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "GATE: stored depth 5; cross-fitted fidelity 93.2%" in labels
    assert "beyond max depth 6 (not stored)" in labels
    lines = {ln.get_marker(): [] for ln in ax.get_lines()}
    for ln in ax.get_lines():
        lines[ln.get_marker()].append((float(ln.get_xdata()[0]), float(ln.get_ydata()[0]))
                                      if len(ln.get_xdata()) else None)
    squares = [p for p in lines["s"] if p]
    assert sorted(squares) == [(2.0, 0.95), (5.0, pytest.approx(0.90))]  # on the lines
    diamonds = [p for p in lines["D"] if p]
    assert sorted(y for _, y in diamonds) == [0.932, 0.97]
    assert all(x > 8.5 for x, _ in diamonds)  # right of every depth, not on a line
    assert "stored\ntree" in [t.get_text() for t in ax.get_xticklabels()]
    shade = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_alpha()]
    assert shade and shade[0].get_x() == pytest.approx(6.5)  # via axvspan: x from 6.5
    assert ax.yaxis.get_major_formatter()(0.9, 0).startswith("90")
    assert ax.get_ylabel().endswith("(%)")
    assert f"joint 94%: {JOINT_NOTE}" in ax.get_title()


def test_a_leaf_shows_its_share_and_its_real_and_synthetic_points() -> None:
    """Nearly every point of a leaf is synthetic (distillation): the real ones are counted
    apart when the tree knows them, with the share of the leaf's points of its class."""
    tree = _one_split("seq_chunk_duration_5", 8.7, real=(12, 3))
    assert _leaf_text(tree, 1) == "INITIATIVE\n92%\n12 real\n636 synthetic"
    assert _leaf_text(tree, 2) == "RESPONSIVE\n90%\n3 real\n17 synthetic"
    # a tree stored without the real counts: the share and every point
    assert _leaf_text(_one_split("seq_chunk_duration_5", 8.7), 1) == \
        "INITIATIVE\n92%\n648 points"
    # a share that rounds to 100% but is not all
    almost = _one_split("seq_chunk_duration_5", 8.7, value=((0.997, 0.003), (0.0, 1.0)))
    assert _leaf_text(almost, 1).startswith("INITIATIVE\n>99%")


def test_real_counts_route_like_the_tree_and_survive_cut_and_storage() -> None:
    tree = _one_split("seq_chunk_duration_5", 8.7)
    X = np.stack([_raw(seq_chunk_present_5=1.0, seq_chunk_duration_5=d)
                  for d in (1.0, 2.0, 9.0)])
    counted = tree.with_real_counts(X)
    assert counted.n_real.tolist() == [3, 2, 1]
    assert counted.truncated(0).n_real.tolist() == [3]
    arrays = counted.arrays()
    assert arrays["n_real_samples"].tolist() == [3, 2, 1]
    back = TreeModel.from_arrays("T", counted.classes, arrays, TREE_FEATURES)
    assert back.n_real.tolist() == [3, 2, 1]
    old = {k: v for k, v in arrays.items() if k != "n_real_samples"}
    assert TreeModel.from_arrays("T", counted.classes, old, TREE_FEATURES).n_real is None
    from hibridge.errors import BundleError

    with pytest.raises(BundleError, match="n_real_samples"):
        TreeModel.from_arrays("T", counted.classes, {**arrays, "n_real_samples":
                                                     np.array([700, 2, 1])}, TREE_FEATURES)
