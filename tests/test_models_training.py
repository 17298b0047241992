"""Shared training utilities: augmentation, stratified split, class weights, batches, stopping."""

from __future__ import annotations

import numpy as np
import torch

from hibridge.features import FEATURE_INDEX, N_FEATURES, NUMERIC_FEATURES
from hibridge.models.training import (
    EarlyStopping,
    augment,
    bounded_threads,
    class_weights,
    minibatches,
    noise_mask,
    prepare_data,
    run_epochs,
    seed_everything,
    stratified_split,
)


def _rows(n=5):
    X = np.zeros((n, N_FEATURES), dtype=np.float32)
    X[:, FEATURE_INDEX["seq_chunk_present_5"]] = 1.0  # only the newest position present
    X[:, FEATURE_INDEX["seq_chunk_speaker_5_part_1"]] = 1.0
    return X


def test_augment_only_numeric_cells_of_present_positions():
    X = _rows()
    y = np.arange(5)
    Xa, ya = augment(X, y, 3, 0.5, noise_mask(X), np.random.default_rng(0))
    assert Xa.shape == (20, N_FEATURES) and list(ya) == list(y) * 4
    np.testing.assert_array_equal(Xa[:5], X)                       # originals kept first
    changed = np.flatnonzero((Xa[5:] != np.tile(X, (3, 1))).any(axis=0))
    names = {n for n in NUMERIC_FEATURES
             if not n.startswith("seq_chunk_") or n.endswith("_5")}
    assert {list(FEATURE_INDEX)[c] for c in changed} == names      # 20 graph + 2 window cols
    # one-hots and padding untouched
    assert (Xa[:, FEATURE_INDEX["seq_chunk_duration_0"]] == 0).all()
    assert set(np.unique(Xa[:, FEATURE_INDEX["seq_chunk_speaker_5_part_1"]])) == {1.0}
    noise = Xa[5:, FEATURE_INDEX["global_out_degree_1"]]
    assert 0.3 < noise.std() < 0.7
    same, _ = augment(X, y, 0, 0.5, noise_mask(X), np.random.default_rng(0))
    assert same is X


def test_stratified_split():
    y = np.array([0] * 10 + [1] * 5 + [2])
    tr, va = stratified_split(y, 0.2, seed=3)
    assert sorted(np.concatenate([tr, va])) == list(range(16))
    assert np.bincount(y[va], minlength=3).tolist() == [2, 1, 0]   # singleton stays in train
    tr2, va2 = stratified_split(y, 0.2, seed=3)
    assert (va == va2).all()


def test_class_weights_balanced_and_capped():
    y = np.array([0] * 6 + [1] * 2 + [2] * 1)
    w = class_weights(y, 4, max_weight=2.0)
    # n / (K n_c) with K = 3 present classes: 9/18, 9/6, 9/3 -> capped at 2; absent -> 1
    np.testing.assert_allclose(w, [0.5, 1.5, 2.0, 1.0])


def test_minibatches_cover_epoch_and_merge_singletons():
    g = torch.Generator().manual_seed(0)
    batches = list(minibatches(129, 64, g))
    assert [len(b) for b in batches] == [64, 65]
    assert sorted(torch.cat(batches).tolist()) == list(range(129))
    assert [len(b) for b in minibatches(1, 64, g)] == [1]


def test_early_stopping_restores_best():
    losses = [5.0, 3.0, 4.0, 4.0, 4.0, 1.0]
    w = {"w": torch.zeros(1)}

    def train(epoch):
        w["w"].fill_(epoch)
        return 0.0

    it = iter(losses)
    hist = run_epochs(train, lambda: next(it), lambda: w, lambda s: w.update(s),
                      max_epochs=6, patience=3)
    assert hist.stopped_early and hist.epochs_run == 5
    assert hist.best_epoch == 1 and hist.best_val_loss == 3.0
    assert w["w"].item() == 1.0
    es = EarlyStopping(2)
    assert [es.step(0, 1.0, w), es.step(1, 1.0, w), es.step(2, 0.5, w), es.step(3, 0.6, w),
            es.step(4, 0.7, w)] == [False, False, False, False, True]


def test_seed_everything_reproducible():
    seed_everything(7)
    a = torch.rand(3), np.random.rand(3)
    g = seed_everything(7)
    b = torch.rand(3), np.random.rand(3)
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert torch.equal(torch.rand(2, generator=g), torch.rand(2, generator=seed_everything(7)))


def test_prepare_data_splits_then_augments():
    X = _rows(20)
    y = np.array([0] * 10 + [1] * 10)
    d = prepare_data(X, y, None, None, {"val_fraction": 0.2, "aug_copies": 2,
                                         "aug_noise": 0.1}, seed=0)
    assert d.n_train_original == 16 and len(d.X_train) == 48 and len(d.X_val) == 4
    assert d.X_train.dtype == torch.float32 and d.y_val.dtype == torch.int64
    assert np.bincount(d.y_val.numpy()).tolist() == [2, 2]


def test_single_thread_restores_thread_count():
    before = torch.get_num_threads()
    with bounded_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_views_follow_the_split_and_one_is_drawn_per_row_and_epoch():
    X = _rows(20)
    X[:, 0] = np.arange(20)
    y = np.array([0] * 10 + [1] * 10)
    views = np.stack([X, X + 1000.0])              # view 1 = the row shifted by 1000
    d = prepare_data(X, y, None, None, {"val_fraction": 0.2}, seed=0, views=views)
    assert d.views is not None and tuple(d.views.shape) == (2, 16, N_FEATURES)
    # the views were split with the rows: view 0 is the training part itself
    np.testing.assert_array_equal(d.views[0].numpy(), d.X_train.numpy())
    gen = torch.Generator().manual_seed(0)
    seen = np.zeros((16, 2), dtype=bool)
    for _ in range(20):
        rows = d.epoch_rows(gen).numpy()
        shifted = rows[:, 0] >= 1000.0
        # every row is its own (row order kept), in one of its views
        np.testing.assert_array_equal(rows[:, 0] - 1000.0 * shifted, d.X_train[:, 0].numpy())
        seen[np.arange(16), shifted.astype(int)] = True
    assert seen.all()                              # over 20 epochs each row met both views
    no_views = prepare_data(X, y, None, None, {"val_fraction": 0.2}, seed=0)
    assert no_views.epoch_rows(gen) is no_views.X_train


def test_views_refuse_bad_shapes_and_get_the_same_noisy_copies():
    import pytest

    from hibridge.errors import DataError

    X, y = _rows(10), np.array([0, 1] * 5)
    X[:, FEATURE_INDEX["seq_chunk_duration_5"]] = np.arange(10)
    with pytest.raises(DataError, match=r"views \(2, 9, 158\) do not match X \(10, 158\)"):
        prepare_data(X, y, X, y, {}, seed=0, views=np.zeros((2, 9, N_FEATURES)))
    shifted = X.copy()
    shifted[:, 0] += 5.0                      # a column the noise never touches
    d = prepare_data(X, y, X, y, {"aug_copies": 2, "aug_noise": 0.1}, seed=0,
                     views=np.stack([X, shifted]))
    assert tuple(d.views.shape) == (2, 30, N_FEATURES)
    np.testing.assert_array_equal(d.views[0].numpy(), d.X_train.numpy())
    # view 1 = view 0 shifted, noise and all: the copies line up row for row
    diff = d.views[1].numpy() - d.views[0].numpy()
    np.testing.assert_allclose(diff[:, 0], 5.0)
    np.testing.assert_allclose(np.delete(diff, 0, axis=1), 0.0)
    c = FEATURE_INDEX["seq_chunk_duration_5"]
    assert not np.allclose(d.X_train[10:, c].numpy(), np.tile(np.arange(10), 2))  # noisy
