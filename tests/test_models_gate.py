"""The speak gate: learns, threshold tuning, reproducibility, persistence."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers_models import sim_data, synthetic
from sklearn.metrics import roc_auc_score

from hibridge.errors import ConfigError
from hibridge.models import SpeakGate, load_model

QUICK = {"max_epochs": 4, "aug_copies": 1}


def _binary(n=300, seed=0):
    X, y = synthetic(n, n_classes=2, seed=seed)
    return X, y


def test_gate_reproducible_and_round_trip(tmp_path):
    X, s = _binary()
    a = SpeakGate(QUICK, seed=2).fit(X, s)
    b = SpeakGate(QUICK, seed=2).fit(X, s)
    p = a.predict_proba(X)
    assert p.shape == (300,) and ((p > 0) & (p < 1)).all()
    np.testing.assert_array_equal(p, b.predict_proba(X))
    a.threshold = 0.37
    a.save(tmp_path / "g")
    back = load_model(tmp_path / "g")
    assert isinstance(back, SpeakGate) and back.threshold == 0.37
    np.testing.assert_array_equal(back.predict_proba(X), p)
    np.testing.assert_array_equal(back.predict(X), (p >= 0.37).astype(int))


def test_tune_threshold_maximises_balanced_accuracy():
    X, s = _binary(400, seed=1)
    g = SpeakGate({"max_epochs": 30}, seed=0).fit(X[:300], s[:300])
    Xv, sv = X[300:], s[300:]
    t = g.tune_threshold(Xv, sv)
    assert g.threshold == t
    p = g.predict_proba(Xv)

    def bacc(th):
        pred = p >= th
        return 0.5 * (np.mean(pred[sv == 1]) + np.mean(~pred[sv == 0]))

    best = bacc(t)
    assert all(bacc(c) <= best + 1e-12 for c in np.linspace(0, 1, 101))
    assert best >= bacc(0.5)
    with pytest.raises(ConfigError, match="unknown threshold metric 'auc'"):
        g.tune_threshold(Xv, sv, metric="auc")


@pytest.mark.slow
def test_gate_learns_simulator_policy():
    """Paper defaults on ~4000 mall decision points. Measured on seed 11: AUC 0.885 against
    the true policy's 0.902 (the ceiling); margin 0.05."""
    d = sim_data()
    g = SpeakGate(seed=0).fit(d.X, d.train.speak)
    auc = roc_auc_score(d.test.speak, g.predict_proba(d.X_test))
    oracle = roc_auc_score(d.test.speak, [t.p_speak for t in d.truth_test])
    assert auc > oracle - 0.05, (auc, oracle)
    pred = g.predict(d.X_test)
    s = d.test.speak
    bacc = 0.5 * (np.mean(pred[s == 1] == 1) + np.mean(pred[s == 0] == 0))
    assert bacc > 0.75, bacc


def test_a_gate_given_one_class_only_is_refused_with_what_to_do():
    """A table of robot turns only trained a gate on SPEAK alone: `hibridge train` ended with
    "balanced accuracy nan" and a gate that always speaks."""
    from hibridge.errors import DataError
    from hibridge.estimators import gate_frame, make_estimator
    from hibridge.simulation import simulate

    X, y, _ = gate_frame(simulate("mall", 8, seed=0)[0])
    speaks = np.asarray(y) == "SPEAK"
    with pytest.raises(DataError, match=r"gate: every one of the \d+ training decision points "
                                        "is 'SPEAK', so the gate cannot learn when the robot "
                                        "stays silent"):
        make_estimator("gate", max_epochs=1).fit(X[speaks], np.asarray(y)[speaks])
