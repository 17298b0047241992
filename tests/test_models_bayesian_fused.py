"""The fused SVI step is exactly Pyro's TraceMeanField_ELBO of the model/guide (the spec):
same loss and same gradients under the same random draws; and the fused path is the default,
reproducible, and saves the same per-tensor format."""

from __future__ import annotations

import numpy as np
import pyro
import pyro.distributions as pdist
import pytest
import torch
import torch.nn.functional as F
from pyro.infer import TraceMeanField_ELBO

from hibridge.errors import ConfigError
from hibridge.models import training
from hibridge.models.bayesian import FUSED_ELBO_CLASS, BayesianModel
from hibridge.models.nets import init_params
from hibridge.models.params import default_params

TINY = {"hidden_units": 12, "max_epochs": 3, "patience": 3, "batch_size": 64}


def _toy(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 158)).astype(np.float32)
    y = (X[:, 0] > 0).astype(np.int64) * 2 + (X[:, 1] > 0) + 4 * (X[:, 2] > 1.0)
    return X, y


class _FixedNormal(pdist.Normal):
    """A Normal whose rsample is ``loc + scale * eps`` with eps taken from a queue: the guide
    then draws exactly the fused step's ``w``."""

    queue: list[torch.Tensor] = []

    def rsample(self, sample_shape=torch.Size()):  # noqa: B008
        return self.loc + self.scale * self.queue.pop(0)


def _setup(structure: str, class_weighted: bool, extra: dict | None = None) -> tuple:
    X, y = _toy()
    params = {**TINY, "class_weighted": class_weighted, "max_class_weight": 3.0,
              "init_scale": 0.2, "lambda_h": 2.0, **(extra or {})}
    model = BayesianModel(structure, params, seed=0)
    model._build(X.shape[1])
    Xt, yt = torch.from_numpy(X), torch.from_numpy(y)
    if class_weighted:
        model._class_weights = torch.as_tensor(
            training.class_weights(y, len(model.classes), 3.0), dtype=torch.float32)
        assert float(model._class_weights.max()) > 1.0  # the weights really matter here
    gen = torch.Generator().manual_seed(3)
    init = {k: v * 3 for k, v in init_params(model.spec_, gen).items()}
    loc = model._flatten(init)
    rho = torch.randn(loc.shape, generator=gen) * 0.5 - 1.5
    return model, Xt, yt, loc, rho


@pytest.mark.parametrize("structure", ["flat", "addressee-first"])
@pytest.mark.parametrize("class_weighted", [False, True])
@pytest.mark.parametrize("ce_weight", [None, 0.0])
def test_fused_loss_and_gradients_equal_pyro_trace_mean_field(structure, class_weighted,
                                                               ce_weight, monkeypatch):
    """Also with ``ce_weight`` 0 (the penalty alone), which Pyro's scale of 0 had refused."""
    extra = None if ce_weight is None else {"ce_weight": ce_weight}
    model, Xt, yt, loc0, rho0 = _setup(structure, class_weighted, extra)
    assert model.params["lambda_h"] > 0
    assert model.params["ce_weight"] > 0 if ce_weight is None else \
        model.params["ce_weight"] == 0
    n = len(Xt)
    idx = torch.randperm(n, generator=torch.Generator().manual_seed(1))[:50]
    eps = torch.randn(loc0.shape, generator=torch.Generator().manual_seed(2))

    # fused
    loc = loc0.clone().requires_grad_(True)
    rho = rho0.clone().requires_grad_(True)
    torch.manual_seed(11)  # dropout draws
    ours = model.fused_loss(loc, rho, Xt, yt, idx, n, eps=eps)
    ours.backward()

    # Pyro's model/guide with the guide drawing the same w
    loc_p = loc0.clone().requires_grad_(True)
    rho_p = rho0.clone().requires_grad_(True)
    model.loc_ = model._views(loc_p)
    model.rho_ = model._views(rho_p)
    _FixedNormal.queue = list(model._views(eps).values())
    monkeypatch.setattr(pdist, "Normal", _FixedNormal)
    torch.manual_seed(11)
    with pyro.validation_enabled(False):
        ref = TraceMeanField_ELBO().differentiable_loss(model.model, model.guide, Xt, yt, idx,
                                                        n, True)
    assert _FixedNormal.queue == []  # every site drew from the queue
    ref.backward()

    assert FUSED_ELBO_CLASS is TraceMeanField_ELBO
    assert float(ours.detach()) == pytest.approx(float(ref.detach()), rel=1e-5)
    # the KL term is large here: the test would fail with Trace_ELBO's Monte-Carlo KL
    assert abs(float(ours.detach())) > 100
    torch.testing.assert_close(loc.grad, loc_p.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(rho.grad, rho_p.grad, rtol=1e-4, atol=1e-4)
    assert float(loc.grad.abs().sum()) > 0 and float(rho.grad.abs().sum()) > 0


def test_closed_form_kl_matches_hand_computed_value():
    """KL(N(1, 0.5) || N(0, 2)) = log(2/0.5) + (0.25 + 1) / 8 - 1/2 per element."""
    from hibridge.models.bayesian import ZeroMeanNormal

    q = pdist.Normal(torch.ones(3), torch.full((3,), 0.5)).to_event(1)
    kl = torch.distributions.kl_divergence(q, ZeroMeanNormal((3,), 2.0))
    expected = 3 * (np.log(4.0) + 1.25 / 8 - 0.5)
    assert float(kl) == pytest.approx(expected, rel=1e-6)
    # and it equals the Monte-Carlo mean of log q - log p
    w = q.sample((200_000,))
    mc = (q.log_prob(w) - ZeroMeanNormal((3,), 2.0).log_prob(w)).mean()
    assert float(mc) == pytest.approx(expected, abs=0.02)


def test_fused_is_default_reproducible_and_saves_per_tensor(tmp_path):
    assert default_params("behaviour", "flat", "bayesian")["svi"] == "fused"
    X, y = _toy()
    a = BayesianModel("addressee-first", TINY, seed=4).fit(X, y)
    b = BayesianModel("addressee-first", TINY, seed=4).fit(X, y)
    assert a.params["svi"] == "fused"
    for k in a.loc_:
        assert torch.equal(a.loc_[k], b.loc_[k]) and torch.equal(a.rho_[k], b.rho_[k])
        assert a.loc_[k].shape == a._shapes[k]
    a.save(tmp_path / "m")
    loaded = BayesianModel.load(tmp_path / "m")
    np.testing.assert_array_equal(a.predict_proba(X[:9]), loaded.predict_proba(X[:9]))
    # the Pyro path still trains, and differs (another estimator)
    c = BayesianModel("addressee-first", {**TINY, "svi": "pyro"}, seed=4).fit(X, y)
    assert any(not torch.equal(a.loc_[k], c.loc_[k]) for k in a.loc_)
    with pytest.raises(ConfigError, match="svi must be one of fused, pyro"):
        BayesianModel("flat", {"svi": "jit"})


def test_fused_training_lowers_the_loss():
    X, y = _toy(400)
    # 25 epochs (was 15): with the paper's 2 noise copies the KL now keeps its weight per
    # original row (3x what it was), and this slowly falling term dominates the loss
    m = BayesianModel("flat", {**TINY, "max_epochs": 25, "patience": 25, "lr": 3e-3},
                      seed=0).fit(X, y)
    assert m.history_.train_loss[-1] < 0.8 * m.history_.train_loss[0]
    assert m.history_.val_loss[-1] < m.history_.val_loss[0]
    assert float(F.softplus(torch.cat([r.reshape(-1) for r in m.rho_.values()])).min()) > 0
