"""Majority, prior, logistic regression, boosting and MLP-ensemble baselines: exact numbers on
hand data, probabilities over all 10 classes when training lacks some, persistence, the
factory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hibridge.baselines import (
    BASELINES,
    BoostingBaseline,
    LogRegBaseline,
    MajorityBaseline,
    MLPEnsembleBaseline,
    PriorBaseline,
    SparseLogRegBaseline,
    load_baseline,
    make_baseline,
)
from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.features import N_FEATURES
from hibridge.models.base import BehaviourModel
from hibridge.taxonomy import JOINT_CLASSES, SPEAK


def _hand():
    X = np.zeros((6, N_FEATURES), dtype=np.float32)
    y = np.array([3, 1, 3, 1, 7, 0])
    return X, y


def test_majority_exact_and_ties_by_class_order():
    X, y = _hand()
    m = MajorityBaseline().fit(X, y)  # 1 and 3 tie with 2 each -> class 1
    p = m.predict_proba(X[:2])
    expected = np.zeros((2, 10))
    expected[:, 1] = 1.0
    np.testing.assert_array_equal(p, expected)
    assert m.top_k(X[:1], k=2)[0][0] == (JOINT_CLASSES[1], 1.0)


def test_prior_exact_frequencies_for_every_row():
    X, y = _hand()
    m = PriorBaseline().fit(X, y)
    p = m.predict_proba(np.ones((3, N_FEATURES)))
    expected = np.zeros(10)
    expected[[0, 1, 3, 7]] = [1 / 6, 2 / 6, 2 / 6, 1 / 6]
    np.testing.assert_allclose(p, np.tile(expected, (3, 1)), atol=1e-15)
    pred = m.predict(X[:1])
    h = -(expected[expected > 0] * np.log(expected[expected > 0])).sum()
    assert pred.entropy[0] == pytest.approx(h)
    assert pred.mutual_information[0] == 0.0
    assert set(m.head_proba(X[:1])) == {SPEAK}


def _learnable(n=300, seed=0, classes=(0, 2, 5)):
    rng = np.random.default_rng(seed)
    X = np.zeros((n, N_FEATURES), dtype=np.float32)
    X[:, :8] = rng.normal(size=(n, 8))  # a few informative/noise columns keep fits fast
    y = np.array(classes)[np.digitize(X[:, 0], [-0.5, 0.5])]
    flip = rng.random(n) < 0.05  # not separable: keeps lbfgs from running to max_iter
    y[flip] = np.array(classes)[rng.integers(0, len(classes), flip.sum())]
    return X, y


@pytest.mark.parametrize("cls", [LogRegBaseline, BoostingBaseline, MLPEnsembleBaseline])
def test_learners_score_all_ten_classes_when_training_lacks_some(cls):
    X, y = _learnable()
    m = cls(seed=0).fit(X, y)
    p = m.predict_proba(X)
    assert p.shape == (300, 10)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    missing = [c for c in range(10) if c not in (0, 2, 5)]
    assert np.all(p[:, missing] == 0.0)
    assert (p.argmax(axis=1) == y).mean() > 0.85  # the rule on column 0 is learnt


@pytest.mark.parametrize("cls", [LogRegBaseline, BoostingBaseline, MLPEnsembleBaseline])
def test_learners_binary_and_single_class(cls):
    X, y = _learnable(classes=(4, 4, 9))
    p = cls().fit(X, y).predict_proba(X)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    assert np.all(p[:, [c for c in range(10) if c not in (4, 9)]] == 0)
    assert (p.argmax(axis=1) == y).mean() > 0.85
    p1 = cls().fit(X, np.full(len(X), 6)).predict_proba(X[:3])
    np.testing.assert_array_equal(p1, np.eye(10)[[6, 6, 6]])


def test_logreg_equals_sklearn():
    from sklearn.linear_model import LogisticRegression

    X, y = _learnable()
    X = X.astype(np.float64)  # the baseline fits in float64
    ref = LogisticRegression(C=0.5, max_iter=2000, random_state=0).fit(X, y)
    p = LogRegBaseline(params={"C": 0.5}).fit(X, y).predict_proba(X)
    np.testing.assert_allclose(p[:, ref.classes_], ref.predict_proba(X), atol=1e-10)


def test_mlp_ensemble_is_the_average_of_sklearn_mlps_with_their_seeds():
    """The issue's "plain MLP ensemble": five MLPClassifier((50,)) fits with scikit-learn's
    defaults and different seeds, averaged; the NumPy forward pass equals predict_proba."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier

    X, y = _learnable(n=200)
    X = X.astype(np.float64)
    m = MLPEnsembleBaseline(seed=2, params={"max_iter": 50}).fit(X, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        refs = [MLPClassifier((50,), max_iter=50, random_state=2000 + k).fit(X, y)
                for k in range(5)]
    ref = np.mean([r.predict_proba(X) for r in refs], axis=0)
    p = m.predict_proba(X)
    np.testing.assert_allclose(p[:, refs[0].classes_], ref, atol=1e-12)
    # the members differ (different seeds), so the average is not any one of them
    assert min(np.abs(r.predict_proba(X) - ref).max() for r in refs) > 1e-3
    with pytest.raises(ConfigError, match="members and hidden must be >= 1"):
        MLPEnsembleBaseline(params={"members": 0}).fit(X, y)


def test_sparse_logreg_equals_sklearn_l1_and_is_sparse():
    from sklearn.linear_model import LogisticRegression

    X, y = _learnable()
    X = X.astype(np.float64)
    ref = LogisticRegression(l1_ratio=1.0, solver="saga", C=0.3, max_iter=3000,
                             random_state=4).fit(X, y)
    m = SparseLogRegBaseline(seed=4).fit(X, y)
    np.testing.assert_allclose(m.predict_proba(X)[:, ref.classes_], ref.predict_proba(X),
                               atol=1e-10)
    # the L1 penalty zeroes the 150 all-zero columns and most of the 8 noise-only ones
    assert (np.abs(m.coef_).sum(axis=0) > 0).sum() <= 8
    assert np.abs(m.coef_[:, 0]).sum() > 0          # the informative column is kept


def test_sparse_logreg_takes_any_width_but_predicts_only_its_own():
    X, y = _learnable(n=120)
    wide = np.hstack([X, X[:, :5]]).astype(np.float64)  # 163 columns, as the estimator gives
    m = SparseLogRegBaseline().fit(wide, y)
    assert m.predict_proba(wide).shape == (120, 10)
    with pytest.raises(DataError, match=r"must have shape \(n, 163\); got \(120, 158\)"):
        m.predict_proba(X)
    with pytest.raises(DataError, match=r"must have shape \(n, 158\)"):
        LogRegBaseline().fit(wide, y)


def test_boosting_tree_traversal_equals_sklearn():
    """The saved node tables reproduce scikit-learn's predict_proba (no pickle needed)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    from hibridge.baselines._base import VAL_FRACTION
    from hibridge.models.training import stratified_split

    X, y = _learnable(n=400, seed=1)
    X = X.astype(np.float64)
    tr, va = stratified_split(y, VAL_FRACTION, 0)
    d = BoostingBaseline.defaults
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        ref = HistGradientBoostingClassifier(
            learning_rate=d["learning_rate"], max_iter=d["max_iter"],
            max_leaf_nodes=d["max_leaf_nodes"], l2_regularization=d["l2_regularization"],
            n_iter_no_change=d["n_iter_no_change"], early_stopping=True, random_state=0,
        ).fit(X[tr], y[tr], X_val=X[va], y_val=y[va])
    p = BoostingBaseline(seed=0).fit(X, y).predict_proba(X)
    np.testing.assert_allclose(p[:, ref.classes_], ref.predict_proba(X), atol=1e-12)


@pytest.mark.parametrize("name", ["majority", "prior", "logreg", "sparse-logreg", "boosting",
                                  "mlp-ensemble"])
def test_save_load_round_trip_without_pickle(tmp_path, name):
    X, y = _learnable(n=200)
    m = make_baseline(name, seed=2).fit(X, y)
    m.save(tmp_path / name)
    files = sorted(p.name for p in (tmp_path / name).iterdir())
    assert files == ["config.json", "tensors.safetensors"]
    again = load_baseline(tmp_path / name)
    assert type(again) is type(m)
    np.testing.assert_array_equal(again.predict_proba(X), m.predict_proba(X))


def test_load_errors(tmp_path):
    with pytest.raises(BundleError, match="not a saved baseline"):
        load_baseline(tmp_path)
    X, y = _learnable(n=100)
    PriorBaseline().fit(X, y).save(tmp_path / "p")
    with pytest.raises(BundleError, match="holds baseline 'prior', not 'logreg'"):
        LogRegBaseline.load(tmp_path / "p")
    cfg = tmp_path / "p" / "config.json"
    c = json.loads(cfg.read_text())
    c["format_version"] = 99
    cfg.write_text(json.dumps(c))
    with pytest.raises(BundleError, match="format version 99 is not supported"):
        load_baseline(tmp_path / "p")
    (tmp_path / "p" / "tensors.safetensors").write_bytes(b"garbage")
    c["format_version"] = 1
    cfg.write_text(json.dumps(c))
    with pytest.raises(BundleError, match="corrupt tensors file"):
        load_baseline(tmp_path / "p")


def test_factory_and_params():
    assert BASELINES == ("majority", "prior", "logreg", "sparse-logreg", "boosting",
                         "mlp-ensemble", "gillet")
    for name in BASELINES:
        m = make_baseline(name)
        assert isinstance(m, BehaviourModel)
        assert m.classes == JOINT_CLASSES and m.hierarchy.name == "flat"
    assert make_baseline("logreg", params={"C": 0.1}).params["C"] == 0.1
    with pytest.raises(ConfigError, match="unknown baseline 'nope'; choose one of majority"):
        make_baseline("nope")
    with pytest.raises(ConfigError, match="unknown parameter 'depth' for baseline 'boosting'"):
        make_baseline("boosting", params={"depth": 3})


def test_registered_estimator_reaches_evaluate_and_the_api():
    from hibridge.estimators import REGISTRY, PriorClassifier, make_estimator, register_estimator
    from hibridge.evaluation.protocol import ProtocolSettings

    register_estimator("prior2", PriorClassifier)
    try:
        assert isinstance(make_estimator("prior2", seed=4), PriorClassifier)
        assert ProtocolSettings(baselines=("prior2",)).baselines == ("prior2",)
    finally:
        REGISTRY.pop("prior2")


def test_bad_input_is_a_clear_error():
    m = PriorBaseline()
    with pytest.raises(ConfigError, match="not fitted"):
        m.predict_proba(np.zeros((1, N_FEATURES)))
    with pytest.raises(DataError, match=r"X must have shape \(n, 158\)"):
        m.fit(np.zeros((2, 5)), np.array([0, 1]))
    with pytest.raises(DataError, match="class indices 0..9"):
        m.fit(np.zeros((2, N_FEATURES)), np.array([0, -1]))
    with pytest.raises(DataError, match="zero labelled decision points"):
        m.fit(np.zeros((0, N_FEATURES)), np.zeros(0, dtype=int))


def test_sparse_logreg_estimator_sees_the_ours_nets_inputs():
    """The ablation baseline's standardiser is the `ours` behaviour nets' own (recency prior,
    participation summaries, last-turn flags, log seconds): only the model differs."""
    from hibridge.estimators import behaviour_frame, make_estimator
    from hibridge.features import Standardizer
    from hibridge.models.params import preset_params
    from hibridge.simulation import simulate

    X, y, _ = behaviour_frame(simulate("mall", 6, seed=3)[0])
    est = make_estimator("sparse-logreg", seed=1).fit(X, y)
    net = make_estimator("flat-deterministic").resolved_params()
    ours = preset_params("ours", "behaviour", "flat", "deterministic")
    assert {k: ours[k] for k in ("recency", "participation", "log_seconds", "last_turn")} == \
        {k: net[k] for k in ("recency", "participation", "log_seconds", "last_turn")}
    std = est.standardizer_
    assert (std.recency, std.participation, std.log_seconds, std.last_turn) == \
        (ours["recency"], True, True, True)
    ref = Standardizer(ours["recency"], participation=True, log_seconds=True, last_turn=True)
    raw = est._check_input(X).X
    Xs = ref.fit(raw).transform(raw)
    np.testing.assert_allclose(est.engine_.predict_proba(Xs), est.predict_proba(X), atol=1e-12)
    assert est.engine_.coef_.shape[1] == ref.n_outputs > N_FEATURES
