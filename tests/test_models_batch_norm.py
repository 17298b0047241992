"""``batch_norm``: the paper's batch normalisation after each hidden layer, and nets without it
(the forward pass is then the plain MLP, the Bayesian local sampler agrees with weight draws,
and both kinds of model save and load)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hibridge.errors import ConfigError
from hibridge.models import load_model, make_model
from hibridge.models.nets import BN_EPS, BN_MOMENTUM, FunctionalNet, NetSpec, init_params
from hibridge.models.params import validate_params
from hibridge.taxonomy import builtin_hierarchy

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = {"hidden_units": 12, "max_epochs": 4, "patience": 4, "batch_size": 64,
        "batch_norm": False}


def _toy(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 158)).astype(np.float32)
    y = (X[:, 0] > 0).astype(np.int64) * 2 + (X[:, 1] > 0) + 4 * (X[:, 2] > 1.0)
    return X, y


def _spec(batch_norm: bool) -> NetSpec:
    return NetSpec.from_hierarchy(builtin_hierarchy("flat"), 158, 1, 6, 0.0,
                                  batch_norm=batch_norm)


def _net(batch_norm: bool, n: int
         ) -> tuple[FunctionalNet, dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """A one-layer flat net, its weights, n input rows and their hidden ReLU activations."""
    spec = _spec(batch_norm)
    w = init_params(spec, torch.Generator().manual_seed(0))
    x = torch.randn(n, 158, generator=torch.Generator().manual_seed(1))
    return FunctionalNet(spec), w, x, torch.relu(x @ w["level0.layer0.weight"].T
                                                 + w["level0.layer0.bias"])


def _head(w: dict[str, torch.Tensor], h: torch.Tensor) -> torch.Tensor:
    return h @ w["head.SPEAK.weight"].T + w["head.SPEAK.bias"]


def test_without_batch_norm_the_forward_pass_is_the_plain_mlp():
    net, w, x, h = _net(False, 9)
    for train in (False, True):  # dropout 0: training and evaluation are the same map
        torch.testing.assert_close(net(w, x, train=train)["SPEAK"], _head(w, h))
    # the running statistics are never touched
    assert float(net.rm_0_0.abs().max()) == 0.0 and float((net.rv_0_0 - 1).abs().max()) == 0.0


def test_with_batch_norm_training_normalises_each_hidden_unit_over_the_batch():
    net, w, x, h = _net(True, 64)
    hn = (h - h.mean(0)) / torch.sqrt(h.var(0, unbiased=False) + 1e-5)
    torch.testing.assert_close(net(w, x, train=True)["SPEAK"], _head(w, hn),
                               rtol=1e-4, atol=1e-4)
    assert float(net.rm_0_0.abs().max()) > 0.0  # and updates the running mean
    # by one momentum step from (0, 1) towards the batch's mean and unbiased variance
    torch.testing.assert_close(net.rm_0_0, BN_MOMENTUM * h.mean(0))
    torch.testing.assert_close(net.rv_0_0, (1 - BN_MOMENTUM) + BN_MOMENTUM * h.var(0))
    # evaluation normalises with those running statistics, not the batch's
    torch.testing.assert_close(net(w, x, train=False)["SPEAK"],
                               _head(w, (h - net.rm_0_0) / torch.sqrt(net.rv_0_0 + BN_EPS)))


def test_spec_round_trips_and_older_specs_mean_batch_norm():
    d = _spec(False).to_dict()
    assert d["batch_norm"] is False and NetSpec.from_dict(d).batch_norm is False
    del d["batch_norm"]  # a bundle written before the option: the paper's architecture
    assert NetSpec.from_dict(d).batch_norm is True


def test_batch_norm_must_be_a_boolean():
    assert validate_params({"batch_norm": False}, ["batch_norm"]) == {"batch_norm": False}
    with pytest.raises(ConfigError, match="batch_norm must be bool"):
        validate_params({"batch_norm": "no"}, ["batch_norm"])


@pytest.mark.parametrize("inference", ["deterministic", "bayesian"])
def test_models_without_batch_norm_learn_and_round_trip(inference, tmp_path):
    X, y = _toy()
    model = make_model("addressee-first", inference, TINY, seed=0).fit(X, y)
    assert model.spec_.batch_norm is False
    p = model.predict_proba(X[:20])
    model.save(tmp_path / "m")
    again = load_model(tmp_path / "m")
    assert again.spec_.batch_norm is False
    np.testing.assert_array_equal(again.predict_proba(X[:20]), p)


def test_bayesian_local_sampler_agrees_with_weight_draws_without_batch_norm():
    """The local reparameterisation's affine map is the identity without batch norm: its
    predictive mean equals the weight-draw sampler's within Monte-Carlo error."""
    X, y = _toy()
    model = make_model("flat", "bayesian", {**TINY, "init_scale": 0.3}, seed=0).fit(X, y)
    S = 2000
    local, draws = (model._path.log_proba(model.sample_logits(X[:8], S, seed=3, sampler=s))
                    .exp().double() for s in ("local", "weights"))
    se = torch.sqrt(local.var(0) / S + draws.var(0) / S) + 1e-9
    assert float(local.std(0).mean()) > 0.01  # the posterior really is spread out
    assert float(((local.mean(0) - draws.mean(0)).abs() / se).max()) < 5.0
