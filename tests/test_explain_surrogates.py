"""Surrogate trees: held-out fidelity, safe storage, exact reload, PNGs, atomic replacement."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _helpers_explain import StubGate, StubModel, synthetic_X  # noqa: E402

from hibridge.errors import BundleError, ConfigError, DataError  # noqa: E402
from hibridge.explain.paths import GATE  # noqa: E402
from hibridge.explain.surrogates import (  # noqa: E402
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
    return m, fit_surrogates(X, m, StubGate(), max_depth=4, seed=0)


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
    ss = fit_surrogates(X, m, None, max_depth=3)
    assert list(ss.trees) == ["SPEAK"]
    assert set(ss.trees["SPEAK"].classes) <= set(m.classes)


def test_fidelity_is_agreement_on_held_out_rows(X: np.ndarray,
                                                hier: tuple[StubModel, SurrogateSet]) -> None:
    m, ss = hier
    joint = np.argmax(m.predict_proba(X), axis=1)
    tr, ho = _split(joint, 0.25, 0)
    assert len(ho) == 125 and not set(tr) & set(ho)
    targets = head_targets(m, X)
    for head in m.hierarchy.internal_nodes:
        y, labels = targets[head]
        tree = ss.trees[head]
        pred = tree.predict(X[ho])
        expected = float(np.mean(pred == np.asarray(labels, dtype=object)[y[ho]]))
        rep = ss.reports[head]
        assert rep.fidelity == pytest.approx(expected)
        assert rep.n_holdout == 125 and rep.n_train == 375
        assert rep.depth_table[4] == pytest.approx(rep.fidelity)
        assert sorted(rep.depth_table) == list(range(1, 9))
    # the shallow stand-in network is easy to imitate: every head above 75 % held out
    assert min(r.fidelity for r in ss.reports.values()) > 0.75
    assert ss.reports[GATE].fidelity > 0.95
    rows = depth_table(ss)
    assert [d for d, _ in rows] == list(range(1, 9))
    assert rows[3][1]["SPEAK"] == pytest.approx(ss.reports["SPEAK"].fidelity)


def test_behaviour_rows_follow_speak(X: np.ndarray) -> None:
    m = StubModel("addressee-first", seed=2)
    speak = np.zeros(len(X), dtype=int)
    speak[:200] = 1
    ss = fit_surrogates(X, m, StubGate(), speak=speak, max_depth=3)
    assert ss.reports["SPEAK"].n_train + ss.reports["SPEAK"].n_holdout == 200
    assert ss.reports[GATE].n_train + ss.reports[GATE].n_holdout == len(X)
    ss_all = fit_surrogates(X, m, None, speak=speak, max_depth=3, behaviour_rows="all")
    assert ss_all.reports["SPEAK"].n_train + ss_all.reports["SPEAK"].n_holdout == len(X)


def test_bad_arguments(X: np.ndarray) -> None:
    m = StubModel("flat")
    with pytest.raises(ConfigError, match="--max-depth must be an integer between 1 and 30"):
        fit_surrogates(X, m, max_depth=0)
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
        sk = ss._sklearn[name]
        assert np.array_equal(tree.apply(X), sk.apply(X))
        assert np.array_equal(tree.decision_path(X[:50]), sk.decision_path(X[:50]).toarray())
        labels = np.asarray(tree.classes, dtype=object)
        assert np.array_equal(tree.predict(X), labels[np.searchsorted(sk.classes_,
                                                                      sk.predict(X))])
        assert back.reports[name].fidelity == pytest.approx(ss.reports[name].fidelity)
    assert back.joint_fidelity == pytest.approx(ss.joint_fidelity)
    assert np.array_equal(back.follow(X[:40]), ss.follow(X[:40]))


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
    man.write_text(json.dumps(doc))
    with pytest.raises(BundleError, match="unsupported surrogate format version 99"):
        load_surrogates(tmp_path)


def test_pngs_and_atomic_replacement(tmp_path: Path, X: np.ndarray,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    m = StubModel("flat", seed=0)
    ss = fit_surrogates(X, m, StubGate(), max_depth=2)
    ss.save(tmp_path)
    folder = tmp_path / SURROGATE_DIR
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == ["tree_00_GATE.png", "tree_01_SPEAK.png"]
    assert all((folder / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}

    ss2 = fit_surrogates(X, m, StubGate(), max_depth=3)

    def boom(self: SurrogateSet, name: str) -> bytes:
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(SurrogateSet, "_draw", boom)
    with pytest.raises(RuntimeError, match="drawing failed"):
        ss2.save(tmp_path)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".surrogates")]
