"""Hyperparameters and refits of the estimators: invalid keys and values are typed errors
(ConfigError) raised before anything is trained, and a refit never mixes state with the fit
before it."""

from __future__ import annotations

import numpy as np
import pytest

from hibridge.errors import ConfigError
from hibridge.estimators import NotFittedError, behaviour_frame, make_estimator
from hibridge.features import FEATURE_NAMES

TINY = {"max_epochs": 1, "aug_copies": 0, "n_members": 1}


@pytest.fixture(scope="module")
def frame(spring_dataset):
    return behaviour_frame(spring_dataset)


def test_a_failed_refit_leaves_an_unfitted_estimator_not_a_mixed_one(frame, monkeypatch):
    from hibridge.models.deterministic import DeterministicModel

    X, y, _ = frame
    est = make_estimator("flat-deterministic", **TINY).fit(X, y)
    assert est.standardizer_.recency == 0.35

    def interrupted(self, *args, **kwargs):
        raise RuntimeError("interrupted mid-training")

    # the refit fails after its new standardiser (recency 0.5) was made: the old engine used
    # to stay behind it, silently mispredicting
    monkeypatch.setattr(DeterministicModel, "fit", interrupted)
    with pytest.raises(RuntimeError, match="interrupted"):
        est.set_params(recency=0.5).fit(X, y)
    assert not hasattr(est, "engine_") and not hasattr(est, "params_")
    with pytest.raises(NotFittedError):
        est.predict(X[:2])


@pytest.mark.parametrize(("name", "params", "message"), [
    ("logreg", {"seed": 1.5}, "seed must be an integer, got 1.5"),
    ("logreg", {"seed": True}, "seed must be an integer, got True"),
    ("prior", {"n_threads": 0}, r"n_threads must be an integer >= 1 or None .*got 0"),
    ("flat-deterministic", {"bayesian": "no"}, "bayesian must be True or False, got 'no'"),
    # an ensemble's member splits took a misspelt unit for turn-level validation
    ("flat-deterministic", {"val_unit": "xx", "n_members": 2},
     "flat-deterministic: val_unit must be one of conversation, turn, got 'xx'"),
    ("logreg", {"val_unit": "by-conversation"}, "val_unit must be one of conversation, turn"),
])
def test_common_hyperparameters_are_checked_before_fitting(frame, name, params, message):
    X, y, _ = frame
    est = make_estimator(name).set_params(**params)
    with pytest.raises(ConfigError, match=message):
        est.fit(X, y)
    assert not hasattr(est, "engine_")


def test_check_params_refuses_a_misspelt_validation_unit():
    for name in ("flat-deterministic", "gate", "logreg", "llm"):
        with pytest.raises(ConfigError, match="val_unit must be one of conversation, turn, "
                                              "got 'by-conversation'"):
            make_estimator(name, val_unit="by-conversation").check_params()


def test_an_ensemble_validates_by_the_unit_it_is_given(frame):
    X, y, _ = frame
    for unit in ("turn", "conversation"):
        est = make_estimator("flat-deterministic", max_epochs=1, aug_copies=0, n_members=2,
                             val_unit=unit).fit(X, y)
        assert est.validation_["unit"] == unit


def test_numpy_integers_and_no_thread_bound_are_accepted(frame):
    X, y, _ = frame
    est = make_estimator("prior", seed=np.int64(3), n_threads=None).fit(X, y)
    np.testing.assert_allclose(est.predict_proba(X[:1]).sum(), 1.0)


def test_feature_names_in_after_fit_and_load(frame, tmp_path):
    from hibridge.estimators import load_estimator

    X, y, _ = frame
    est = make_estimator("prior").fit(X, y)
    assert list(est.feature_names_in_) == list(FEATURE_NAMES) and est.n_features_in_ == 158
    est.save(tmp_path / "m")
    assert list(load_estimator(tmp_path / "m").feature_names_in_) == list(FEATURE_NAMES)


def test_set_params_with_an_unknown_name_is_a_typed_error():
    from hibridge.estimators.base import ParameterError

    est = make_estimator("flat-bayesian")
    with pytest.raises(ParameterError, match=r"BehaviourNet.set_params\(\) got unexpected "
                                             r"hyperparameter\(s\) hiden_units; allowed: .*"
                                             r"hidden_units") as info:
        est.set_params(hiden_units=3)
    # still what scikit-learn raises (ValueError) and what the CLI renders (ConfigError)
    assert isinstance(info.value, ValueError) and isinstance(info.value, ConfigError)
    assert est.set_params(hidden_units=3).hidden_units == 3


@pytest.mark.parametrize(("name", "params", "message"), [
    ("logreg", {"C": "big"}, "logreg: C must be a non-negative float like its default 1.0, "
                             "got 'big'"),
    ("mlp-ensemble", {"hidden": 2.5}, "hidden must be a non-negative int"),
    ("boosting", {"max_iter": -1}, "max_iter must be a non-negative int"),
    # the shared settings are the common check's: its messages, and None is "no bound"
    ("logreg", {"n_threads": 0}, "logreg: n_threads must be an integer >= 1 or None"),
    # 400 digits: neither a float nor an int any engine takes (was an OverflowError)
    ("logreg", {"C": 10 ** 400}, "logreg: C must be a non-negative float like its default"),
    ("boosting", {"max_iter": 10 ** 400}, "max_iter must be a non-negative int"),
    # ranges only scikit-learn knows: its InvalidParameterError, as a ConfigError
    ("logreg", {"C": 0.0}, r"logreg: invalid hyperparameter: The 'C' parameter"),
])
def test_baseline_hyperparameters_are_config_errors(frame, name, params, message):
    X, y, _ = frame
    with pytest.raises(ConfigError, match=message):
        make_estimator(name, **params).fit(X, y)


def test_n_threads_none_is_no_bound_for_the_baselines_too(frame):
    """``n_threads=None`` (no cap, as every estimator documents it) fits a baseline whose
    engine's default is 1 thread; the engine's value loop had read it as an int."""
    X, y, _ = frame
    est = make_estimator("logreg", n_threads=None).fit(X, y)
    assert est.engine_.params["n_threads"] is None


def test_integers_are_accepted_for_float_hyperparameters(frame):
    """C=2 is C=2.0: the same engine value and the same fit, and not the default C=1.0's."""
    X, y, _ = frame
    assert make_estimator("logreg", C=1).fit(X, y).score(X, y) > 0
    as_int = make_estimator("logreg", C=2).fit(X, y)
    engine_c = as_int.engine_.params["C"]
    assert engine_c == 2.0 and type(engine_c) is float
    p = as_int.predict_proba(X)
    np.testing.assert_array_equal(p, make_estimator("logreg", C=2.0).fit(X, y).predict_proba(X))
    assert not np.array_equal(p, make_estimator("logreg").fit(X, y).predict_proba(X))


def test_baseline_hyperparameters_are_read_as_params_files_are(frame):
    X, y, _ = frame
    a = make_estimator("logreg", C="0.5", max_iter=300.0).fit(X, y)   # YAML 1.1 and JSON
    b = make_estimator("logreg", C=0.5, max_iter=300).fit(X, y)
    np.testing.assert_array_equal(a.predict_proba(X), b.predict_proba(X))
    assert a.C == "0.5"  # the constructor argument itself is kept unchanged


def test_a_gate_threshold_set_after_fitting_is_checked(spring_dataset):
    from hibridge.estimators import gate_frame

    X, y, _ = gate_frame(spring_dataset)
    gate = make_estimator("gate", **TINY).fit(X, y)
    p = gate.p_speak(X[:20])
    assert list(gate.set_params(threshold=0.0).predict(X[:20])) == ["SPEAK"] * 20
    assert list(gate.set_params(threshold=1.01).predict(X[:20])) == ["SILENT"] * 20
    for bad in ("x", None, float("nan"), float("inf"), True):
        with pytest.raises(ConfigError, match=r"threshold must be a finite number") as info:
            gate.set_params(threshold=bad).predict(X[:2])
        assert isinstance(info.value, ValueError)  # a bad hyperparameter value
    gate.set_params(threshold=0.5)
    np.testing.assert_array_equal(gate.predict(X[:20]),
                                  np.where(p >= 0.5, "SPEAK", "SILENT"))


def test_make_estimator_with_an_unknown_hyperparameter_is_a_parameter_error(monkeypatch):
    """As set_params raises (README "Extending"); it was a plain ConfigError, which is not
    the ValueError scikit-learn's callers catch."""
    import hibridge
    import hibridge.estimators as E
    from hibridge.estimators.base import ParameterError

    with pytest.raises(ParameterError, match=r"^flat-deterministic: BehaviourNet\(\) got "
                                             r"unexpected hyperparameter\(s\) bogus; allowed: "
                                             r"structure"):
        hibridge.make_estimator("flat-deterministic", bogus=1)
    with pytest.raises(ValueError, match="got unexpected hyperparameter"):
        hibridge.make_estimator("logreg", bogus=1)

    def mine(seed: int = 0):  # a registered factory's own TypeError names the model
        return E.PriorClassifier(seed=seed)

    monkeypatch.setattr(E, "REGISTRY", dict(E.REGISTRY))
    E.register_estimator("mine", mine)
    with pytest.raises(ParameterError, match=r"^mine: .*unexpected keyword argument 'bogus'"):
        hibridge.make_estimator("mine", bogus=1)


@pytest.mark.parametrize(("name", "params", "message"), [
    ("flat-deterministic", {"max_epochs": -3},
     r"^hyperparameters of flat-deterministic: max_epochs must be >= 1, got -3$"),
    ("flat-deterministic", {"lr": float("nan")},
     r"^hyperparameters of flat-deterministic: lr must be a finite number, got nan$"),
    ("flat-bayesian", {"hidden_units": "wide"}, r"hidden_units must be int, got 'wide'"),
    ("flat-deterministic", {"preset": "mine"}, r"^unknown preset 'mine'; choose one of"),
    ("flat-deterministic", {"weight_decay": 0.1, "weight_decay_rows": 2.0},
     r"weight_decay 0.1 and weight_decay_rows 2 are both set"),
    ("logreg", {"seed": "x"}, r"^logreg: seed must be an integer, got 'x'$"),
    ("logreg", {"C": "big"}, r"^logreg: C must be a non-negative float like its default"),
    ("logreg", {"C": 0.0}, r"^logreg: invalid hyperparameter: The 'C' parameter"),
    ("gillet", {"act_dropout": 2.0}, r"gillet parameter 'act_dropout' must be a number in"),
])
def test_a_bad_hyperparameter_value_is_a_value_error(frame, name, params, message):
    """scikit-learn's convention: a bad parameter value at fit is a ValueError. Ours is a
    HyperparameterError, a ConfigError too (the CLI renders it), with the same message."""
    from hibridge.errors import HyperparameterError

    X, y, _ = frame
    with pytest.raises(ValueError, match=message) as info:
        make_estimator(name, **params).fit(X, y)
    assert isinstance(info.value, HyperparameterError) and isinstance(info.value, ConfigError)


def test_other_settings_stay_plain_config_errors(tmp_path):
    from hibridge.models.params import load_params

    with pytest.raises(ConfigError, match="params file not found") as info:
        load_params(tmp_path / "none.yaml")
    assert not isinstance(info.value, ValueError)
    (tmp_path / "p.yaml").write_text("dropout: 1.5\n")  # a value in a file: a hyperparameter
    with pytest.raises(ValueError, match=r"\[behaviour\]: dropout must be in \[0, 1\)"):
        load_params(tmp_path / "p.yaml")
