"""``linear_mix``: the ensemble mixed with an L1 logistic regression of the same inputs.

Hand-computed mixture weights, the fitted model equal to its parts, each linear expert fitted
on its member's training part only (so the weight is fitted on honest held-out rows), the
round trip, older ensembles without experts, and the gate refusing the key. Real SPRING data.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hibridge.errors import ConfigError
from hibridge.estimators import behaviour_frame, load_estimator, make_estimator
from hibridge.estimators.ensemble import LINEAR_GRID, MIX_GRID, fit_mixture, mix

FAST = {"max_epochs": 2, "aug_copies": 0, "tail_keep": 0}  # the mixture alone


def test_fit_mixture_picks_the_weights_of_least_nll_by_hand():
    y = np.array([0, 1, 0, 1])
    net = np.array([[0.5, 0.5]] * 4)             # knows nothing
    lin = np.array([[0.9, 0.1], [0.1, 0.9]] * 2)  # always right
    prior = np.array([0.5, 0.5])
    b, a = fit_mixture(net, y, prior, lin)
    # p(y) = (1-a)((1-b) 0.5 + 0.9 b) + 0.5 a: largest at the largest b and a = 0
    assert (b, a) == (max(LINEAR_GRID), 0.0)
    # without the linear expert: the prior alone, exactly as before (ties keep a = 0)
    assert fit_mixture(net, y, prior) == (0.0, 0.0)
    wrong = np.array([[0.05, 0.95], [0.95, 0.05]] * 2)  # always confidently wrong
    b, a = fit_mixture(wrong, y, prior)
    assert b == 0.0 and a == max(MIX_GRID)  # the prior rescues the most it may
    # the linear expert wins over the prior when it is right
    assert fit_mixture(wrong, y, prior, lin)[0] == max(LINEAR_GRID)
    p = mix(wrong, prior, 0.2, lin, 0.5)
    np.testing.assert_allclose(p[0], 0.8 * (0.5 * wrong[0] + 0.5 * lin[0]) + 0.2 * prior)


@pytest.fixture(scope="module")
def spring_frames(spring_dataset):
    return behaviour_frame(spring_dataset)


def test_the_model_is_its_parts_mixed_and_each_expert_saw_only_its_members_rows(
        spring_frames, monkeypatch, tmp_path):
    from hibridge.baselines import classic
    from hibridge.models.deterministic import DeterministicModel

    X, y, _ = spring_frames
    linear_rows: list[np.ndarray] = []
    member_rows: list[np.ndarray] = []
    real_fit, real_member_fit = classic.SparseLogRegBaseline.fit, DeterministicModel.fit

    def spy(self, Xs, yi, **kw):
        linear_rows.append(np.asarray(Xs).copy())
        return real_fit(self, Xs, yi, **kw)

    def member_spy(self, Xs, yi, **kw):
        member_rows.append(np.asarray(Xs).copy())
        return real_member_fit(self, Xs, yi, **kw)

    monkeypatch.setattr(classic.SparseLogRegBaseline, "fit", spy)
    monkeypatch.setattr(DeterministicModel, "fit", member_spy)
    est = make_estimator("flat-deterministic", seed=3, n_members=3, linear_mix=True,
                         **FAST).fit(X, y)
    # expert k was fitted on exactly member k's training rows, never on its validation rows
    assert len(linear_rows) == len(member_rows) == 3
    for lin_rows, net_rows in zip(linear_rows, member_rows, strict=True):
        np.testing.assert_array_equal(lin_rows, net_rows)
        assert len(lin_rows) < len(X)
    eng = est.engine_
    assert len(eng.linear) == 3 and 0.0 < eng.linear_mix <= max(LINEAR_GRID)
    Xs = est.standardizer_.transform(X.to_numpy(dtype=np.float64))
    nets = np.mean([m.predict(Xs).proba for m in eng.members], axis=0)
    lin = np.mean([m.predict_proba(Xs) for m in eng.linear], axis=0)
    want = mix(nets, eng.prior, eng.mix, lin, eng.linear_mix)
    np.testing.assert_allclose(est.predict_proba(X), want / want.sum(1, keepdims=True),
                               atol=1e-12)
    # the heads follow the mixed joint, and the round trip predicts bit for bit
    est.save(tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "engine" / "ensemble.json").read_text())
    assert doc["format"] == "hibridge-ensemble/2"  # an older reader refuses, never ignores
    assert doc["linear"] == 3 and doc["linear_mix"] == eng.linear_mix
    back = load_estimator(tmp_path / "m")
    np.testing.assert_array_equal(back.predict_proba(X), est.predict_proba(X))


def test_without_the_key_nothing_changes_and_older_ensembles_load(spring_frames, tmp_path):
    X, y, _ = spring_frames
    off = make_estimator("flat-deterministic", seed=1, n_members=2, **FAST).fit(X, y)
    assert off.engine_.linear == [] and off.engine_.linear_mix == 0.0
    off.save(tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "engine" / "ensemble.json").read_text())
    assert doc["format"] == "hibridge-ensemble/1"  # the older layout, unchanged
    assert "linear" not in doc and "linear_mix" not in doc
    np.testing.assert_array_equal(load_estimator(tmp_path / "m").predict_proba(X),
                                  off.predict_proba(X))


def test_the_gate_refuses_linear_mix():
    with pytest.raises(ConfigError, match="linear_mix"):
        make_estimator("gate", linear_mix=True).resolved_params()
