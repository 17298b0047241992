"""``hibridge train`` / ``hibridge predict`` end to end on a small simulated file."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from hibridge.cli import main
from hibridge.data.io import write_dataset
from hibridge.features import decision_points
from hibridge.models.bundle import load_bundle
from hibridge.simulation import simulate
from hibridge.taxonomy import JOINT_CLASSES


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    ds, _ = simulate("mall", 10, seed=8)
    p = tmp_path_factory.mktemp("cli") / "mall.csv"
    write_dataset(ds, p)
    return ds, p


def test_train_then_predict(data_file, tmp_path, capsys):
    ds, csv_path = data_file
    params = tmp_path / "p.yaml"
    params.write_text("gate:\n  max_epochs: 2\nbehaviour:\n  aug_copies: 0\n")
    out = tmp_path / "bundle"
    rc = main(["train", str(csv_path), "--structure", "addressee-first", "--params",
               str(params), "--set", "max_epochs=2", "--seed", "3", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "trained addressee-first-deterministic + speak gate" in text
    assert "gate:  2 epochs" in text and "model: 2 epochs" in text
    assert f"saved bundle to {out}" in text
    assert (out / "bundle.json").is_file()

    pred = tmp_path / "pred.csv"
    assert main(["predict", str(out), str(csv_path), "--out", str(pred)]) == 0
    with open(pred, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header == (["conversation_id", "after_turn", "speak", "behaviour", "p_speak"]
                      + [f"p_{c}" for c in JOINT_CLASSES] + ["entropy", "mutual_information"])
    dp = decision_points(ds)
    assert len(rows) - 1 == len(dp)
    body = rows[1:]
    assert [r[3] for r in body] == [dp.behaviour_label(i) for i in range(len(dp))]
    P = np.array([[float(v) for v in r[5:15]] for r in body])
    np.testing.assert_allclose(P.sum(1), 1.0, atol=1e-9)
    # deterministic: the ensemble members' disagreement only (no weight posterior)
    assert all(float(r[16]) >= 0.0 for r in body)
    # every number is the saved bundle's own prediction of its point (repr: an exact round
    # trip), each in its own column
    want = load_bundle(out).predict(dp.X)
    np.testing.assert_array_equal([float(r[4]) for r in body], want.p_speak)
    np.testing.assert_array_equal(P, want.behaviour.proba)
    np.testing.assert_array_equal([float(r[15]) for r in body], want.behaviour.entropy)
    np.testing.assert_array_equal([float(r[16]) for r in body],
                                  want.behaviour.mutual_information)
    assert [r[2] for r in body] == [str(int(s)) for s in dp.speak]
    capsys.readouterr()

    assert main(["predict", str(out), str(csv_path), "--limit", "2"]) == 0
    shown = capsys.readouterr().out
    assert "top-3 behaviours" in shown and "more decision points" in shown


def test_cli_errors(data_file, tmp_path, capsys):
    _, csv_path = data_file
    assert main(["train", str(csv_path), "--set", "hidden=3", "--out", str(tmp_path / "b")]) == 1
    assert "unknown hyperparameter 'hidden'" in capsys.readouterr().err
    assert main(["train", str(csv_path), "--structure", "tree", "--out",
                 str(tmp_path / "b")]) == 1
    assert "unknown structure 'tree'" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    assert main(["predict", str(tmp_path), str(csv_path)]) == 1
    assert "is not a hibridge bundle directory" in capsys.readouterr().err
    # a tune file of another model trained the defaults without a word
    tuned = tmp_path / "best.yaml"
    tuned.write_text("flat-bayesian:\n  hidden_units: 25\n")
    assert main(["train", str(csv_path), "--params", str(tuned), "--out",
                 str(tmp_path / "b")]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert (f"{tuned}: its section (flat-bayesian) applies to none of what this runs "
            "(addressee-first-deterministic, gate); flat-bayesian is what `train --structure "
            "flat --bayesian` trains") in err, err
    assert main(["evaluate", str(csv_path), "--params", str(tuned), "--inference",
                 "deterministic", "--out", str(tmp_path / "r")]) == 1
    assert f"{tuned}: its section (flat-bayesian) applies to none of what this runs (" in \
        capsys.readouterr().err
    gillet = tmp_path / "gillet.yaml"  # what `tune --model gillet` writes
    gillet.write_text("gillet:\n  noise: 0.2\n")
    assert main(["train", str(csv_path), "--params", str(gillet), "--out",
                 str(tmp_path / "b")]) == 1
    assert "gillet is a baseline: `evaluate --baselines gillet` runs it" in \
        " ".join(capsys.readouterr().err.split())
    assert not (tmp_path / "b").exists() and not (tmp_path / "r").exists()


def test_the_training_summary_numbers_epochs_from_one_and_says_what_was_kept() -> None:
    from hibridge.commands.models import _epochs

    assert _epochs({"epochs_run": 100, "best_epoch": 61, "stopped_early": False}) == \
        "100 epochs (validation loss lowest at epoch 62)"
    assert _epochs({"epochs_run": 27, "best_epoch": 6, "stopped_early": True}) == \
        "27 epochs (validation loss lowest at epoch 7, stopped early and kept that epoch)"
    assert _epochs({}) == "? epochs"
