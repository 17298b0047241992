"""Saving and loading estimators: in-place re-saves, damaged or forged configs refused with a
BundleError naming the file, and nothing half-written on failure."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hibridge.errors import BundleError
from hibridge.estimators import behaviour_frame, load_estimator, make_estimator
from hibridge.estimators.base import ESTIMATOR_FILE
from hibridge.models.persistence import KNOWN_MARKERS, sha256_json


@pytest.fixture(scope="module")
def frame(spring_dataset):
    return behaviour_frame(spring_dataset)


def test_an_estimator_can_be_saved_again_in_its_own_directory(frame, tmp_path):
    X, y, _ = frame
    assert ESTIMATOR_FILE in KNOWN_MARKERS
    first = make_estimator("logreg", C=1.0).fit(X, y)
    first.save(tmp_path / "m")
    second = make_estimator("logreg", C=0.01).fit(X, y)
    second.save(tmp_path / "m")  # was: "refusing to overwrite ... not a hibridge model"
    back = load_estimator(tmp_path / "m")
    assert back.C == 0.01
    np.testing.assert_array_equal(back.predict_proba(X), second.predict_proba(X))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # no temporary left behind


def _forged(saved, tmp_path, change):
    """A copy of the saved estimator whose config is changed AND re-checksummed (a forged or
    foreign file, not a corrupted one)."""
    d = tmp_path / "forged"
    shutil.copytree(saved, d)
    doc = json.loads((d / ESTIMATOR_FILE).read_text())
    change(doc["config"])
    doc["config_sha256"] = sha256_json(doc["config"])
    (d / ESTIMATOR_FILE).write_text(json.dumps(doc))
    return d


@pytest.mark.parametrize("change", [
    lambda c: c.update(params=None),            # was: AttributeError
    lambda c: c.update(params=[1, 2]),          # was: AttributeError
    lambda c: c.update(validation=[1, 2]),      # was: TypeError
    lambda c: c.update(standardizer={"x": 1}),  # was: a BundleError naming no file
    lambda c: c.update(classes=c["classes"][::-1]),  # was: loaded, columns silently swapped
    lambda c: c.update(classes=["a", "b"]),
], ids=["params-none", "params-list", "validation-list", "standardizer", "classes-reordered",
        "classes-foreign"])
def test_a_forged_config_is_a_bundle_error_naming_the_file(frame, tmp_path, change):
    X, y, _ = frame
    make_estimator("prior").fit(X, y).save(tmp_path / "m")
    d = _forged(tmp_path / "m", tmp_path, change)
    with pytest.raises(BundleError, match=f"{d / ESTIMATOR_FILE}: ") as info:
        load_estimator(d)
    assert "retrain it" in str(info.value)


class _PriorEngine:
    """Stands for an extension's own engine class (neither a hibridge model nor baseline)."""


def test_an_extension_wrapping_a_baseline_engine_saves_and_loads(frame, tmp_path, monkeypatch):
    """README "Extending": subclass HibridgeEstimator around an engine and register it. Its
    engine (a baseline) used to be saved as a "model", which load_estimator then refused."""
    import hibridge.estimators as E
    from hibridge.baselines.classic import PriorBaseline
    from hibridge.errors import ConfigError
    from hibridge.estimators import HibridgeEstimator, register_estimator
    from hibridge.taxonomy import JOINT_CLASSES

    class Mine(HibridgeEstimator):
        classes = JOINT_CLASSES

        def __init__(self, seed: int = 0):
            self.seed = seed

        def _make_engine(self, seed: int):
            return PriorBaseline(seed=seed)

    monkeypatch.setattr(E, "REGISTRY", dict(E.REGISTRY))
    monkeypatch.setattr(E, "_CLASSES", dict(E._CLASSES))
    register_estimator("mine", Mine)
    X, y, _ = frame
    est = make_estimator("mine").fit(X, y)
    est.save(tmp_path / "m")
    back = load_estimator(tmp_path / "m")
    assert type(back) is Mine
    np.testing.assert_array_equal(back.predict_proba(X), est.predict_proba(X))
    # an engine load_estimator could not read back is refused before anything is written
    est.engine_ = _PriorEngine()
    with pytest.raises(ConfigError, match="cannot save an engine of type _PriorEngine"):
        est.save(tmp_path / "other")
    assert not (tmp_path / "other").exists()


def test_a_listed_file_outside_the_directory_is_refused_before_it_is_read(frame, tmp_path):
    from hibridge.models.persistence import sha256_file

    X, y, _ = frame
    make_estimator("prior").fit(X, y).save(tmp_path / "m")
    outside = tmp_path / "secret.txt"
    outside.write_text("not the model's")
    digest = sha256_file(outside)
    d = _forged(tmp_path / "m", tmp_path,
                lambda c: c["engine_files"].update({"../../secret.txt": digest}))
    with pytest.raises(BundleError, match="lists a file outside itself"):
        load_estimator(d)


def test_numpy_hyperparameters_from_a_grid_search_save_as_plain_values(frame, tmp_path):
    """GridSearchCV hands back the grid's NumPy scalars as hyperparameters; saving its best
    estimator was a raw "Object of type int64 is not JSON serializable"."""
    from sklearn.model_selection import GridSearchCV, GroupKFold

    X, y, groups = frame
    search = GridSearchCV(make_estimator("flat-deterministic", max_epochs=2, n_members=2,
                                         aug_copies=0),
                          {"hidden_units": np.array([8, 16])}, cv=GroupKFold(2))
    best = search.fit(X, y, groups=groups).best_estimator_
    assert isinstance(best.hidden_units, np.integer)
    best.set_params(dropout=np.float64(0.25), stop_early=np.bool_(False))
    best.fit(X, y)
    best.save(tmp_path / "best")
    params = json.loads((tmp_path / "best" / ESTIMATOR_FILE).read_text())["config"]["params"]
    assert params["hidden_units"] in (8, 16) and params["dropout"] == 0.25
    assert params["stop_early"] is False
    back = load_estimator(tmp_path / "best")
    assert back.hidden_units == best.hidden_units and type(back.hidden_units) is int
    np.testing.assert_array_equal(back.predict_proba(X), best.predict_proba(X))


def test_a_non_finite_float_hyperparameter_survives_a_save(frame, tmp_path, monkeypatch):
    """Only NumPy values are made plain when saving: an extension's ``cap=inf`` comes back
    as inf (JSON's Infinity), not as None."""
    import hibridge.estimators as E
    from hibridge.estimators import PriorClassifier, load_estimator, register_estimator

    monkeypatch.setattr(E, "REGISTRY", dict(E.REGISTRY))
    monkeypatch.setattr(E, "_CLASSES", dict(E._CLASSES))

    class CappedPrior(PriorClassifier):
        def __init__(self, cap=float("inf"), seed=0, n_threads=1, val_unit="conversation"):
            super().__init__(seed=seed, n_threads=n_threads, val_unit=val_unit)
            self.cap = cap

    register_estimator("capped", CappedPrior)
    X, y, _ = frame
    CappedPrior(cap=np.float64(np.inf)).fit(X, y).save(tmp_path / "c")
    back = load_estimator(tmp_path / "c")
    assert back.cap == float("inf") and type(back.cap) is float
