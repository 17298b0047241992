"""Model directories: safetensors + checksummed JSON; damaged or foreign dirs are refused."""

from __future__ import annotations

import json

import pytest
import torch

from hibridge.errors import BundleError
from hibridge.models.persistence import load_model_dir, save_model_dir


def _save(d):
    t = {"a.weight": torch.arange(6, dtype=torch.float32).reshape(2, 3), "b": torch.ones(2)}
    save_model_dir(d, "deterministic", {"hidden_units": 3}, t)
    return t


def test_round_trip(tmp_path):
    t = _save(tmp_path / "m")
    kind, cfg, back = load_model_dir(tmp_path / "m", "deterministic")
    assert kind == "deterministic" and cfg == {"hidden_units": 3}
    assert all(torch.equal(t[k], back[k]) for k in t)
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == [
        "model.json", "weights.safetensors"]
    _save(tmp_path / "m")                      # overwriting a model dir is fine
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_rejections(tmp_path):
    d = tmp_path / "m"
    _save(d)
    with pytest.raises(BundleError, match="holds a 'deterministic' model, expected gate"):
        load_model_dir(d, "gate")
    w = d / "weights.safetensors"
    w.write_bytes(w.read_bytes()[:-8])
    with pytest.raises(BundleError, match="modified or truncated: checksum mismatch for "
                       "weights.safetensors"):
        load_model_dir(d)
    _save(d)
    doc = json.loads((d / "model.json").read_text())
    doc["config"]["hidden_units"] = 4
    (d / "model.json").write_text(json.dumps(doc))
    with pytest.raises(BundleError, match="checksum mismatch for the config"):
        load_model_dir(d)
    doc["format"] = "hibridge-model/9"
    (d / "model.json").write_text(json.dumps(doc))
    with pytest.raises(BundleError, match="written by a newer format"):
        load_model_dir(d)
    (d / "model.json").write_text("{not json")
    with pytest.raises(BundleError, match="damaged"):
        load_model_dir(d)
    _save(d)
    (d / "weights.safetensors").unlink()
    with pytest.raises(BundleError, match="weights.safetensors is missing"):
        load_model_dir(d)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("hi")
    with pytest.raises(BundleError, match="is not a hibridge model directory"):
        load_model_dir(foreign)
    with pytest.raises(BundleError, match="refusing to overwrite"):
        _save(foreign)
    assert (foreign / "notes.txt").read_text() == "hi"
