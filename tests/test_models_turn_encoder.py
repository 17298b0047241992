"""The shared turn encoder (``turn_units``): one Linear -> ReLU applied to each of the six
window turns, hand-checked against a per-turn loop, for plain and sampled weights, and carried
through training, prediction and persistence by both kinds of behaviour model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _helpers_models import synthetic

from hibridge.errors import ConfigError
from hibridge.features import POSITION_WIDTH, WINDOW, WINDOW_WIDTH
from hibridge.models import load_model, make_model
from hibridge.models.nets import NetSpec, encode_turns, init_params
from hibridge.taxonomy import builtin_hierarchy

QUICK = {"hidden_units": 8, "max_epochs": 3, "patience": 3, "batch_size": 64,
         "turn_units": 3}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_window_layout_is_six_turns_of_23_columns():
    assert (WINDOW, POSITION_WIDTH, WINDOW_WIDTH) == (6, 23, 138)


def test_encoder_applies_one_map_to_every_turn_in_window_order():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(5, 158, generator=g)
    w, b = torch.randn(3, 23, generator=g), torch.randn(3, generator=g)
    out = encode_turns(x, w, b)
    assert out.shape == (5, 6 * 3 + 20)
    for k in range(6):
        turn = x[:, 23 * k:23 * (k + 1)]
        torch.testing.assert_close(out[:, 3 * k:3 * (k + 1)], torch.relu(turn @ w.T + b))
    torch.testing.assert_close(out[:, 18:], x[:, 138:])  # the graph block passes through


@pytest.mark.parametrize("sampled_input", [False, True])
def test_sampled_weights_equal_one_pass_per_sample(sampled_input):
    g = torch.Generator().manual_seed(1)
    S = 4
    x = torch.randn(S, 7, 158, generator=g) if sampled_input else torch.randn(7, 158,
                                                                               generator=g)
    w, b = torch.randn(S, 2, 23, generator=g), torch.randn(S, 2, generator=g)
    out = encode_turns(x, w, b)
    assert out.shape == (S, 7, 6 * 2 + 20)
    for s in range(S):
        torch.testing.assert_close(out[s], encode_turns(x[s] if sampled_input else x, w[s],
                                                        b[s]))


def test_spec_counts_encoded_inputs_and_round_trips():
    h = builtin_hierarchy("addressee-first")
    spec = NetSpec.from_hierarchy(h, 177, 1, 32, 0.0, turn_units=8)
    assert spec.encoded_inputs == 177 - 138 + 6 * 8
    shapes = spec.param_shapes()
    assert shapes["turn.weight"] == (8, 23) and shapes["level0.layer0.weight"] == (32, 87)
    assert NetSpec.from_dict(spec.to_dict()) == spec
    old = spec.to_dict()
    del old["turn_units"]  # a bundle written before the encoder existed
    assert NetSpec.from_dict(old).turn_units == 0
    params = init_params(spec, torch.Generator().manual_seed(0))
    assert set(params) == set(shapes)
    with pytest.raises(ConfigError, match="needs the 138 window columns"):
        NetSpec.from_hierarchy(h, 100, turn_units=4)


@pytest.mark.parametrize("inference", ["deterministic", "bayesian"])
def test_model_with_encoder_learns_predicts_and_round_trips(inference, tmp_path):
    X, y = synthetic(240)
    m = make_model("flat", inference, QUICK, seed=0).fit(X, y)
    p = m.predict_proba(X[:20])
    assert p.shape == (20, 10) and np.allclose(p.sum(axis=1), 1.0, atol=1e-5)
    m.save(tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert back.spec_.turn_units == 3
    np.testing.assert_allclose(back.predict_proba(X[:20]), p, rtol=0, atol=1e-6)


def test_bayesian_encoder_refuses_the_local_sampler():
    X, y = synthetic(120)
    m = make_model("flat", "bayesian", QUICK, seed=0).fit(X, y)
    with pytest.raises(ConfigError, match="local sampler does not apply"):
        m.predict_proba(X[:3], sampler="local")


def test_negative_turn_units_refused():
    with pytest.raises(ConfigError, match="turn_units must be >= 0"):
        make_model("flat", "deterministic", {"turn_units": -1})
