"""Surrogate trees: held-out fidelity, depth chosen by the target, distillation kept away from
the held-out points, safe storage (loops refused), exact reload, PNGs, atomic replacement."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _helpers_explain import StubBundle, StubGate, StubModel, resign, synthetic_X  # noqa: E402

from hibridge.errors import BundleError, ConfigError, DataError  # noqa: E402
from hibridge.explain.paths import GATE  # noqa: E402
from hibridge.explain.surrogates import (  # noqa: E402
    DEPTH_TOLERANCE,
    SURROGATE_DIR,
    SurrogateSet,
    _split,
    depth_table,
    fit_surrogates,
    head_targets,
    load_surrogates,
)


@pytest.fixture(scope="module")
def X() -> np.ndarray:
    return synthetic_X(500, seed=1)


@pytest.fixture(scope="module")
def hier(X: np.ndarray) -> tuple[StubModel, SurrogateSet]:
    m = StubModel("addressee-first", seed=2)
    return m, fit_surrogates(X, StubBundle(m, StubGate()), max_depth=4, target=1.0, seed=0,
                             cross_fit=False)


def test_one_tree_per_head_plus_gate(hier: tuple[StubModel, SurrogateSet]) -> None:
    m, ss = hier
    assert list(ss.trees) == [GATE, *m.hierarchy.internal_nodes]
    assert list(ss.trees)[1:4] == ["SPEAK", "ALL", "INDIVIDUAL"]
    assert ss.trees["SPEAK"].classes == ("ALL", "INDIVIDUAL")
    assert set(ss.trees["ALL/RESPONSIVE"].classes) <= {"Acknowledgement", "Follow-up", "Answer"}
    assert ss.trees[GATE].classes == ("SILENT", "SPEAK")
    assert all(t.depth <= 4 for t in ss.trees.values())


def test_flat_model_has_one_behaviour_tree(X: np.ndarray) -> None:
    m = StubModel("flat", seed=0)
    ss = fit_surrogates(X, StubBundle(m), max_depth=3)
    assert list(ss.trees) == ["SPEAK"]
    assert set(ss.trees["SPEAK"].classes) <= set(m.classes)


def test_fidelity_is_agreement_on_held_out_rows(X: np.ndarray,
                                                hier: tuple[StubModel, SurrogateSet]) -> None:
    m, ss = hier
    joint = np.argmax(m.predict_proba(X), axis=1)
    gate_y = (StubGate().predict_proba(X) >= 0.5).astype(int)
    strata = joint.copy()  # every row is a behaviour row here (no speak column)
    tr, ho = _split(strata, 0.25, 0)
    assert len(ho) == 125 and not set(tr) & set(ho)
    targets = head_targets(StubBundle(m), X)
    for head in m.hierarchy.internal_nodes:
        y, labels = targets[head]
        tree = ss.trees[head]
        pred = tree.predict(X[ho])
        expected = float(np.mean(pred == np.asarray(labels, dtype=object)[y[ho]]))
        rep = ss.reports[head]
        assert rep.fidelity == pytest.approx(expected)
        assert rep.n_holdout == 125 and rep.n_train == 375
        assert rep.depth_table[rep.depth] == pytest.approx(rep.fidelity)
        assert sorted(rep.depth_table) == list(range(1, 9))
        assert rep.depth <= 4 and not rep.reached  # target 1.0: the deepest allowed
    assert ss.reports[GATE].fidelity == pytest.approx(float(np.mean(
        ss.trees[GATE].predict(X[ho]) == np.asarray(["SILENT", "SPEAK"], dtype=object)[
            gate_y[ho]])))
    # the shallow stand-in network is easy to imitate: every head above 75 % held out
    assert min(r.fidelity for r in ss.reports.values()) > 0.75
    assert ss.reports[GATE].fidelity > 0.95
    rows = depth_table(ss)
    assert [d for d, _ in rows] == list(range(1, 9))
    assert rows[3][1]["SPEAK"] == pytest.approx(ss.reports["SPEAK"].depth_table[4])


def test_depth_is_the_smallest_reaching_the_target(X: np.ndarray) -> None:
    m = StubModel("flat", seed=0)
    ss = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=6, target=0.9)
    gate = ss.reports[GATE]  # the gate is a 2-feature rule: depth 2 reaches 90 %
    reached = [d for d, v in gate.validation_table.items() if v >= 0.9]
    assert gate.reached and gate.depth == min(reached) <= 2
    assert ss.trees[GATE].depth == gate.depth
    # every tree: the smallest depth reaching the target AND near the best validation depth
    for rep in ss.reports.values():
        vt = rep.validation_table
        good = [d for d, v in vt.items() if v >= 0.9 and v >= max(vt.values()) - DEPTH_TOLERANCE]
        # (a cut tree can be shallower than its depth: splits with equal sides are dropped)
        assert rep.depth <= (min(good) if good else 6)


def test_a_shallow_depth_is_not_kept_when_a_deeper_one_is_clearly_better() -> None:
    from hibridge.explain.surrogates import _fit_one, _Rows

    rng = np.random.default_rng(0)
    X = rng.random((4000, 158)).round(2)
    # depth 1 gets 90 % (x0), depth 2 gets 100 % (x0 and x1)
    y = (X[:, 0] > 0.1).astype(int) * (X[:, 1] <= 0.9)
    seeds = np.arange(len(X))
    val = seeds[:800]
    rows = _Rows(X, y, np.ones(len(X)), seeds)
    tree, rep = _fit_one("T", rows, ("no", "yes"), val, (X[val], y[val]), (X[:500], y[:500]),
                         (X, y), 6, 0.85, 0, None, 0)
    assert rep.validation_table[1] >= 0.85  # depth 1 reaches the target ...
    assert rep.validation_table[2] > rep.validation_table[1] + DEPTH_TOLERANCE
    assert rep.depth == 2 and tree.depth == 2  # ... but depth 2 is kept


def test_depth_is_judged_on_validation_seeds_and_what_was_drawn_around_them(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from hibridge.explain import surrogates
    from hibridge.explain.surrogates import _fit_one, _Rows

    rng = np.random.default_rng(1)
    real = rng.random((1000, 158)).round(2)
    syn = rng.random((3000, 158)).round(2)
    X = np.concatenate([real, syn])
    y = (X[:, 0] > 0.5).astype(int)
    flip = np.zeros(len(X), dtype=bool)
    flip[1000:] = rng.random(3000) < 0.3  # the synthetic points' labels are 30 % noise
    y[flip] = 1 - y[flip]
    seeds = np.concatenate([np.arange(1000), rng.integers(0, 1000, 3000)])
    val = np.arange(200)  # real points 0..199 and the ~600 drawn around them validate
    rows = _Rows(X, y, np.ones(len(X)), seeds)
    args = (("no", "yes"), val, (real[val], y[val]), (real[:100], y[:100]), (real, y[:1000]),
            3, 0.9, 0, None, 3000)
    monkeypatch.setattr(surrogates, "VALIDATION_POINTS", "real")
    _, only_real = _fit_one("T", rows, *args)
    monkeypatch.setattr(surrogates, "VALIDATION_POINTS", "pooled")
    _, pooled = _fit_one("T", rows, *args)
    assert only_real.validation_table[1] == 1.0  # one split on x0 is exact on real points
    pool = ~np.isin(seeds, val)
    noise = float(np.mean(flip[~pool]))  # the pooled points' share of flipped labels
    assert 0.15 < noise < 0.3  # (200 clean real points, ~600 drawn around them)
    assert pooled.validation_table[1] == pytest.approx(1.0 - noise)


def test_silent_rows_experiment_adds_only_fitting_silent_points(
        X: np.ndarray, monkeypatch: pytest.MonkeyPatch) -> None:
    from hibridge.explain import surrogates

    m = StubModel("addressee-first", seed=2)
    speak = (np.arange(len(X)) % 3 == 0).astype(int)
    base = fit_surrogates(X, StubBundle(m), speak=speak, max_depth=3, seed=0, cross_fit=False)
    monkeypatch.setattr(surrogates, "SILENT_ROWS", True)
    more = fit_surrogates(X, StubBundle(m), speak=speak, max_depth=3, seed=0, cross_fit=False)
    n_silent = int(np.sum(speak == 0))
    added = more.reports["SPEAK"].n_synthetic - base.reports["SPEAK"].n_synthetic
    # the silent points of the 75 % fitting part only (none of the held-out 25 %)
    assert 0.7 * n_silent <= added <= 0.8 * n_silent
    assert more.reports["SPEAK"].n_holdout == base.reports["SPEAK"].n_holdout


def _recording_synthesizer(X: np.ndarray, asked: list[np.ndarray]) -> Any:
    """A synthesizer that jitters the real rows it is asked to draw around and records them."""
    from hibridge.explain.distill import Synthetic

    def synth(seeds: np.ndarray, n: int, rng: np.random.Generator) -> Synthetic:
        asked.append(np.asarray(seeds))
        pick = rng.choice(seeds, size=n)
        Xs = X[pick] + rng.normal(scale=0.05, size=(n, X.shape[1])).astype(np.float32)
        return Synthetic(Xs, pick, np.ones(n, dtype=np.int8))

    return synth


def _recording_fits(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Record every tree fit: (tree, its real fitting rows, the rows its synthetic points
    were drawn around)."""
    from hibridge.explain import surrogates

    fits: list[tuple[str, np.ndarray, np.ndarray]] = []
    orig = surrogates._fit_one

    def spy(name: str, rows: Any, labels: Any, val_seeds: Any, real_val: Any, holdout: Any,
            real_fit: Any, *a: Any, **k: Any) -> Any:
        n_real = len(real_fit[1])
        fits.append((name, rows.seed[:n_real].copy(), rows.seed[n_real:].copy()))
        return orig(name, rows, labels, val_seeds, real_val, holdout, real_fit, *a, **k)

    monkeypatch.setattr(surrogates, "_fit_one", spy)
    return fits


def test_synthetic_points_are_drawn_around_fitting_points_only(
        X: np.ndarray, monkeypatch: pytest.MonkeyPatch) -> None:
    m = StubModel("addressee-first", seed=2)
    asked: list[np.ndarray] = []
    synth = _recording_synthesizer(X, asked)
    fits = _recording_fits(monkeypatch)

    ss = fit_surrogates(X, StubBundle(m, StubGate()), synthesizer=synth, max_depth=4,
                        n_synthetic=800, n_gate_synthetic=300, cross_fit=False)
    joint = np.argmax(m.predict_proba(X), axis=1)
    _, ho = _split(joint, 0.25, 0)
    # one pool each for the behaviour trees and the gate, labelled once, drawn around every
    # point; each tree takes only the points drawn around its fitting rows
    assert len(asked) == 2 and all(len(a) == len(X) for a in asked)
    assert len(fits) == len(ss.trees)
    for name, real, drawn in fits:
        assert not set(real.tolist()) & set(ho.tolist())
        assert set(drawn.tolist()) <= set(real.tolist()), name
        assert len(drawn) == (300 if name == GATE else 800)
    assert ss.n_synthetic == 1100
    assert ss.reports["SPEAK"].n_synthetic == 800 and ss.reports[GATE].n_synthetic == 300
    assert ss.reports["SPEAK"].n_holdout == 125  # fidelity on real held-out rows only


def test_behaviour_rows_follow_speak(X: np.ndarray) -> None:
    m = StubModel("addressee-first", seed=2)
    speak = np.zeros(len(X), dtype=int)
    speak[:200] = 1
    ss = fit_surrogates(X, StubBundle(m, StubGate()), speak=speak, max_depth=3, cross_fit=False)
    assert ss.reports["SPEAK"].n_train + ss.reports["SPEAK"].n_holdout == 200
    assert ss.reports[GATE].n_train + ss.reports[GATE].n_holdout == len(X)
    ss_all = fit_surrogates(X, StubBundle(m), speak=speak, max_depth=3, behaviour_rows="all",
                            cross_fit=False)
    assert ss_all.reports["SPEAK"].n_train + ss_all.reports["SPEAK"].n_holdout == len(X)


def test_bad_arguments(X: np.ndarray) -> None:
    m = StubBundle(StubModel("flat"))
    with pytest.raises(ConfigError, match="--max-depth must be an integer between 1 and 30"):
        fit_surrogates(X, m, max_depth=0)
    with pytest.raises(ConfigError, match="--target must be a fidelity"):
        fit_surrogates(X, m, target=1.5)
    with pytest.raises(DataError, match=r"only 3 decision points"):
        fit_surrogates(X[:3], m)
    with pytest.raises(DataError, match=r"shape \(n, 158\)"):
        fit_surrogates(X[:, :10], m)


def test_save_load_round_trip_predicts_like_sklearn(tmp_path: Path, X: np.ndarray,
                                                    hier: tuple[StubModel, SurrogateSet]) -> None:
    m, ss = hier
    ss.save(tmp_path, plots=False)
    folder = tmp_path / SURROGATE_DIR
    assert sorted(p.name for p in folder.iterdir()) == ["manifest.json", "trees.safetensors"]
    back = load_surrogates(tmp_path, m.hierarchy)
    assert list(back.trees) == list(ss.trees)
    for name, tree in back.trees.items():
        orig = ss.trees[name]
        assert np.array_equal(tree.apply(X), orig.apply(X))
        assert np.array_equal(tree.decision_path(X[:50]), orig.decision_path(X[:50]))
        assert list(tree.predict(X)) == list(orig.predict(X))
        assert back.reports[name].fidelity == pytest.approx(ss.reports[name].fidelity)
        assert back.reports[name].validation_table == ss.reports[name].validation_table
    assert back.joint_fidelity == pytest.approx(ss.joint_fidelity)
    assert np.array_equal(back.follow(X[:40]), ss.follow(X[:40]))
    for name, tree in back.trees.items():  # the real fitting points per node, for drawings
        assert tree.n_real is not None
        assert np.array_equal(tree.n_real, ss.trees[name].n_real)
        assert tree.n_real[0] == ss.reports[name].n_train
        assert np.all(tree.n_real <= tree.n_node_samples)
        assert tree.n_node_samples[0] - tree.n_real[0] == ss.reports[name].n_synthetic


def test_tampered_or_missing_surrogates_are_clear_errors(tmp_path: Path,
                                                         hier: tuple[StubModel, SurrogateSet]
                                                         ) -> None:
    m, ss = hier
    with pytest.raises(BundleError, match="run `hibridge surrogates"):
        load_surrogates(tmp_path)
    ss.save(tmp_path, plots=False)
    t = tmp_path / SURROGATE_DIR / "trees.safetensors"
    data = bytearray(t.read_bytes())
    data[-1] ^= 1
    t.write_bytes(bytes(data))
    with pytest.raises(BundleError, match="checksum mismatch"):
        load_surrogates(tmp_path)
    ss.save(tmp_path, plots=False)
    with pytest.raises(BundleError, match="fitted for hierarchy 'addressee-first'"):
        load_surrogates(tmp_path, StubModel("flat").hierarchy)
    man = tmp_path / SURROGATE_DIR / "manifest.json"
    doc = json.loads(man.read_text())
    doc["version"] = 99
    man.write_text(json.dumps(resign(doc)))
    with pytest.raises(BundleError, match="unsupported surrogate format version 99"):
        load_surrogates(tmp_path)
    doc["version"] = 1
    man.write_text(json.dumps(resign(doc)))
    with pytest.raises(BundleError, match="fitted by an older hibridge on standardised"):
        load_surrogates(tmp_path)


def test_an_edited_manifest_is_refused(tmp_path: Path,
                                      hier: tuple[StubModel, SurrogateSet]) -> None:
    """Swapped class lists of two trees (or a fidelity of 1.5) were accepted: every path then
    read "the surrogate tree disagrees with the network" and the text was built on them."""
    m, ss = hier
    ss.save(tmp_path, plots=False)
    man = tmp_path / SURROGATE_DIR / "manifest.json"
    doc = json.loads(man.read_text())
    doc["trees"][0]["fidelity"] = 1.5
    man.write_text(json.dumps(doc))
    with pytest.raises(BundleError, match=f"{man}: checksum mismatch \\(file damaged or "
                                          "edited\\); run `hibridge surrogates"):
        load_surrogates(tmp_path, m.hierarchy)


def test_a_deleted_trees_file_says_which_and_what_to_run(tmp_path: Path,
                                                        hier: tuple[StubModel, SurrogateSet]
                                                        ) -> None:
    m, ss = hier
    ss.save(tmp_path, plots=False)
    t = tmp_path / SURROGATE_DIR / "trees.safetensors"
    t.unlink()
    with pytest.raises(BundleError) as e:
        load_surrogates(tmp_path, m.hierarchy)
    assert str(e.value) == (f"{t}: the surrogate trees file is missing (the manifest "
                            f"manifest.json names it); run `hibridge surrogates {tmp_path} "
                            f"DATA` again")


def forge(folder: Path, mode: str) -> None:
    """Rewrite one child link of the first behaviour tree deep enough (SPEAK for the stand-in)
    in trees.safetensors and re-sign the manifest, as a crafted (not damaged) file would be."""
    import hashlib

    from safetensors.numpy import load, save

    t = folder / "trees.safetensors"
    arrays = dict(load(t.read_bytes()))
    k = 1
    while True:  # the first behaviour tree with two splits below the root
        left = arrays[f"tree{k}.children_left"].copy()
        right = arrays[f"tree{k}.children_right"].copy()
        feature = arrays[f"tree{k}.feature"]
        inner = [i for i in range(1, len(left)) if feature[i] >= 0 and feature[left[i]] >= 0]
        if inner:
            break
        k += 1
    parent = inner[0]
    child = int(left[parent])
    if mode == "self":
        left[child] = child
    elif mode == "ancestor":
        right[child] = parent
    else:
        left[child] = len(left) + 7
    arrays[f"tree{k}.children_left"], arrays[f"tree{k}.children_right"] = left, right
    data = save(arrays)
    t.write_bytes(data)
    man = folder / "manifest.json"
    doc = json.loads(man.read_text())
    doc["tensors_sha256"] = hashlib.sha256(data).hexdigest()
    man.write_text(json.dumps(resign(doc)))


@pytest.mark.parametrize(("mode", "message"), [
    ("self", "the child links loop or join"),
    ("ancestor", "the child links loop or join"),
    ("range", "broken child links"),
])
def test_crafted_looping_tree_is_refused_at_load(tmp_path: Path, mode: str, message: str,
                                                 hier: tuple[StubModel, SurrogateSet]) -> None:
    m, ss = hier
    ss.save(tmp_path, plots=False)
    forge(tmp_path / SURROGATE_DIR, mode)
    with pytest.raises(BundleError, match=f"surrogate tree 'SPEAK': {message}"):
        load_surrogates(tmp_path, m.hierarchy)


def test_pngs_and_atomic_replacement(tmp_path: Path, X: np.ndarray,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    m = StubModel("flat", seed=0)
    ss = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=2)
    ss.save(tmp_path)
    folder = tmp_path / SURROGATE_DIR
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == ["fidelity_by_depth.png", "tree_00_GATE.png", "tree_01_SPEAK.png"]
    assert all((folder / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}

    ss2 = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=3)

    def boom(self: SurrogateSet, name: str) -> bytes:
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(SurrogateSet, "_draw", boom)
    with pytest.raises(RuntimeError, match="drawing failed"):
        ss2.save(tmp_path)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".surrogates")]


class _SortedHierarchyBundle(StubBundle):
    """A bundle as it comes back from disk: its JSON stores the hierarchy with sorted keys, so
    the hierarchy it reports lists some children in another order than the network's own
    heads (ALL/RESPONSIVE: Answer before Follow-up; flat: the classes alphabetically)."""

    @property
    def hierarchy(self):  # noqa: ANN201
        from hibridge.taxonomy import Hierarchy

        h = self.model.hierarchy
        return Hierarchy.from_dict(json.loads(json.dumps(h.to_dict(), sort_keys=True)))


@pytest.mark.parametrize("structure", ["addressee-first", "flat"])
def test_head_probabilities_follow_the_reported_hierarchy(X: np.ndarray, structure: str) -> None:
    from hibridge.explain import _access

    m = StubModel(structure, seed=2)
    b = _SortedHierarchyBundle(m)
    h_net, h_rep = m.hierarchy, b.hierarchy
    moved = [n for n in h_net.internal_nodes
             if h_net.nodes[n].children != h_rep.nodes[n].children]
    assert moved  # the situation of a loaded bundle
    own = m.head_proba(X)
    got = _access.head_probabilities(b, X)
    for head in h_rep.internal_nodes:
        for i, child in enumerate(h_rep.nodes[head].children):
            j = h_net.nodes[head].children.index(child)
            np.testing.assert_allclose(got[head][:, i], own[head][:, j], atol=1e-9)


@pytest.mark.parametrize("structure", ["addressee-first", "flat"])
def test_fidelity_does_not_depend_on_the_children_order(X: np.ndarray, structure: str) -> None:
    m = StubModel(structure, seed=2)
    # one split: five cross-fitted fits give the trees' float ties more chances to break
    # differently when the classes are numbered differently (one point in 125 of one fold)
    a = fit_surrogates(X, StubBundle(m), max_depth=4, seed=0, cross_fit=False)
    b = fit_surrogates(X, _SortedHierarchyBundle(m), max_depth=4, seed=0, cross_fit=False)
    assert b.joint_fidelity == pytest.approx(a.joint_fidelity)
    # (the stand-in's random rows make the participation summaries noise the trees can split)
    assert a.joint_fidelity > 0.55
    for head in a.trees:
        assert b.reports[head].fidelity == pytest.approx(a.reports[head].fidelity)
        # the same tree, its leaves naming the same children
        Xt = X[:100]
        assert list(b.trees[head].predict(Xt)) == list(a.trees[head].predict(Xt))


def test_head_targets_follow_the_networks_decision_path() -> None:
    from hibridge.explain.surrogates import network_heads

    X = synthetic_X(3000, seed=5)
    m = StubModel("addressee-first", seed=3, sharpness=1.0)
    h = m.hierarchy
    b = StubBundle(m)
    targets = network_heads(b, X)
    chosen = np.argmax(m.predict_proba(X), axis=1)
    greedy_differs = 0
    for r in range(len(X)):
        cls = h.classes[int(chosen[r])]
        for head, child in h.decisions(cls):
            assert targets[head].y[r] == child
        greedy_differs += int(any(np.argmax(targets[head].proba[r]) != child
                                  for head, child in h.decisions(cls)))
    assert greedy_differs > 0  # rows where the heads' own argmax walk misses the joint argmax
    # off the path: the head's own argmax; mass = the probability of reaching the head
    p = m.predict_proba(X)
    below = [i for i, c in enumerate(h.classes) if "INDIVIDUAL" in h.path(c)]
    np.testing.assert_allclose(targets["INDIVIDUAL"].mass, p[:, below].sum(axis=1))
    off = ~np.isin(chosen, below)
    assert np.array_equal(targets["INDIVIDUAL"].y[off],
                          np.argmax(targets["INDIVIDUAL"].proba[off], axis=1))


def test_soft_trees_fit_probabilities_and_round_trip(tmp_path: Path, X: np.ndarray) -> None:
    m = StubModel("addressee-first", seed=2)
    b = StubBundle(m, StubGate())
    ss = fit_surrogates(X, b, max_depth=4, seed=0, soft=True, weighting="mass",
                        cross_fit=False)
    hard = fit_surrogates(X, b, max_depth=4, seed=0, cross_fit=False)
    for head in m.hierarchy.internal_nodes:
        t = ss.trees[head]
        # a regression tree's leaves hold mean probabilities over all the head's children
        assert t.classes == tuple(m.hierarchy.nodes[c].label
                                  for c in m.hierarchy.nodes[head].children)
        leaves = t.feature < 0
        np.testing.assert_allclose(t.value[leaves].sum(axis=1), 1.0, atol=1e-6)
        assert ss.reports[head].fidelity > 0.6
    assert ss.joint_fidelity > hard.joint_fidelity - 0.15
    # the gate's soft tree: each leaf holds (threshold, mean p(speak) of its fitting rows),
    # so it says SPEAK exactly where that mean exceeds the gate's threshold
    g = ss.trees[GATE]
    held = {r.tobytes() for r in ss.holdout_points["gate"]}
    fit_X = np.array([r for r in X.astype(np.float64) if r.tobytes() not in held])
    assert len(fit_X) == len(X) - len(held)
    p = StubGate().predict_proba(fit_X)
    leaf_of = g.apply(fit_X)
    for leaf in np.unique(leaf_of):
        assert g.value[leaf, 0] == pytest.approx(StubGate.threshold)
        assert g.value[leaf, 1] == pytest.approx(float(np.mean(p[leaf_of == leaf])), abs=1e-6)
    ss.save(tmp_path / "b", plots=False)
    back = load_surrogates(tmp_path / "b", m.hierarchy)
    for name in ss.trees:
        assert list(back.trees[name].predict(X)) == list(ss.trees[name].predict(X))
    with pytest.raises(ConfigError, match="weighting"):
        fit_surrogates(X, b, weighting="path")


def test_cross_fitting_judges_every_point_once_by_trees_that_never_saw_it(
        tmp_path: Path, X: np.ndarray, monkeypatch: pytest.MonkeyPatch) -> None:
    m = StubModel("addressee-first", seed=2)
    asked: list[np.ndarray] = []
    synth = _recording_synthesizer(X, asked)
    fits = _recording_fits(monkeypatch)

    ss = fit_surrogates(X, StubBundle(m, StubGate()), synthesizer=synth, max_depth=4,
                        n_synthetic=400, n_gate_synthetic=200, seed=0)
    assert ss.folds == 4
    # the two pools (behaviour, gate) are drawn once, around every point
    assert len(asked) == 2 and all(len(a) == len(X) for a in asked)
    # 4 folds, then the kept trees, each fitting every tree once
    n_trees = len(ss.trees)
    assert len(fits) == 5 * n_trees
    everyone = set(range(len(X)))
    held = []
    for k in range(5):
        part = fits[k * n_trees:(k + 1) * n_trees]
        used = {frozenset(real.tolist()) for _, real, _ in part}
        assert len(used) == 1  # the gate's fitting rows are the heads' (one fold)
        held.append(everyone - set(next(iter(used))))
        for name, real, drawn in part:  # nothing drawn around a held-out point
            assert set(drawn.tolist()) <= set(real.tolist()), name
            assert len(drawn) == (200 if name == GATE else 400)
    assert [len(h) for h in held[:4]] == [125] * 4 and held[4] == set()
    assert set().union(*held[:4]) == everyone and sum(len(h) for h in held) == len(X)
    assert len({r.tobytes() for r in ss.holdout_points["behaviour"]}) == len(X)
    for rep in ss.reports.values():
        assert rep.n_holdout == rep.n_train == len(X)
        assert rep.fold_n_holdout == (125, 125, 125, 125)
        assert rep.fidelity == pytest.approx(float(np.mean(rep.fold_fidelity)))
    # the kept trees are fitted on every real point: at least as faithful on them as the
    # folds' trees were on the points they never saw
    assert ss.reports[GATE].train_fidelity >= ss.reports[GATE].fidelity - 0.02
    ss.save(tmp_path / "b", plots=False)
    back = load_surrogates(tmp_path / "b", m.hierarchy)
    assert back.folds == 4
    for name, rep in ss.reports.items():
        assert back.reports[name].fold_fidelity == pytest.approx(rep.fold_fidelity)
        assert back.reports[name].fold_n_holdout == rep.fold_n_holdout
    single = fit_surrogates(X, StubBundle(m, StubGate()), max_depth=4, cross_fit=False)
    assert single.folds == 1 and single.reports["SPEAK"].fold_fidelity == ()


@pytest.mark.parametrize("cross_fit", [True, False])
def test_progress_counts_up_to_its_total(X: np.ndarray, cross_fit: bool) -> None:
    calls: list[tuple[str, int, int]] = []
    m = StubModel("addressee-first", seed=2)
    fit_surrogates(X, StubBundle(m, StubGate()), max_depth=2, cross_fit=cross_fit,
                   progress=lambda what, done, total: calls.append((what, done, total)))
    totals = {t for _, _, t in calls}
    assert len(totals) == 1
    assert calls[0][:2] == ("labelling synthetic points", 0)  # shown before the first wait
    assert [d for _, d, _ in calls] == list(range(len(calls)))
    assert calls[-1][1] == calls[-1][2]  # ends at 100 %, never beyond


def _xor_rows(n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """y = x0 XOR x1, and x2 = y with 10% of it flipped: CART's greedy root is x2 (the split
    with the largest immediate gain), though a root on x0 makes y exact at depth 2."""
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 2, n)
    b = (rng.random(n) < np.where(a == 1, 0.8, 0.5)).astype(np.int64)
    y = a ^ b
    x2 = np.where(rng.random(n) < 0.1, 1 - y, y)
    X = np.stack([a, b, x2], axis=1).astype(np.float64)
    return X, y.astype(np.int64)


def test_a_forced_root_routes_to_two_greedy_halves() -> None:
    from sklearn.tree import DecisionTreeClassifier

    from hibridge.explain.surrogates import _rooted_tree

    X, y = _xor_rows()
    names = ("a", "b", "c")
    tree = _rooted_tree("t", X.astype(np.float32), y, None, 3, 0, ["no", "yes"], names,
                        (0, 0.5))
    assert tree.feature[0] == 0 and tree.threshold[0] == 0.5 and tree.depth <= 3
    assert tree.n_node_samples[0] == len(y)
    left = X[:, 0] <= 0.5
    want = np.empty(len(y), dtype=object)
    for side in (left, ~left):
        sk = DecisionTreeClassifier(max_depth=2, random_state=0).fit(
            X[side].astype(np.float32), y[side])
        want[side] = np.array(["no", "yes"], dtype=object)[sk.predict(X[side].astype(np.float32))]
    assert list(tree.predict(X)) == list(want)
    # the root's class fractions are the whole sample's
    assert tree.value[0] == pytest.approx(np.bincount(y) / len(y))


def test_root_lookahead_finds_the_root_greedy_cart_misses() -> None:
    from sklearn.tree import DecisionTreeClassifier

    from hibridge.explain.surrogates import _choose_root, _rooted_tree, _Rows

    X, y = _xor_rows(600, seed=1)
    greedy = DecisionTreeClassifier(max_depth=2, random_state=0).fit(X, y)
    assert greedy.tree_.feature[0] == 2  # the trap
    rows = _Rows(X, y, np.ones(len(y)), np.arange(len(y)))
    root = _choose_root(rows, len(y), 2, 0, 3)
    assert root is not None and root[0] in (0, 1)
    Xt, yt = _xor_rows(300, seed=2)
    tree = _rooted_tree("t", X.astype(np.float32), y, None, 2, 0, ["0", "1"], ("a", "b", "c"),
                        root)
    assert np.mean(tree.predict(Xt).astype(int) == yt) == 1.0
    assert np.mean(greedy.predict(Xt) == yt) < 0.95
    # one candidate is greedy CART; so is a tie (here: a problem with no trap)
    assert _choose_root(rows, len(y), 2, 0, 1) is None
    easy = _Rows(X, (X[:, 2] > 0.5).astype(np.int64), np.ones(len(y)), np.arange(len(y)))
    assert _choose_root(easy, len(y), 2, 0, 3) is None


def test_root_candidates_must_be_positive(X: np.ndarray) -> None:
    with pytest.raises(ConfigError, match="root_candidates must be at least 1"):
        fit_surrogates(X, StubBundle(StubModel("flat", seed=0)), root_candidates=0)


def test_fits_in_threads_give_the_serial_trees(X: np.ndarray) -> None:
    m = StubModel("addressee-first", seed=2)
    synth = _recording_synthesizer(X, [])
    calls: list[int] = []
    runs = [fit_surrogates(X, StubBundle(m, StubGate()), synthesizer=synth, max_depth=4,
                           n_synthetic=400, n_gate_synthetic=200, seed=3, workers=w,
                           progress=lambda what, done, total: calls.append(done))
            for w in (1, 3)]
    a, b = runs
    assert list(a.trees) == list(b.trees)
    for name, tree in a.trees.items():
        for key, arr in tree.arrays().items():
            assert np.array_equal(arr, b.trees[name].arrays()[key]), (name, key)
        assert b.reports[name].fold_fidelity == a.reports[name].fold_fidelity
    assert b.joint_fidelity == a.joint_fidelity
    half = len(calls) // 2  # each run counts 0, 1, ... to its total, threads or not
    assert calls[:half] == calls[half:] == list(range(half))
    with pytest.raises(ConfigError, match="--workers must be at least 1"):
        fit_surrogates(X, StubBundle(m), workers=0)


def test_the_fidelity_curve_starts_a_step_below_its_lowest_value():
    """The curve's y-axis: the lowest value floored to 0.05, less 0.05 (0.781 -> 0.70), never
    below 0; NaN (a head without held-out points) is ignored."""
    from hibridge.explain.drawing import curve_floor

    assert curve_floor([0.9, 0.781, 0.99, float("nan")]) == pytest.approx(0.70)
    assert curve_floor([0.9, 0.95]) == pytest.approx(0.85)
    assert curve_floor([0.03]) == 0.0
    assert curve_floor([float("nan")]) == 0.0


def test_a_flat_models_behaviour_tree_is_titled_as_the_10_class_tree(
        tmp_path: Path, X: np.ndarray, hier: tuple[StubModel, SurrogateSet],
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A flat model's one tree has the head id SPEAK, as the hierarchical models' first head;
    beside the GATE tree (leaves SPEAK / SILENT) its drawing must say it picks the behaviour
    among the 10 classes. Hierarchical heads keep their ids."""
    from hibridge.explain import drawing

    flat = fit_surrogates(X, StubBundle(StubModel("flat", seed=0), StubGate()), max_depth=2)
    rep = flat.reports["SPEAK"]
    below = ", below the 90% target" if rep.fidelity < 0.9 else ""  # the stub's is below
    assert flat.tree_title("SPEAK") == (
        f"behaviour (10 classes): surrogate of the flat model (depth {rep.depth}, held-out "
        f"fidelity {rep.fidelity:.1%}{below})")
    assert flat.tree_title(GATE).startswith("surrogate 'GATE' (depth ")
    _, ss = hier
    assert ss.tree_title("SPEAK").startswith("surrogate 'SPEAK' (depth ")
    assert ss.tree_title("ALL/RESPONSIVE").startswith("surrogate 'ALL/RESPONSIVE' (depth ")
    titles: list[str] = []
    monkeypatch.setattr(drawing, "draw_tree",
                        lambda tree, title, **kw: titles.append(title) or b"")
    flat.save(tmp_path)
    assert titles == [flat.tree_title(GATE), flat.tree_title("SPEAK")]
    assert "10 classes" in titles[1]


def test_a_tree_title_says_below_target_and_constant(
        hier: tuple[StubModel, SurrogateSet], monkeypatch: pytest.MonkeyPatch) -> None:
    """A tree below the fidelity target says so in its title; a one-leaf tree says what it
    always answers instead of only "fidelity 100.0%"; every tree of the set is drawn with
    the set's one class -> colour mapping."""
    import copy

    from hibridge.explain import drawing
    from hibridge.explain.trees import TreeModel

    _, ss = copy.deepcopy(hier)
    name = next(n for n in ss.heads if ss.trees[n].n_nodes > 1)
    rep = ss.reports[name]
    rep.fidelity, rep.target = 0.889, 0.9
    assert ss.tree_title(name).endswith("held-out fidelity 88.9%, below the 90% target)")
    rep.fidelity = 0.95
    assert "below" not in ss.tree_title(name)
    t = ss.trees[name]
    cls = t.classes[1]
    ss.trees[name] = TreeModel(t.name, t.classes, np.array([-1]), np.array([-1]),
                               np.array([-2]), np.array([0.0]),
                               np.array([[0.0, 1.0] + [0.0] * (len(t.classes) - 2)]),
                               np.array([50]), np.zeros(1))
    rep.fidelity = 1.0
    assert ss.tree_title(name).endswith(
        f": constant, the network always chooses {cls} here (one leaf; held-out fidelity "
        "100.0%)")
    rep.fidelity = 0.8
    assert ss.tree_title(name).endswith(
        f": constant, always {cls} (one leaf; the network chooses it on 80.0% of the held-out "
        "points, below the 90% target)")
    seen: list[Any] = []
    monkeypatch.setattr(drawing, "draw_tree",
                        lambda tree, title, colours=None: seen.append(colours) or b"")
    for n in ss.trees:
        ss._draw(n)
    assert all(c == seen[0] for c in seen) and seen[0] == ss.class_colours()
    assert set(seen[0]) == {c for tr in ss.trees.values() for c in tr.classes}
