"""Each Bayesian model learns the simulator's known robot policy.

Data: ``simulate("mall", 100, seed=0)`` = 4,007 decision points, 1,402 with a behaviour label;
train on the first 70 conversations (939 points), test on the other 30 (463 points). The
class-prior Hit@1 is 0.321 and the Bayes-optimal Hit@1 on the test points 0.618.

The epoch budget is capped for test time (30 epochs, larger batches and learning rate than the
paper's, whose tiny hierarchical learning rates need hundreds of epochs), so the margins to the
Bayes-optimal Hit@1 are those measured under this budget plus headroom, not what a full fit
reaches. Hit@1 is measured as the *expected* Hit@1 of the model's top choice under the true
policy (mean true probability of the predicted class), which has far less sampling noise than
the empirical hit rate on 463 points.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hibridge.data.schema import Dataset
from hibridge.features import Standardizer, decision_points
from hibridge.models.bayesian import BayesianModel
from hibridge.simulation import bayes_optimal_hits, simulate
from hibridge.taxonomy import STRUCTURES

#: Capped budget; the learning rate per structure is the highest that was stable (measured).
FAST = {"max_epochs": 30, "patience": 10, "batch_size": 256}
LR = {"flat": 3e-3, "addressee-first": 1e-3, "dialogue-act-first": 3e-3}
#: Measured expected Hit@1 under this budget (seed 0), fused SVI step (default): flat 0.553,
#: addressee-first 0.502, dialogue-act-first 0.521 (Pyro Trace_ELBO path: 0.553, 0.516,
#: 0.539; Bayes-optimal 0.618); margins leave >= 0.04 headroom.
MARGIN = {"flat": 0.12, "addressee-first": 0.17, "dialogue-act-first": 0.14}


def simulated_split() -> dict:
    """The documented train/test split of the simulated data (see module docstring)."""
    ds, truth = simulate("mall", 100, seed=0)
    dp = decision_points(ds)
    conv = np.asarray(dp.conversation_id)
    ids = [c.conversation_id for c in ds.conversations]
    train_ids = set(ids[:70])
    in_train = np.isin(conv, list(train_ids))
    tr, te = dp.behaviour_mask & in_train, dp.behaviour_mask & ~in_train
    st = Standardizer().fit(dp.X[tr])
    index = {(r.conversation_id, r.after_turn): i for i, r in enumerate(truth)}
    P = np.array([r.p_behaviour for r in truth])[
        [index[(str(c), int(a))] for c, a in zip(dp.conversation_id, dp.after_turn, strict=True)]]
    test_ds = Dataset([c for c in ds.conversations if c.conversation_id not in train_ids])
    y_tr = dp.behaviour[tr]
    return {
        "X_tr": st.transform(dp.X[tr]), "y_tr": y_tr,
        "X_te": st.transform(dp.X[te]), "y_te": dp.behaviour[te], "P_te": P[te],
        "prior_hit1": np.bincount(y_tr, minlength=10).max() / len(y_tr),
        "bayes_hit1": bayes_optimal_hits(truth, test_ds)["hit@1"],
    }


@pytest.fixture(scope="module")
def sim() -> dict:
    return simulated_split()


def test_simulated_split_is_the_documented_one(sim):
    assert len(sim["y_tr"]) == 939 and len(sim["y_te"]) == 463
    assert sim["prior_hit1"] == pytest.approx(0.321, abs=0.001)
    assert sim["bayes_hit1"] == pytest.approx(0.618, abs=0.001)


@pytest.mark.slow
@pytest.mark.parametrize("structure", STRUCTURES)
def test_bayesian_model_learns_the_policy(sim, structure):
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = BayesianModel(structure, {**FAST, "lr": LR[structure]}, seed=0)
        model.fit(sim["X_tr"], sim["y_tr"])
        pred = model.predict(sim["X_te"])
    finally:
        torch.set_num_threads(before)
    top = pred.proba.argmax(1)
    expected_hit1 = float(sim["P_te"][np.arange(len(top)), top].mean())
    assert expected_hit1 > sim["prior_hit1"] + 0.12, expected_hit1
    assert expected_hit1 >= sim["bayes_hit1"] - MARGIN[structure], expected_hit1
    # the model is uncertain where the policy is: more entropy on wrong top-1 predictions
    wrong = top != sim["y_te"]
    assert pred.entropy[wrong].mean() > pred.entropy[~wrong].mean()
