"""``tail_keep``: below a prediction's top N classes, the tail re-ranked towards the class
frequencies.

Hand-computed tails, the invariants that make it safe (the top N, and so Hit@1..Hit@N, never
change; rows stay distributions; no tail class climbs above the N-th), the exponent fitted by
held-out NLL, the fitted model equal to its parts, the round trip and a damaged file. Real
SPRING data.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hibridge.errors import BundleError, ConfigError
from hibridge.estimators import behaviour_frame, load_estimator, make_estimator
from hibridge.estimators.ensemble import (
    TAIL_GRID,
    EnsembleEngine,
    fit_tail,
    mix,
    smoothed_prior,
    tail,
)

FAST = {"max_epochs": 30, "aug_copies": 0}


def test_the_tail_shares_its_mass_by_hand():
    p = np.array([[0.5, 0.3, 0.15, 0.05]])
    prior = np.array([0.1, 0.1, 0.1, 0.7])
    # t = 1: the tail's 0.2 split 1 : 7 by the frequencies; the top two untouched
    np.testing.assert_allclose(tail(p, prior, 2, 1.0), [[0.5, 0.3, 0.025, 0.175]])
    # t = 0.5: in proportion to sqrt(p prior) = sqrt(0.015) : sqrt(0.035)
    w = np.sqrt([0.015, 0.035])
    np.testing.assert_allclose(tail(p, prior, 2, 0.5), [[0.5, 0.3, *(0.2 * w / w.sum())]])
    # t = 0, or nothing below the top N: the prediction as it was
    np.testing.assert_array_equal(tail(p, prior, 2, 0.0), p)
    np.testing.assert_array_equal(tail(p, prior, 4, 1.0), p)


def test_no_tail_class_climbs_above_the_kept_ones():
    p = np.array([[0.7, 0.1, 0.1, 0.1]])
    prior = np.array([0.01, 0.01, 0.01, 0.97])
    # class 3 would get 0.2 x 0.97 / 0.98 = 0.198 > 0.1: it is held just below class 1
    out = tail(p, prior, 2, 1.0)
    assert list(np.argsort(-out[0], kind="stable")) == [0, 1, 3, 2]
    assert out[0, 3] < out[0, 1]
    np.testing.assert_allclose(out.sum(), 1.0)
    np.testing.assert_allclose(out[0, 0] / out[0, 1], 7.0)  # the top two keep their ratio


def test_the_tail_keeps_its_own_order_under_the_cap():
    # the tail's 0.15 shared 0.02 : 0.46 : 0.5 gives classes 3 and 4 0.070 and 0.077, both above
    # the kept class 1's 0.05: both are held below it, and the more frequent class 4 stays
    # ahead of class 3 (a common cap would tie them and the class index would put 3 first)
    p = np.array([[0.8, 0.05, 0.05, 0.05, 0.05]])
    prior = np.array([0.01, 0.01, 0.02, 0.46, 0.5])
    out = tail(p, prior, 2, 1.0)
    assert list(np.argsort(-out[0], kind="stable")) == [0, 1, 4, 3, 2]
    assert out[0, 1] > out[0, 4] > out[0, 3] > out[0, 2]
    np.testing.assert_allclose(out[0, 3:] / out[0, 1], 1.0, atol=1e-8)  # a hair below
    np.testing.assert_allclose(out[0, 2] / out[0, 1], 0.15 * 0.02 / 0.98 / 0.05, rtol=1e-6)
    np.testing.assert_allclose(out.sum(), 1.0)


def test_the_top_n_never_change_on_random_rows():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.full(10, 0.3), size=500)
    prior = smoothed_prior(np.bincount(rng.integers(0, 10, 300), minlength=10))
    for keep in (1, 3, 5):
        for t in TAIL_GRID:
            out = tail(p, prior, keep, t)
            np.testing.assert_allclose(out.sum(1), 1.0)
            assert (out > 0).all() or t == 0
            top_in = np.argsort(-p, axis=1, kind="stable")[:, :keep]
            top_out = np.argsort(-out, axis=1, kind="stable")[:, :keep]
            np.testing.assert_array_equal(top_in, top_out)
            # their probabilities keep their ratios (only the renormalisation can scale them)
            kept_in = np.take_along_axis(p, top_in, 1)
            kept_out = np.take_along_axis(out, top_out, 1)
            np.testing.assert_allclose(kept_out / kept_out[:, :1], kept_in / kept_in[:, :1])


def test_smoothed_prior_gives_unseen_classes_half_a_count():
    np.testing.assert_allclose(smoothed_prior(np.array([2, 1, 0])),
                               [2.5 / 4.5, 1.5 / 4.5, 0.5 / 4.5])


def test_fit_tail_follows_the_held_out_labels():
    # the tail's labels always the frequent class 3, which the net ranks last: t = 1 wins
    p = np.tile([0.5, 0.3, 0.15, 0.05], (8, 1))
    prior = np.array([0.1, 0.1, 0.1, 0.7])
    y = np.array([0, 1, 0, 3, 3, 0, 1, 3])
    assert fit_tail(p, y, prior, 2) == 1.0
    # ... the rare class 2, which the net ranks third: the tail stays off
    assert fit_tail(p, np.array([0, 1, 0, 2, 2, 0, 1, 2]), prior, 2) == 0.0


@pytest.fixture(scope="module")
def spring_frames(spring_dataset):
    return behaviour_frame(spring_dataset)


@pytest.fixture(scope="module")
def fitted(spring_frames):
    X, y, _ = spring_frames
    on = make_estimator("flat-deterministic", seed=2, n_members=3, tail_keep=3,
                        **FAST).fit(X, y)
    off = make_estimator("flat-deterministic", seed=2, n_members=3, tail_keep=0,
                         **FAST).fit(X, y)
    return on, off


def test_the_model_is_its_parts_and_its_top_three_are_the_untailed_models(
        spring_frames, fitted):
    X, _, _ = spring_frames
    on, off = fitted
    eng = on.engine_
    assert eng.tail_keep == 3 and eng.tail_power in TAIL_GRID[1:]  # SPRING's tail is noise
    Xs = on.standardizer_.transform(X.to_numpy(dtype=np.float64))
    nets = mix(np.mean([m.predict(Xs).proba for m in eng.members], axis=0), eng.prior,
               eng.mix)
    want = tail(nets / nets.sum(1, keepdims=True), eng.tail_prior, 3, eng.tail_power)
    got = on.predict_proba(X)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the same members as the model without the key: the top 3 of every row are its top 3
    ref = off.predict_proba(X)
    np.testing.assert_array_equal(np.argsort(-got, 1, kind="stable")[:, :3],
                                  np.argsort(-ref, 1, kind="stable")[:, :3])
    assert not np.allclose(got, ref)  # and the tail did change


def test_the_round_trip_and_a_damaged_tail(fitted, spring_frames, tmp_path):
    X, _, _ = spring_frames
    on, off = fitted
    on.save(tmp_path / "m")
    path = tmp_path / "m" / "engine" / "ensemble.json"
    doc = json.loads(path.read_text())
    assert doc["format"] == "hibridge-ensemble/3"  # an older reader refuses, never ignores
    assert doc["tail_keep"] == 3 and len(doc["tail_prior"]) == len(on.classes_)
    np.testing.assert_array_equal(load_estimator(tmp_path / "m").predict_proba(X),
                                  on.predict_proba(X))
    off.save(tmp_path / "o")  # without the tail: the older layout, unchanged
    assert json.loads((tmp_path / "o" / "engine" / "ensemble.json").read_text())[
        "format"] == "hibridge-ensemble/1"
    doc["tail_power"] = 2.0  # (the saved model's checksums refuse any edit; the engine's
    path.write_text(json.dumps(doc))  # own reader checks the values too)
    with pytest.raises(BundleError, match="ensemble.json is damaged: tail keep 3, power 2.0"):
        EnsembleEngine.load(path.parent, lambda d: None)


def test_ours_keeps_the_top_three_and_the_paper_preset_none():
    assert make_estimator("flat-bayesian").resolved_params()["tail_keep"] == 3
    assert make_estimator("flat-bayesian", preset="paper").resolved_params()["tail_keep"] == 0


def test_bad_values_are_refused():
    with pytest.raises(ConfigError, match="tail_keep must be >= 0"):
        make_estimator("flat-deterministic", tail_keep=-1).resolved_params()
    with pytest.raises(ConfigError, match="tail_keep"):
        make_estimator("gate", tail_keep=3).resolved_params()


def test_a_hierarchys_heads_follow_the_final_joint(spring_frames):
    """The heads are the final joint's conditionals, as the explanations and the runtime read
    them; the joint's top choice is the untailed model's."""
    from hibridge.evaluation.metrics import joint_head_proba

    X, y, _ = spring_frames
    on = make_estimator("addressee-first-deterministic", seed=4, n_members=2, tail_keep=3,
                        **FAST).fit(X, y)
    off = make_estimator("addressee-first-deterministic", seed=4, n_members=2, tail_keep=0,
                         **FAST).fit(X, y)
    assert on.engine_.tail_power > 0
    Xs = on.standardizer_.transform(X.to_numpy(dtype=np.float64))
    a, b = on.engine_.predict(Xs), off.engine_.predict(Xs)
    want = joint_head_proba(a.proba, on.engine_.members[0].hierarchy)
    assert set(a.head_proba) == set(want)
    for head in want:
        np.testing.assert_allclose(a.head_proba[head], want[head], atol=1e-12)
    np.testing.assert_array_equal(a.proba.argmax(1), b.proba.argmax(1))
    assert not np.allclose(a.proba, b.proba)


def test_an_ensembles_head_mi_weights_members_by_how_likely_they_reach_the_head():
    # two deterministic members over SPEAK -> (A: a1, a2 | b): member 1 reaches A with 0.9 and
    # picks a1 with 0.8, member 2 reaches A with 0.1 and picks a1 with 0.2. The mean joint's
    # p(a1 | A) is 0.74, and the head's MI is that of the members weighted 0.9 : 0.1,
    # H(0.74) - (0.9 H(0.8) + 0.1 H(0.2)); an unweighted mean would give H(0.5) - H(0.8)
    from hibridge.models.base import Prediction, entropy
    from hibridge.taxonomy import Hierarchy

    h = Hierarchy("two-level", {"SPEAK": {"A": {"a1": "a1", "a2": "a2"}, "b": "b"}},
                  ("a1", "a2", "b"))

    class Member:
        hierarchy = h

        def __init__(self, reach: float, a1: float):
            self.heads = {"SPEAK": np.array([[reach, 1 - reach]]),
                          "A": np.array([[a1, 1 - a1]])}
            self.proba = np.array([[reach * a1, reach * (1 - a1), 1 - reach]])

        def predict(self, X: np.ndarray) -> Prediction:
            zero = np.zeros(1)
            return Prediction(self.proba, entropy(self.proba), zero, self.heads,
                              {k: entropy(v) for k, v in self.heads.items()},
                              {k: zero for k in self.heads})

    out = EnsembleEngine([Member(0.9, 0.8), Member(0.1, 0.2)]).predict(np.zeros((1, 1)))
    np.testing.assert_allclose(out.proba, [[0.37, 0.13, 0.5]])
    np.testing.assert_allclose(out.head_proba["A"], [[0.74, 0.26]])
    two = entropy(np.array([0.8, 0.2]))
    np.testing.assert_allclose(out.head_mutual_information["A"],
                               entropy(np.array([0.74, 0.26])) - two)
    np.testing.assert_allclose(out.head_mutual_information["SPEAK"],
                               np.log(2) - entropy(np.array([0.9, 0.1])))


def test_an_ensembles_mi_never_exceeds_its_entropy_after_the_prior_mixture():
    # two members certain of opposite classes disagree by log 2 nats; mixed 0.3 with a prior
    # of [0.9, 0.1] the predictive is [0.62, 0.38], whose entropy (0.664) is all that is left
    from hibridge.models.base import Prediction, entropy
    from hibridge.taxonomy import Hierarchy

    flat = Hierarchy("flat", {"ROOT": {"x": "x", "y": "y"}}, ("x", "y"))

    class Member:
        hierarchy = flat

        def __init__(self, p: list[float]):
            self.p = np.array([p])

        def predict(self, X: np.ndarray) -> Prediction:
            zero = np.zeros(1)
            return Prediction(self.p, entropy(self.p), zero, {"ROOT": self.p},
                              {"ROOT": entropy(self.p)}, {"ROOT": zero})

    out = EnsembleEngine([Member([1.0, 0.0]), Member([0.0, 1.0])], prior=np.array([0.9, 0.1]),
                         mix=0.3).predict(np.zeros((1, 1)))
    np.testing.assert_allclose(out.proba, [[0.62, 0.38]])
    h = entropy(np.array([0.62, 0.38]))
    assert float(h) == pytest.approx(0.6641, abs=1e-4) and float(h) < np.log(2)
    np.testing.assert_allclose(out.mutual_information, h)
    np.testing.assert_allclose(out.head_mutual_information["ROOT"], h)
