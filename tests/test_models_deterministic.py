"""Deterministic behaviour models: path probabilities, tree distance, penalty, learning,
persistence, reproducibility, user-defined hierarchies."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _helpers_models import sim_data, synthetic

from hibridge.errors import BundleError, DataError
from hibridge.models import DeterministicModel, load_model, make_model
from hibridge.models.nets import expected_tree_distance
from hibridge.taxonomy import JOINT_CLASSES, builtin_hierarchy, participant_hierarchy

QUICK = {"max_epochs": 3, "aug_copies": 1}
HIERARCHIES = [builtin_hierarchy(s) for s in ("flat", "addressee-first", "dialogue-act-first")]
HIERARCHIES.append(participant_hierarchy())


@pytest.mark.parametrize("h", HIERARCHIES, ids=lambda h: h.name)
def test_path_probabilities_are_products_of_heads(h):
    X, y = synthetic(120, n_classes=len(h.classes))
    m = DeterministicModel(h, QUICK, seed=1).fit(X, y)
    P = m.predict_proba(X[:30])
    heads = m.head_proba(X[:30])
    assert P.shape == (30, len(h.classes)) and P.dtype == np.float64
    np.testing.assert_allclose(P.sum(1), 1.0, atol=1e-12)
    assert set(heads) == set(h.internal_nodes)
    for ci, c in enumerate(h.classes):
        prod = np.ones(30)
        for head, child in h.decisions(c):
            prod *= heads[head][:, child]
        np.testing.assert_allclose(P[:, ci], prod, rtol=1e-5, atol=1e-7)
    for v in heads.values():
        np.testing.assert_allclose(v.sum(1), 1.0, atol=1e-12)


def test_tree_distance_hand_checked():
    af, daf, flat = (builtin_hierarchy(s) for s in
                     ("addressee-first", "dialogue-act-first", "flat"))
    assert af.distance("Question|ALL", "Statement|ALL") == 2       # same ALL/INITIATIVE
    assert af.distance("Question|ALL", "Answer|ALL") == 4          # INITIATIVE vs RESPONSIVE
    assert af.distance("Question|ALL", "Question|INDIVIDUAL") == 6  # other addressee branch
    assert daf.distance("Question|ALL", "Question|INDIVIDUAL") == 2
    assert daf.distance("Question|ALL", "Statement|ALL") == 4
    assert daf.distance("Question|ALL", "Answer|INDIVIDUAL") == 6
    D = flat.distance_matrix
    assert (np.diag(D) == 0).all() and (D[~np.eye(10, dtype=bool)] == 2).all()


def test_penalty_on_hand_example():
    h = builtin_hierarchy("addressee-first")
    D = torch.tensor(h.distance_matrix)
    p = torch.zeros(1, 10, dtype=torch.float64)
    p[0, h.class_index["Question|ALL"]] = 0.5
    p[0, h.class_index["Statement|ALL"]] = 0.3
    p[0, h.class_index["Question|INDIVIDUAL"]] = 0.2
    target = torch.tensor([h.class_index["Question|ALL"]])
    assert expected_tree_distance(p, target, D).item() == pytest.approx(0.3 * 2 + 0.2 * 6)

    # the model's objective: ce_weight * CE + lambda_h * E_p[d_H]
    flat = builtin_hierarchy("flat")
    m = DeterministicModel(flat, {"ce_weight": 0.5, "lambda_h": 2.0})
    loss = m._loss_fn(np.zeros(4, dtype=np.int64))
    probs = torch.tensor([[0.7, 0.1, 0.2] + [0.0] * 7])
    logits = torch.log(probs.clamp_min(1e-30))
    value = loss({"SPEAK": logits}, torch.tensor([0])).item()
    assert value == pytest.approx(0.5 * -math.log(0.7) + 2.0 * (0.1 * 2 + 0.2 * 2), rel=1e-5)


def test_class_weighted_loss_upweights_rare_class():
    flat = builtin_hierarchy("flat")
    y = np.array([0] * 8 + [1] * 2)
    m = DeterministicModel(flat, {"class_weighted": True, "max_class_weight": 10.0,
                                  "ce_weight": 1.0})
    loss = m._loss_fn(y)
    logits = {"SPEAK": torch.zeros(2, 10)}
    # weighted mean CE with equal per-row CE is still log(10)
    assert loss(logits, torch.tensor([0, 1])).item() == pytest.approx(math.log(10), rel=1e-6)
    lg = torch.zeros(2, 10)
    lg[1, 1] = 5.0  # rare row well predicted -> weighted loss lower than unweighted
    w_loss = loss({"SPEAK": lg}, torch.tensor([0, 1])).item()
    u_loss = DeterministicModel(flat, {"ce_weight": 1.0})._loss_fn(y)(
        {"SPEAK": lg}, torch.tensor([0, 1])).item()
    assert w_loss < u_loss


def test_same_seed_same_model_and_round_trip(tmp_path):
    X, y = synthetic(200)
    rng_state = torch.get_rng_state()
    a = make_model("dialogue-act-first", "deterministic", QUICK, seed=3).fit(X, y)
    assert torch.equal(torch.get_rng_state(), rng_state)  # caller's RNG untouched
    b = make_model("dialogue-act-first", "deterministic", QUICK, seed=3).fit(X, y)
    c = make_model("dialogue-act-first", "deterministic", QUICK, seed=4).fit(X, y)
    np.testing.assert_array_equal(a.predict_proba(X), b.predict_proba(X))
    assert not np.array_equal(a.predict_proba(X), c.predict_proba(X))
    a.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert isinstance(back, DeterministicModel) and back.hierarchy == a.hierarchy
    np.testing.assert_array_equal(back.predict_proba(X), a.predict_proba(X))
    assert back.params == a.params and back.history_.epochs_run == a.history_.epochs_run
    assert back.top_k(X[:2], 3) == a.top_k(X[:2], 3)
    with pytest.raises(BundleError, match="holds a 'deterministic' model, expected gate"):
        from hibridge.models import SpeakGate
        SpeakGate.load(tmp_path / "m")


def test_bad_inputs():
    m = make_model("flat", "deterministic", QUICK)
    with pytest.raises(DataError, match="not trained"):
        m.predict_proba(np.zeros((1, 158)))
    X, y = synthetic(50)
    with pytest.raises(DataError, match=r"class indices in 0..9"):
        m.fit(X, y + 5)
    m.fit(X, y)
    with pytest.raises(DataError, match="has 10 features, the model expects 158"):
        m.predict_proba(np.zeros((2, 10)))
    with pytest.raises(DataError, match="NaN"):
        m.predict_proba(np.full((2, 158), np.nan))


def test_user_hierarchy_learns_without_new_code(tmp_path):
    h = participant_hierarchy()
    X, y = synthetic(1000, n_classes=len(h.classes), seed=5)
    m = make_model(h, "deterministic", {"max_epochs": 100, "dropout": 0.1}, seed=0)
    m.fit(X[:800], y[:800])
    acc = np.mean(m.predict_proba(X[800:]).argmax(1) == y[800:])
    prior = np.mean(y[800:] == np.bincount(y[:800]).argmax())
    assert acc > prior + 0.2, (acc, prior)
    m.save(tmp_path / "u")
    np.testing.assert_array_equal(load_model(tmp_path / "u").predict_proba(X), m.predict_proba(X))


@pytest.mark.slow
@pytest.mark.parametrize("structure", ["flat", "addressee-first", "dialogue-act-first"])
def test_learns_simulator_policy(structure):
    """Paper defaults, ~1400 labelled training points of the mall simulator. Measured on
    seed 11 (Bayes-optimal Hit@1 0.633, class prior 0.32): Hit@1 0.56-0.57 and expected
    Hit@1 under the true policy 0.56; margins below leave ~0.05 headroom."""
    d = sim_data()
    m, mt = d.train.behaviour_mask, d.test.behaviour_mask
    model = make_model(structure, "deterministic", seed=0).fit(d.X[m], d.train.behaviour[m])
    P = model.predict_proba(d.X_test[mt])
    y = d.test.behaviour[mt]
    hit1 = np.mean(P.argmax(1) == y)
    prior = np.mean(y == np.bincount(d.train.behaviour[m], minlength=10).argmax())
    by_point = {(t.conversation_id, t.after_turn): t for t in d.truth_test}
    rows = [by_point[(c, int(a))] for c, a in
            zip(d.test.conversation_id[mt], d.test.after_turn[mt], strict=True)]
    expected = np.mean([r.p_behaviour[j] for r, j in zip(rows, P.argmax(1), strict=True)])
    assert hit1 > prior + 0.15, (hit1, prior)
    assert expected > d.bayes["hit@1"] - 0.14, (expected, d.bayes)
    assert hit1 > d.bayes["hit@1"] - 0.14, (hit1, d.bayes)
    assert P.shape[1] == len(JOINT_CLASSES)


def test_weight_decay_rows_divides_by_the_training_rows(monkeypatch):
    from hibridge.models import deterministic

    assert deterministic.weight_decay_of({"weight_decay": 0.01}, 200) == 0.01
    assert deterministic.weight_decay_of({"weight_decay": 0.01, "weight_decay_rows": 0.0},
                                         200) == 0.01
    assert deterministic.weight_decay_of({"weight_decay": 0.01, "weight_decay_rows": 20.0},
                                         200) == pytest.approx(0.1)
    seen: list[float] = []
    real = deterministic.make_optimizer

    def spy(parameters, lr, weight_decay=0.0):
        seen.append(weight_decay)
        return real(parameters, lr, weight_decay)

    monkeypatch.setattr(deterministic, "make_optimizer", spy)
    X, y = synthetic(250)
    params = {**QUICK, "weight_decay": 0.0, "weight_decay_rows": 16.0, "stop_early": False,
              "max_epochs": 2}
    make_model("flat", "deterministic", params).fit(X, y)
    assert seen == [pytest.approx(16.0 / 200)]  # the stratified validation fifth does not train


def test_weight_decay_rows_is_validated():
    from hibridge.errors import ConfigError
    from hibridge.models.params import validate_params

    assert validate_params({"weight_decay_rows": "20"}, ["weight_decay_rows"]) == \
        {"weight_decay_rows": 20.0}
    with pytest.raises(ConfigError, match="weight_decay_rows must be >= 0"):
        validate_params({"weight_decay_rows": -1}, ["weight_decay_rows"])
    # the one replaces the other, so both set is refused, saying what to do
    with pytest.raises(ConfigError, match=r"weight_decay 0.1 and weight_decay_rows 16 are both "
                       r"set.*set weight_decay_rows=0 to use weight_decay"):
        make_model("flat", "deterministic", {**QUICK, "weight_decay_rows": 16.0})
    from hibridge.estimators import make_estimator

    est = make_estimator("flat-deterministic", weight_decay=0.05)  # the ours preset: rows 12
    with pytest.raises(ConfigError, match="weight_decay_rows=0"):
        est.resolved_params()
    assert make_estimator("flat-deterministic", weight_decay=0.05,
                          weight_decay_rows=0.0).resolved_params()["weight_decay"] == 0.05
