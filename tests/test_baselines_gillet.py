"""Gillet et al.'s GNN baseline: graph view of the features, dense == torch_geometric message
passing, presence and ALL rules, persistence, determinism, and that it learns."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _gillet_reference import PygGraphLayer

from hibridge.baselines import GilletGNN, addressee_slots, load_baseline, make_baseline
from hibridge.baselines.gillet import all_probability
from hibridge.baselines.gillet_graph import (
    GLOBAL_COLUMNS,
    graph_arrays,
    last_human,
    present_humans,
)
from hibridge.baselines.gillet_nets import GraphLayer
from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import ConfigError
from hibridge.features import FEATURE_INDEX, N_FEATURES, Standardizer, decision_points
from hibridge.taxonomy import ALL, JOINT_INDEX

FAST = {"max_epochs": 3, "patience": 2}


def _conv() -> Conversation:
    # ann speaks 2 s to the robot, robot answers ann 1 s, bob speaks 3 s to ALL
    return Conversation("c", [
        Turn(0, "ann", "robot", "Factual Question", 0.0, 2.0),
        Turn(1, "robot", "ann", "Positive Answer", 2.0, 3.0),
        Turn(2, "bob", ALL, "Statement", 3.5, 6.5),
        Turn(3, "robot", ALL, "Opinion Question", 7.0, 8.0),
    ])


def test_graph_view_of_the_features():
    pts = decision_points([_conv()])
    nodes, edges, glob = graph_arrays(pts.X)
    x = nodes[3]  # state after 3 turns
    # node features: [time spoken, time addressed] per slot (robot, ann, bob, -)
    np.testing.assert_allclose(x, [[1.0, 2.0 + 3.0], [2.0, 1.0 + 3.0], [3.0, 0.0], [0, 0]])
    e = edges[3, :, :, 0]
    assert e[1, 0] == 2.0 and e[0, 1] == 1.0 and e[2, 0] == 3.0 and e[2, 1] == 3.0
    assert e[0, 2] == 0.0 and np.all(np.diag(e) == 0)
    assert glob.shape == (4, 140)
    names = [n for n in (FEATURE_INDEX) if FEATURE_INDEX[n] in set(GLOBAL_COLUMNS.tolist())]
    assert "global_out_degree_0" in names and "global_in_degree_0" in names
    assert not any(n.startswith("global_time_edge") for n in names)


def test_presence_rule_and_last_human():
    pts = decision_points([_conv()])
    std = Standardizer().fit(pts.X)
    Z = std.transform(pts.X)
    pres = present_humans(Z, std)
    # t=0: nobody seen -> padded to two humans; t=1: ann seen (+ padding); t=3: ann, bob
    np.testing.assert_array_equal(pres, [[1, 1, 1, 0], [1, 1, 1, 0], [1, 1, 1, 0],
                                         [1, 1, 1, 0]])
    np.testing.assert_array_equal(present_humans(pts.X, None), pres)  # raw X, no standardiser
    np.testing.assert_array_equal(last_human(Z), [1, 1, 1, 2])
    # a third human who was only addressed counts as present
    conv = Conversation("d", [Turn(0, "ann", "bob", "Statement", 0, 1),
                              Turn(1, "ann", "cy", "Statement", 1, 2),
                              Turn(2, "robot", ALL, "Statement", 2, 3)])
    X = decision_points([conv]).X
    np.testing.assert_array_equal(present_humans(X, None)[2], [1, 1, 1, 1])


def test_addressee_slots_from_the_dataset():
    ds = Dataset([_conv()])
    pts = decision_points(ds)
    np.testing.assert_array_equal(addressee_slots(ds, pts), [-1, 1, -1, -1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_message_passing_equals_pyg(seed):
    g = torch.Generator().manual_seed(seed)
    layer = GraphLayer(3, 1, 5, [8, 16], [8, 16, 4], dropout=0.5).eval()
    b = 7
    x = torch.randn(b, 4, 3, generator=g)
    e = torch.randn(b, 4, 4, 1, generator=g)
    u = torch.randn(b, 5, generator=g)
    mask = torch.rand(b, 4, generator=g) > 0.4
    mask[:, 0] = True
    mask[0] = torch.tensor([True, False, False, False])  # a node with no neighbours
    with torch.no_grad():
        dense = layer(x, e, u, mask)
        ref = PygGraphLayer(layer)(x, e, u, mask)
    m = mask[..., None].expand_as(dense)
    torch.testing.assert_close(dense[m], ref[m], rtol=1e-5, atol=1e-6)


def _points(n_conv=12, seed=0):
    from hibridge.simulation import simulate

    ds, _ = simulate("mall", n_conv, seed=seed)
    pts = decision_points(ds)
    pts = pts.subset(pts.behaviour_mask)
    return ds, pts


def test_all_probability_rules_by_hand():
    p = np.array([[0, 0.9, 0.8, 0.0], [0, 0.9, 0.2, 0.7], [0, 0.6, 0.3, 0.0]])
    humans = np.array([[0, 1, 1, 0], [0, 1, 1, 1], [0, 1, 1, 0]], dtype=bool)
    # marginal: (sum - 1) / (k - 1), clipped
    np.testing.assert_allclose(all_probability(p, humans), [0.7, 0.4, 0.0])
    np.testing.assert_allclose(all_probability(p, humans, "min"), [0.8, 0.2, 0.3])
    with pytest.raises(ConfigError, match="p_all must be one of marginal, min"):
        all_probability(p, humans, "product")


@pytest.mark.parametrize("rule", ["marginal", "min"])
def test_joint_probabilities_and_the_all_rule(rule):
    ds, pts = _points()
    std = Standardizer().fit(pts.X)
    X = std.transform(pts.X)
    m = GilletGNN(seed=0, standardizer=std, params={**FAST, "p_all": rule})
    m.fit(X, pts.behaviour)
    p = m.predict_proba(X)
    assert p.shape == (len(X), 10)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    pa, mask = m.addressee_proba(X)
    humans = mask.copy()
    humans[:, 0] = False
    all_cols = [JOINT_INDEX[c] for c in JOINT_INDEX if c.endswith("|ALL")]
    np.testing.assert_allclose(p[:, all_cols].sum(axis=1), all_probability(pa, humans, rule),
                               rtol=1e-6, atol=1e-12)
    # the hard rule: ALL exactly when every present human is predicted addressed
    rule_out = m.predict_addressee(X)
    expected = (np.where(humans, pa, np.inf).min(axis=1) > 0.5).tolist()
    assert [r == ALL for r in rule_out] == expected
    assert all(r == ALL or r.startswith("part_") for r in rule_out)


def test_seeded_fit_save_load(tmp_path):
    ds, pts = _points(8)
    std = Standardizer().fit(pts.X)
    X = std.transform(pts.X)
    a = make_baseline("gillet", seed=5, standardizer=std, params=FAST)
    a.fit(X, pts.behaviour, addressee=addressee_slots(ds, pts))
    b = make_baseline("gillet", seed=5, standardizer=std, params=FAST)
    b.fit(X, pts.behaviour, addressee=addressee_slots(ds, pts))
    np.testing.assert_array_equal(a.predict_proba(X), b.predict_proba(X))
    a.save(tmp_path / "g")
    again = load_baseline(tmp_path / "g")
    assert isinstance(again, GilletGNN)
    np.testing.assert_array_equal(again.predict_proba(X), a.predict_proba(X))
    assert again.standardizer is not None and again.params == a.params


def test_params_are_the_paper_table_and_validated():
    m = GilletGNN()
    p = m.params
    assert (p["batch_size"], p["replications"], p["noise"]) == (64, 2, 0.4)
    assert (p["addressee_lr"], p["act_lr"]) == (0.0004, 0.0008)
    assert (p["addressee_dropout"], p["act_dropout"]) == (0.5, 0.2)
    assert p["addressee_node"] == [8, 16, 4] and p["addressee_node2"] == [4, 2]
    assert p["addressee_second_layer"] is True and p["act_second_layer"] is False
    assert (p["max_epochs"], p["patience"]) == (1000, 15)
    # the addressee net's second layer ends in the two logits (no extra output layer)
    assert isinstance(m.addressee_net_.out, torch.nn.Identity)
    with pytest.raises(ConfigError, match="'act_node' must be a list of layer widths"):
        GilletGNN(params={"act_node": 3})
    # widths are read as the scalar settings are: 16.0 is 16, 16.7, True and "8" are not
    assert GilletGNN(params={"act_node": [16.0]}).params["act_node"] == [16]
    for bad in ([16.7], [True], ["8"], "88"):
        with pytest.raises(ConfigError, match="'act_node' must be a list of layer widths"):
            GilletGNN(params={"act_node": bad})
    assert GilletGNN(params={"act_node": np.array([4, 8])}).params["act_node"] == [4, 8]
    for huge in ([2 ** 63], [10 ** 400]):  # a typo, refused before torch is asked for it
        with pytest.raises(ConfigError, match="'act_node': a layer width must be <= 65,536"):
            GilletGNN(params={"act_node": huge})
    with pytest.raises(ConfigError, match="unknown parameter 'lr'"):
        GilletGNN(params={"lr": 0.1})


def _hits(p: np.ndarray, y: np.ndarray, k: int) -> float:
    top = np.argsort(-p, axis=1, kind="stable")[:, :k]
    return float((top == y[:, None]).any(axis=1).mean())


def test_gillet_learns_on_simulated_data():
    """Trained on 60 simulated mall conversations, Gillet beats the class prior clearly. To stay
    fast: 30 epochs at 10x the paper's learning rates, no noisy replications (the paper's
    settings are measured by benchmarks/baselines.py)."""
    from hibridge.baselines import PriorBaseline

    ds, pts = _points(60, seed=0)
    _, test = _points(40, seed=1)
    std = Standardizer().fit(pts.X)
    X, Xt = std.transform(pts.X), std.transform(test.X)
    prior = PriorBaseline().fit(X, pts.behaviour).predict_proba(Xt)
    m = GilletGNN(seed=0, standardizer=std, params={
        "max_epochs": 30, "addressee_lr": 0.004, "act_lr": 0.008, "replications": 0})
    m.fit(X, pts.behaviour, addressee=addressee_slots(ds, pts))
    p = m.predict_proba(Xt)
    assert _hits(p, test.behaviour, 1) > _hits(prior, test.behaviour, 1) + 0.1
    assert _hits(p, test.behaviour, 3) > _hits(prior, test.behaviour, 3)


def test_input_validation():
    m = GilletGNN(params=FAST)
    with pytest.raises(ConfigError, match="not fitted"):
        m.predict_proba(np.zeros((1, N_FEATURES)))
