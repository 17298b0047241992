"""Bayesian behaviour models: batched posterior predictive vs Pyro's Predictive, uncertainty,
reproducibility, persistence, isolation between fits. (Learning on simulator data is in
``test_models_bayesian_learning.py``.)"""

from __future__ import annotations

import json

import numpy as np
import pyro
import pytest
import torch
from pyro.infer import Predictive

from hibridge.errors import BundleError, ConfigError, DataError
from hibridge.features import FEATURE_INDEX, NUMERIC_FEATURES
from hibridge.models import load_model, make_model
from hibridge.models.bayesian import BayesianModel
from hibridge.taxonomy import JOINT_CLASSES, builtin_hierarchy, participant_hierarchy

TINY = {"hidden_units": 12, "max_epochs": 4, "patience": 4, "batch_size": 64}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _toy(n: int = 240, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Standardised-looking features; the label depends on two columns."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 158)).astype(np.float32)
    y = (X[:, 0] > 0).astype(np.int64) * 2 + (X[:, 1] > 0) + 4 * (X[:, 2] > 1.0)
    return X, y


@pytest.fixture(scope="module")
def toy() -> tuple[np.ndarray, np.ndarray]:
    return _toy()


@pytest.fixture(scope="module")
def fitted(toy) -> dict[str, BayesianModel]:
    X, y = toy
    # A wider initial posterior so the sample spread (and thus the Monte-Carlo test) is real.
    return {s: BayesianModel(s, {**TINY, "init_scale": 0.3}, seed=0).fit(X, y)
            for s in ("flat", "addressee-first")}


@pytest.mark.parametrize("structure", ["flat", "addressee-first"])
def test_batched_predictive_equals_pyro_predictive(fitted, toy, structure):
    """Both batched samplers agree with pyro.infer.Predictive over the same guide within
    Monte-Carlo error: |mean_ours - mean_pyro| <= 5 standard errors for every entry."""
    model = fitted[structure]
    Xq = toy[0][:8]
    S = 300
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        pyro.set_rng_seed(123)
        pred = Predictive(model.model, guide=model.guide, num_samples=S,
                          return_sites=["path_proba"])
        ref = pred(torch.as_tensor(Xq), None, torch.arange(len(Xq)), len(Xq), False)
    ref_p = ref["path_proba"].double()
    assert ref_p.shape == (S, 8, 10)
    assert float(ref_p.std(0).mean()) > 0.01  # the posterior really is spread out
    for sampler in ("weights", "local"):
        logits = model.sample_logits(Xq, S, seed=7, sampler=sampler)
        ours = model._path.log_proba(logits).exp().double()
        assert ours.shape == (S, 8, 10)
        se = torch.sqrt(ref_p.var(0) / S + ours.var(0) / S) + 1e-9
        z = (ours.mean(0) - ref_p.mean(0)).abs() / se
        assert float(z.max()) < 5.0, (sampler, float(z.max()))
        # and the per-sample spread is the same distribution (std within 25%)
        ratio = ours.std(0).mean() / ref_p.std(0).mean()
        assert 0.75 < float(ratio) < 1.25, (sampler, float(ratio))
        # predict_proba is exactly the mean of these samples
        mean = model.predict_proba(Xq, n_samples=S, seed=7, sampler=sampler)
        np.testing.assert_allclose(mean, ours.mean(0).numpy(), rtol=1e-5, atol=1e-6)


def test_prediction_shapes_and_uncertainty_identities(fitted, toy):
    model = fitted["addressee-first"]
    X = toy[0][:30]
    pr = model.predict(X, n_samples=50)
    assert pr.proba.shape == (30, 10) and pr.proba.dtype == np.float64
    np.testing.assert_allclose(pr.proba.sum(1), 1.0, atol=1e-12)
    assert set(pr.head_proba) == set(model.hierarchy.internal_nodes)
    for head, hp in pr.head_proba.items():
        np.testing.assert_allclose(hp.sum(1), 1.0, atol=1e-9)
        assert hp.shape == (30, len(model.hierarchy.nodes[head].children))
        assert np.all(pr.head_mutual_information[head] >= 0)
        assert np.all(pr.head_mutual_information[head] <= pr.head_entropy[head] + 1e-9)
    # H[mean] = -sum p log p of the returned proba; 0 <= MI <= H
    h = -(pr.proba * np.log(pr.proba)).sum(1)
    np.testing.assert_allclose(pr.entropy, h, rtol=1e-6)
    assert np.all(pr.mutual_information >= 0) and np.all(pr.mutual_information <= h + 1e-9)
    # one weight sample: no disagreement, MI exactly 0
    one = model.predict(X, n_samples=1)
    np.testing.assert_allclose(one.mutual_information, 0.0, atol=1e-6)
    top = model.top_k(X[:2], k=3)
    assert len(top[0]) == 3 and top[0][0][0] in JOINT_CLASSES
    assert top[0][0][1] >= top[0][1][1] >= top[0][2][1]


def test_predictions_reproducible_per_seed_and_weights_sampler_batch_invariant(fitted, toy,
                                                                              monkeypatch):
    model = fitted["flat"]
    X = toy[0][:20]
    a = model.predict_proba(X)
    b = model.predict_proba(X)
    np.testing.assert_array_equal(a, b)
    c = model.predict_proba(X, seed=99)
    assert np.abs(a - c).max() > 0
    # shared weight draws: a row's prediction does not depend on the rest of the batch
    full = model.predict_proba(X, sampler="weights")
    alone = model.predict_proba(X[5:6], sampler="weights")
    np.testing.assert_allclose(full[5:6], alone, rtol=1e-5, atol=1e-7)
    # "auto" is the local sampler whatever the batch size: a row predicted alone (the live
    # session, an explanation) and in a table (hibridge predict) is the same prediction;
    # the weight sampler for large batches gave a near-tie decision the other way
    assert model._choose("auto") == "local"
    from hibridge.models import predictive

    monkeypatch.setattr(predictive, "CHUNK_ELEMENTS", 1 << 16)  # chunks of a few rows
    big = np.concatenate([X] * 40)  # 800 rows, many chunks
    table = model.predict_proba(big)
    for i in (0, 5, 19, 799):
        np.testing.assert_allclose(table[i], model.predict_proba(big[i:i + 1])[0],
                                   rtol=1e-5, atol=1e-7)


def test_weight_draws_are_reused_only_for_the_same_seed_and_sample_count(fitted, toy):
    """The weight sampler draws a call's weights once per (S, seed): a repeated call gives
    what a fresh draw from that seed gives, another seed or S draws anew, and going back to
    the first seed gives its first result again."""
    model = fitted["flat"]
    X = toy[0][:10]
    first = model.predict_proba(X, sampler="weights")
    fresh = model._sample_weights(model.params["predictive_samples"], torch.Generator()
                                  .manual_seed(model.params["sample_seed"]))
    by_hand = model._path.log_proba(model.net_(fresh, torch.as_tensor(X))).exp().mean(0)
    by_hand = (by_hand / by_hand.sum(1, keepdim=True)).double().numpy()
    np.testing.assert_allclose(first, by_hand, rtol=1e-6, atol=1e-7)
    other = model.predict_proba(X, sampler="weights", seed=7)
    fewer = model.predict_proba(X, sampler="weights", n_samples=20)
    assert np.abs(first - other).max() > 0 and np.abs(first - fewer).max() > 0
    np.testing.assert_array_equal(model.predict_proba(X, sampler="weights"), first)


def test_uncertainty_higher_out_of_distribution():
    """Mutual information and predictive entropy are much higher when the numeric features
    (durations, silences, interaction graph) lie 20 sd outside the training range.

    Binary one-hot-like columns, standard-normal numeric columns, and a label that is a
    deterministic function of two binary columns (so in-distribution uncertainty can be low).
    Measured (seed 0): accuracy 0.99; MI 0.012 -> 1.54 nats, entropy 0.14 -> 1.88 nats."""
    numeric = np.isin(np.arange(158), [FEATURE_INDEX[n] for n in NUMERIC_FEATURES])
    rng = np.random.default_rng(0)
    X = (rng.random((600, 158)) < 0.15).astype(np.float32)
    X[:, numeric] = rng.normal(size=(600, int(numeric.sum())))
    a, b = np.flatnonzero(~numeric)[:2]
    y = (X[:, a] * 2 + X[:, b]).astype(np.int64)
    model = BayesianModel("flat", {"max_epochs": 25, "patience": 25, "lr": 3e-3},
                          seed=0).fit(X, y)
    p_in = model.predict(X[:300])
    assert (p_in.proba.argmax(1) == y[:300]).mean() > 0.95
    X_ood = np.where(numeric, 20.0, X[:300]).astype(np.float32)
    p_out = model.predict(X_ood)
    assert p_out.mutual_information.mean() > 20 * p_in.mutual_information.mean()
    assert p_out.entropy.mean() > 5 * p_in.entropy.mean()
    root = model.hierarchy.root
    assert (p_out.head_mutual_information[root].mean()
            > 20 * p_in.head_mutual_information[root].mean())


def test_same_seed_same_model_different_seed_differs(toy):
    X, y = toy
    a = BayesianModel("dialogue-act-first", TINY, seed=5).fit(X, y)
    b = BayesianModel("dialogue-act-first", TINY, seed=5).fit(X, y)
    c = BayesianModel("dialogue-act-first", TINY, seed=6).fit(X, y)
    for k in a.loc_:
        assert torch.equal(a.loc_[k], b.loc_[k]) and torch.equal(a.rho_[k], b.rho_[k])
    np.testing.assert_array_equal(a.predict_proba(X[:10]), b.predict_proba(X[:10]))
    assert a.history_.val_loss == b.history_.val_loss
    assert any(not torch.equal(a.loc_[k], c.loc_[k]) for k in a.loc_)


def test_no_state_leaks_between_fits(toy):
    """A fit in between (other data, other hierarchy) does not change a refit's result, and
    nothing is left in Pyro's global parameter store or the caller's RNG."""
    X, y = toy
    pyro.clear_param_store()
    torch.manual_seed(2024)
    expected_next = torch.rand(3)
    torch.manual_seed(2024)
    first = BayesianModel("flat", TINY, seed=1).fit(X, y)
    assert torch.equal(torch.rand(3), expected_next)  # global RNG untouched by fit
    X2, y2 = _toy(200, seed=9)
    BayesianModel("addressee-first", TINY, seed=2).fit(X2, (y2 + 3) % 10)
    again = BayesianModel("flat", TINY, seed=1).fit(X, y)
    assert len(pyro.get_param_store()) == 0
    np.testing.assert_array_equal(first.predict_proba(X[:10]), again.predict_proba(X[:10]))
    # the earlier object is unaffected by the later fits
    for k in first.loc_:
        assert torch.equal(first.loc_[k], again.loc_[k])


def test_save_load_round_trip_identical(fitted, toy, tmp_path):
    model = fitted["addressee-first"]
    X = toy[0][:25]
    d = tmp_path / "m"
    model.save(d)
    loaded = BayesianModel.load(d)
    assert type(load_model(d)) is BayesianModel
    for sampler in ("weights", "local"):
        np.testing.assert_array_equal(model.predict_proba(X, sampler=sampler),
                                      loaded.predict_proba(X, sampler=sampler))
    p1, p2 = model.predict(X), loaded.predict(X)
    np.testing.assert_array_equal(p1.mutual_information, p2.mutual_information)
    assert loaded.hierarchy == model.hierarchy and loaded.params == model.params
    assert loaded.history_.best_epoch == model.history_.best_epoch


def test_tampered_or_foreign_directory_rejected(fitted, tmp_path):
    d = tmp_path / "m"
    fitted["flat"].save(d)
    doc = json.loads((d / "model.json").read_text())
    doc["config"]["params"]["hidden_units"] = 99
    (d / "model.json").write_text(json.dumps(doc))
    with pytest.raises(BundleError, match="modified"):
        BayesianModel.load(d)
    fitted["flat"].save(d)
    data = (d / "weights.safetensors").read_bytes()
    (d / "weights.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(BundleError, match="checksum mismatch"):
        BayesianModel.load(d)
    with pytest.raises(BundleError, match="is missing"):
        BayesianModel.load(tmp_path)


def test_user_defined_hierarchy_trains(toy):
    h = participant_hierarchy()
    X, y = toy
    model = make_model(h, "bayesian", {**TINY, "max_epochs": 2}, seed=0)
    assert isinstance(model, BayesianModel)
    model.fit(X, y % len(h.classes))
    pr = model.predict(X[:5])
    assert pr.proba.shape == (5, len(h.classes))
    assert set(pr.head_proba) == set(h.internal_nodes)
    np.testing.assert_allclose(pr.proba.sum(1), 1.0, atol=1e-12)


def test_clear_errors(toy):
    X, y = toy
    model = BayesianModel("flat", TINY)
    with pytest.raises(ConfigError, match="not fitted"):
        model.predict_proba(X)
    with pytest.raises(DataError, match="labels must be integers in 0..9"):
        model.fit(X, y + 10)
    with pytest.raises(DataError, match="240 rows but y has 239"):
        model.fit(X, y[:-1])
    with pytest.raises(ConfigError, match="unknown hyperparameter 'hiden_units'"):
        BayesianModel("flat", {"hiden_units": 3})
    model.fit(X, y)
    with pytest.raises(DataError, match="expected a feature matrix with 158 columns"):
        model.predict_proba(X[:, :10])
    with pytest.raises(ConfigError, match="unknown sampler 'fast'"):
        model.predict_proba(X[:2], sampler="fast")
    assert model.hierarchy == builtin_hierarchy("flat")


def test_chunked_prediction_equals_one_pass(fitted, toy, monkeypatch):
    """Chunking large inputs (memory bound) does not change weight-sampler results."""
    import hibridge.models.predictive as predictive

    model = fitted["addressee-first"]
    X = toy[0][:50]
    one = model.predict(X, n_samples=20, sampler="weights")
    monkeypatch.setattr(predictive, "CHUNK_ELEMENTS", 20 * 12 * 7)  # 7 rows per chunk
    chunked = model.predict(X, n_samples=20, sampler="weights")
    np.testing.assert_allclose(chunked.proba, one.proba, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(chunked.mutual_information, one.mutual_information, atol=1e-6)
    for head in one.head_proba:
        np.testing.assert_allclose(chunked.head_proba[head], one.head_proba[head], atol=1e-6)
    assert model.predict(X[:0]).proba.shape == (0, 10)


def test_class_weighted_likelihood_scales_rare_classes(toy):
    """class_weighted: each row's likelihood is scaled by its capped inverse-frequency
    weight (the ELBO changes, training still works)."""
    X, y = toy
    model = BayesianModel("flat", {**TINY, "class_weighted": True, "max_class_weight": 3.0})
    model.fit(X, y)
    counts = np.bincount(y, minlength=10)
    w = model._class_weights.numpy()
    present = counts > 0
    assert w.max() <= 3.0 and np.all(w[~present] == 1.0)
    rare, common = np.argmin(np.where(present, counts, 10**9)), np.argmax(counts)
    assert w[rare] > w[common]
    assert BayesianModel("flat", TINY).fit(X, y)._class_weights is None


@pytest.mark.parametrize("svi", ["fused", "pyro"])
def test_kl_weight_is_per_original_row_whatever_the_noise_copies(toy, svi, monkeypatch):
    """Noisy copies (aug_copies) are not new evidence: the training loss per row is the
    batch's mean NLL + KL / N with N the ORIGINAL training rows, with or without copies.
    By hand: with ce_weight 0 and no penalty there is no data term, and with lr 1e-12 the
    guide stays at its start, so an epoch's training loss is the closed-form KL / N."""
    from pyro.infer import TraceMeanField_ELBO

    from hibridge.models import bayesian

    # Pyro's path with the closed-form KL (its default Trace_ELBO estimates it by sampling)
    monkeypatch.setattr(bayesian, "ELBO_CLASS", TraceMeanField_ELBO)
    X, y = toy
    base = {"hidden_units": 4, "max_epochs": 1, "patience": 1, "batch_size": 32, "lr": 1e-12,
            "ce_weight": 0.0, "lambda_h": 0.0, "aug_noise": 0.05, "svi": svi,
            "prior_std_weight": 2.0, "prior_std_bias": 0.5}
    per_row = {}
    for copies in (0, 2):
        m = BayesianModel("flat", {**base, "aug_copies": copies}, seed=0).fit(X, y)
        kl = 0.0
        for name, loc in m.loc_.items():
            sd_p = 2.0 if name.endswith(".weight") else 0.5
            sd_q = torch.nn.functional.softplus(m.rho_[name]).double()
            kl += float((torch.log(sd_p / sd_q) + (sd_q ** 2 + loc.double() ** 2)
                         / (2 * sd_p ** 2) - 0.5).sum())
        assert m.n_train_ == 192  # the 80 % of 240 rows the split keeps, copies or not
        assert m.history_.train_loss[0] == pytest.approx(kl / m.n_train_, rel=1e-4)
        per_row[copies] = m.history_.train_loss[0]
    # the same KL weight: the copies do not weaken the prior (it was KL / (3 N) with 2)
    assert per_row[2] == pytest.approx(per_row[0], rel=1e-4)


def test_row_noise_of_equal_rows_is_drawn_once_and_equals_each_rows_own_draws():
    """The local sampler's per-row noise: equal rows share one generator (drawn once), and
    every row gets exactly the draws it gets alone."""
    from hibridge.models.predictive import _RowNoise

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 158)).astype(np.float32)
    X = torch.as_tensor(np.stack([a, b, a, a, b]))
    noise = _RowNoise(X, 7, 12345)
    assert len(noise.gens) == 2
    draws = [noise(5), noise(4)]
    for i, row in enumerate(X):
        alone = _RowNoise(row[None], 7, 12345)
        for d, k in zip(draws, (5, 4), strict=True):
            torch.testing.assert_close(d[:, i], alone(k)[:, 0], rtol=0, atol=0)


def test_heads_are_the_conditionals_of_the_predictive_joint():
    # two weight draws of a two-level tree SPEAK -> (A: a1, a2 | b): draw 1 reaches A with 0.9
    # and then picks a1 with 0.8, draw 2 reaches A with 0.1 and picks a1 with 0.2. The joint
    # is p(a1) = (0.72 + 0.02) / 2 = 0.37, p(A) = 0.5, so p(a1 | A) = 0.74: the mean of the
    # conditionals (0.5) is not the joint's; the head's MI is that of the draws weighted by
    # how likely each reaches A (0.9 : 0.1), H(0.74) - (0.9 H(0.8) + 0.1 H(0.2))
    from hibridge.evaluation.metrics import joint_head_proba
    from hibridge.models.base import entropy
    from hibridge.taxonomy import Hierarchy

    h = Hierarchy("two-level", {"SPEAK": {"A": {"a1": "a1", "a2": "a2"}, "b": "b"}},
                  ("a1", "a2", "b"))
    model = BayesianModel(h, {"hidden_units": 4})
    logit = lambda q: np.log([q, 1 - q])  # noqa: E731
    logits = {"SPEAK": torch.tensor(np.stack([logit(0.9), logit(0.1)])[:, None, :],
                                    dtype=torch.float32),
              "A": torch.tensor(np.stack([logit(0.8), logit(0.2)])[:, None, :],
                                dtype=torch.float32)}
    proba, ent, mi, mean, h_mean, mi_heads = model._chunk_stats(logits)
    np.testing.assert_allclose(proba, [[0.37, 0.13, 0.5]], atol=1e-6)
    j = model._path.heads.index("A")
    lo = model._path.offsets["A"]
    np.testing.assert_allclose(mean[0, lo:lo + 2], [0.74, 0.26], atol=1e-6)
    np.testing.assert_allclose(mean[0, lo:lo + 2], joint_head_proba(proba, h)["A"][0], atol=1e-6)
    np.testing.assert_allclose(h_mean[0, j], entropy(np.array([0.74, 0.26])), atol=1e-6)
    want = entropy(np.array([0.74, 0.26])) - entropy(np.array([0.8, 0.2]))
    np.testing.assert_allclose(mi_heads[0, j], want, atol=1e-6)
    # the root is reached by every draw: its head is the plain mean, its MI the usual one
    r = model._path.heads.index("SPEAK")
    np.testing.assert_allclose(mean[0, :2], [0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(mi_heads[0, r], np.log(2) - entropy(np.array([0.9, 0.1])),
                               atol=1e-6)


def test_fitted_heads_agree_with_the_joint(fitted, toy):
    from hibridge.evaluation.metrics import joint_head_proba

    model = fitted["addressee-first"]
    pr = model.predict(toy[0][:40], n_samples=30)
    want = joint_head_proba(pr.proba, model.hierarchy)
    for head in model.hierarchy.internal_nodes:
        np.testing.assert_allclose(pr.head_proba[head], want[head], atol=1e-6)
        assert np.all(pr.head_mutual_information[head] <= pr.head_entropy[head] + 1e-9)
