"""Bundles: train on a dataset, save one directory, reload identically, refuse damage."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hibridge.errors import BundleError, ConfigError
from hibridge.features import FEATURE_NAMES, decision_points
from hibridge.models.bundle import load_bundle, train_bundle
from hibridge.simulation import simulate
from hibridge.taxonomy import JOINT_CLASSES, builtin_hierarchy

QUICK = {"gate": {"max_epochs": 3, "aug_copies": 1},
         "behaviour": {"max_epochs": 3, "aug_copies": 1}}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    ds, _ = simulate("mall", 12, seed=4)
    b = train_bundle(ds, "dialogue-act-first", "deterministic", QUICK, seed=1)
    d = tmp_path_factory.mktemp("bundles") / "b"
    b.save(d)
    return ds, b, d


def test_bundle_contents(trained):
    ds, b, d = trained
    assert sorted(p.name for p in d.iterdir()) == ["bundle.json", "gate", "model"]
    assert sorted(p.name for p in (d / "model").iterdir()) == ["engine", "estimator.json"]
    cfg = json.loads((d / "bundle.json").read_text())
    assert cfg["format"] == "hibridge-bundle/2"
    assert cfg["preset"] == "ours"
    assert cfg["structure"] == "dialogue-act-first" and cfg["inference"] == "deterministic"
    assert cfg["feature_names"] == list(FEATURE_NAMES) and cfg["classes"] == list(JOINT_CLASSES)
    dp = decision_points(ds)
    td = cfg["training_data"]
    assert td["decision_points"] == len(dp) and td["conversations"] == 12
    assert td["behaviour_points"] == int(dp.behaviour_mask.sum())
    assert sum(td["class_counts"].values()) == td["behaviour_points"]
    assert cfg["params"]["behaviour"]["max_epochs"] == 3
    from hibridge.models.params import preset_params
    ours = preset_params("ours", "behaviour", "dialogue-act-first", "deterministic")
    assert cfg["params"]["behaviour"]["hidden_units"] == ours["hidden_units"]  # preset kept
    assert cfg["validation"]["model"]["history"]["epochs_run"] == 3
    # the early-stopping split is grouped by conversation (no conversation on both sides)
    assert cfg["validation"]["model"]["unit"] == "conversation"
    # 5 members (preset ours), each held out on its own fold: every point predicted once
    assert cfg["validation"]["model"]["members"] == 5
    assert cfg["validation"]["model"]["rows"] == td["behaviour_points"]


def test_reloaded_bundle_predicts_identically(trained):
    ds, b, d = trained
    X = decision_points(ds).X
    before = b.predict(X)
    back = load_bundle(d)
    after = back.predict(X)
    np.testing.assert_array_equal(before.p_speak, after.p_speak)
    np.testing.assert_array_equal(before.behaviour.proba, after.behaviour.proba)
    np.testing.assert_array_equal(before.behaviour.entropy, after.behaviour.entropy)
    assert back.gate.threshold == b.gate.threshold
    assert back.hierarchy.name == "dialogue-act-first" and back.directory == d


def _copy(d, tmp_path, name="c"):
    c = tmp_path / name
    shutil.copytree(d, c)
    return c


def test_surrogates_folder_does_not_break_loading(trained, tmp_path):
    _, _, d = trained
    c = _copy(d, tmp_path)
    (c / "surrogates").mkdir()
    (c / "surrogates" / "tree.json").write_text("{}")
    load_bundle(c)


@pytest.mark.parametrize("damage, message", [
    ("edit_bundle", "was modified: checksum mismatch for bundle.json"),
    ("edit_model_json", "checksum mismatch for model/estimator.json"),
    ("truncate_weights", "modified or truncated: checksum mismatch for engine/weights.safetensors"),
    ("missing_estimator", "estimator.json is missing"),
    ("newer_format", "written by a newer format"),
    ("not_json", "bundle.json is damaged"),
])
def test_damaged_bundles_rejected(trained, tmp_path, damage, message):
    _, _, d = trained
    c = _copy(d, tmp_path)
    doc = json.loads((c / "bundle.json").read_text())
    if damage == "edit_bundle":
        doc["structure"] = "flat"
        (c / "bundle.json").write_text(json.dumps(doc))
    elif damage == "edit_model_json":
        m = json.loads((c / "model" / "estimator.json").read_text())
        m["config"]["params"]["dropout"] = 0.1
        (c / "model" / "estimator.json").write_text(json.dumps(m))
    elif damage == "truncate_weights":
        w = c / "gate" / "engine" / "weights.safetensors"
        w.write_bytes(w.read_bytes()[:100])
    elif damage == "missing_estimator":
        (c / "gate" / "estimator.json").unlink()
    elif damage == "newer_format":
        doc["format"] = "hibridge-bundle/3"
        (c / "bundle.json").write_text(json.dumps(doc))
    elif damage == "not_json":
        (c / "bundle.json").write_text(json.dumps(doc)[:50])
    with pytest.raises(BundleError, match=message) as e:
        load_bundle(c)
    if damage in ("edit_bundle", "edit_model_json", "truncate_weights", "missing_estimator"):
        # a damaged file (also a member's, found by its own checks) says what to do
        assert str(e.value).endswith(
            f"; restore the bundle from a copy, or train it again with `hibridge train DATA "
            f"--out {c} --force` (and the options it was trained with)")


def test_foreign_and_model_dirs_rejected(trained, tmp_path):
    _, _, d = trained
    f = tmp_path / "foreign"
    f.mkdir()
    (f / "x.txt").write_text("x")
    with pytest.raises(BundleError, match="is not a hibridge bundle directory: bundle.json is "
                       "missing"):
        load_bundle(f)
    with pytest.raises(BundleError, match="is a single model directory, not a bundle"):
        load_bundle(d / "model")
    with pytest.raises(BundleError, match="does not exist"):
        load_bundle(tmp_path / "nope")


def test_train_bundle_errors():
    ds, _ = simulate("mall", 12, seed=4)
    with pytest.raises(ConfigError, match="unknown structure 'tree'"):
        train_bundle(ds, "tree")
    with pytest.raises(ConfigError, match="unknown hyperparameter .hidden."):
        train_bundle(ds, "flat", params={"hidden": 3})
    from hibridge.taxonomy import participant_hierarchy
    with pytest.raises(ConfigError, match="must have the 10 joint classes"):
        train_bundle(ds, participant_hierarchy())


def test_a_bundle_over_a_hierarchy_listing_its_leaves_in_another_order(tmp_path):
    """The bundle records the hierarchy in the order of its model's columns, and each
    column is the product of the heads along the path of the class it names, reloaded too."""
    from hibridge.taxonomy import LEAVES, Hierarchy, joint_class

    ds, _ = simulate("mall", 8, seed=5)
    spec = {"SPEAK": {a: {leaf: joint_class(leaf, a) for leaf in LEAVES}
                      for a in ("INDIVIDUAL", "ALL")}}
    params = {"gate": {"max_epochs": 2, "aug_copies": 0},
              "behaviour": {"max_epochs": 2, "aug_copies": 0, "n_members": 1,
                            "tail_keep": 0, "prior_mix": False, "linear_mix": False}}
    b = train_bundle(ds, Hierarchy.from_spec("addr2", spec), params=params, seed=0)
    assert b.config["hierarchy"]["classes"] == b.config["classes"] == list(JOINT_CLASSES)
    b.save(tmp_path / "b")
    back = load_bundle(tmp_path / "b")
    assert back.hierarchy.classes == JOINT_CLASSES
    pred = back.predict(decision_points(ds).X[:30]).behaviour
    for col, c in enumerate(back.classes):
        along = np.prod([pred.head_proba[h][:, k] for h, k in back.hierarchy.decisions(c)],
                        axis=0)
        np.testing.assert_allclose(pred.proba[:, col], along, atol=1e-6, err_msg=c)


def test_a_bundle_saved_with_sorted_keys_loads_and_predicts_the_same(tmp_path):
    """Bundles before round 20 wrote estimator.json with sorted keys, so the saved structure
    lists a head's children by name (Acknowledgement, Answer, Follow-up) where the engine
    was trained with Follow-up before Answer. Such a bundle loads (the checksum is of the
    sorted form either way) and predicts what the engine was trained to, every head named
    as trained."""
    from hibridge.estimators.base import ESTIMATOR_FILE
    from hibridge.models.persistence import sha256_file

    ds, _ = simulate("mall", 8, seed=5)
    params = {"gate": {"max_epochs": 2, "aug_copies": 0},
              "behaviour": {"max_epochs": 2, "aug_copies": 0, "n_members": 1}}
    b = train_bundle(ds, builtin_hierarchy("addressee-first"), params=params, seed=0)
    b.save(tmp_path / "b")
    X = decision_points(ds).X[:30]
    fresh = load_bundle(tmp_path / "b").predict(X).behaviour
    f = tmp_path / "b" / "model" / ESTIMATOR_FILE
    doc = json.loads(f.read_text())
    f.write_text(json.dumps(doc, indent=2, sort_keys=True, allow_nan=True) + "\n")
    manifest = tmp_path / "b" / "bundle.json"  # as that version wrote its file checksum
    m = json.loads(manifest.read_text())
    m["files"]["model/estimator.json"] = sha256_file(f)
    manifest.write_text(json.dumps(m, indent=2, sort_keys=True) + "\n")
    kids = doc["config"]["params"]["structure"]["hierarchy"]["spec"]["SPEAK"]["ALL"][
        "RESPONSIVE"]
    assert list(json.loads(f.read_text())["config"]["params"]["structure"]["hierarchy"][
        "spec"]["SPEAK"]["ALL"]["RESPONSIVE"]) == sorted(kids) != list(kids)
    old = load_bundle(tmp_path / "b")
    assert old.model.hierarchy.nodes["ALL/RESPONSIVE"].children == (
        "ALL/RESPONSIVE/Acknowledgement", "ALL/RESPONSIVE/Follow-up", "ALL/RESPONSIVE/Answer")
    pred = old.predict(X).behaviour
    np.testing.assert_array_equal(pred.proba, fresh.proba)
    assert pred.head_proba.keys() == fresh.head_proba.keys()
    for h in fresh.head_proba:
        np.testing.assert_array_equal(pred.head_proba[h], fresh.head_proba[h])


def test_bayesian_bundle_round_trip(tmp_path):
    ds, _ = simulate("mall", 8, seed=5)
    params = {"gate": {"max_epochs": 2, "aug_copies": 0},
              "behaviour": {"max_epochs": 2, "aug_copies": 0, "predictive_samples": 20}}
    b = train_bundle(ds, "flat", "bayesian", params, seed=0)
    b.save(tmp_path / "bb")
    back = load_bundle(tmp_path / "bb")
    assert back.config["inference"] == "bayesian"
    X = decision_points(ds).X
    before, after = b.predict(X).behaviour, back.predict(X).behaviour
    np.testing.assert_array_equal(before.proba, after.proba)
    np.testing.assert_array_equal(before.mutual_information, after.mutual_information)
    assert (after.mutual_information > 0).all()


def test_reloaded_tensors_sit_in_aligned_memory(trained):
    """safetensors returns tensors at their file offsets; the loader copies them so the BLAS
    kernels take the same path as for the trained model (a reloaded gate differed in the 8th
    digit on an AMD EPYC before)."""
    from hibridge.models.persistence import load_model_dir

    _, _, d = trained
    model_dirs = sorted(p.parent for p in d.rglob("weights.safetensors"))
    assert model_dirs
    for m in model_dirs:
        _, _, tensors = load_model_dir(m, ("deterministic", "gate", "bayesian"))
        assert all(t.data_ptr() % 64 == 0 for t in tensors.values()), m
