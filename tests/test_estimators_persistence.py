"""Saving and loading estimators: in-place re-saves, damaged or forged configs refused with a
BundleError naming the file, and nothing half-written on failure."""

from __future__ import annotations

import numpy as np
import pytest

from hibridge.estimators import behaviour_frame, load_estimator, make_estimator
from hibridge.estimators.base import ESTIMATOR_FILE
from hibridge.models.persistence import KNOWN_MARKERS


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
