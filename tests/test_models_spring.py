"""End to end on the real SPRING corpus: import, train a bundle, save, reload, predict."""

from __future__ import annotations

import numpy as np
import pytest

from hibridge.data.importers.spring import import_spring
from hibridge.features import decision_points
from hibridge.models.bundle import load_bundle, train_bundle


@pytest.mark.slow
def test_spring_bundle_end_to_end(datasets_dir, tmp_path):
    root = datasets_dir / "spring-hospital"
    ds = import_spring(root / "dialogues", root / "dialogue_acts.csv")
    b = train_bundle(ds, "addressee-first", "deterministic", seed=0)
    cfg = b.config
    counts = cfg["training_data"]["class_counts"]
    majority = max(counts.values()) / sum(counts.values())
    # measured: gate balanced accuracy 0.90, Hit@1 0.59 on the 58 validation rows (majority
    # class share 0.47)
    assert cfg["validation"]["gate"]["balanced_accuracy"] > 0.8
    assert cfg["validation"]["model"]["hit@1"] > majority
    b.save(tmp_path / "spring")
    X = decision_points(ds).X
    back = load_bundle(tmp_path / "spring")
    np.testing.assert_array_equal(back.predict(X).behaviour.proba, b.predict(X).behaviour.proba)
    np.testing.assert_array_equal(back.predict(X).p_speak, b.predict(X).p_speak)
