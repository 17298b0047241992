"""Shared data for the models tests: a simulated mall train/test set (cached per session)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from hibridge.features import DecisionPoints, Standardizer, decision_points
from hibridge.simulation import bayes_optimal_hits, simulate


@dataclass
class SimData:
    train: DecisionPoints
    test: DecisionPoints
    X: np.ndarray          # standardised train
    X_test: np.ndarray     # standardised test (train statistics)
    truth_test: list       # TruthRow per test decision point
    bayes: dict            # bayes_optimal_hits on the test set


@functools.lru_cache(maxsize=2)
def sim_data(n_train: int = 100, n_test: int = 60, seed: int = 11) -> SimData:
    ds, _ = simulate("mall", n_train, seed=seed)
    ds_te, truth = simulate("mall", n_test, seed=seed + 1000)
    tr, te = decision_points(ds), decision_points(ds_te)
    st = Standardizer().fit(tr.X)
    return SimData(tr, te, st.transform(tr.X), st.transform(te.X), truth,
                   bayes_optimal_hits(truth, ds_te))


def synthetic(n: int = 400, d: int = 158, n_classes: int = 10, seed: int = 0
              ) -> tuple[np.ndarray, np.ndarray]:
    """A learnable toy problem: the class is the argmax of a fixed linear map of the first
    4 features (the rest is small noise)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)).astype(np.float32)
    X[:, 4:] *= 0.1
    W = np.zeros((d, n_classes))
    W[:4] = rng.normal(size=(4, n_classes))
    y = (X @ W).argmax(1)
    return X, y
