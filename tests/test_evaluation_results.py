"""Results container, folds.csv, predictions.npz and checkpoints: round trips and errors."""

from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest

from hibridge.errors import ConfigError, DataError
from hibridge.evaluation.results import (
    CheckpointEntry,
    Checkpoints,
    Predictions,
    Results,
    folds_csv_text,
    load_predictions,
    load_results,
    read_folds_csv,
    save_results,
)


def _results() -> Results:
    r = Results(settings={"folds": 3, "split": "conversation", "seed": 0},
                dataset={"conversations": 12, "decision_points": 300})
    r.add("flat-bayesian", 0, {"hit@1": 0.5, "hit@3": 0.75, "ece": 0.1})
    r.add("flat-bayesian", 1, {"hit@1": 0.6, "hit@3": 0.8, "ece": float("nan")})
    r.add("flat-bayesian", 2, {"hit@1": 0.1 + 0.2, "hit@3": 0.9, "ece": 0.3})
    r.add("gate", 0, {"roc_auc": 0.8})
    r.deviations_from_paper = ["conversation-grouped folds (paper: turn)"]
    r.timings = {"total_seconds": 12.5}
    return r


def test_summary_mean_and_sample_sd():
    s = _results().summary()
    assert s["flat-bayesian"]["hit@1"]["mean"] == pytest.approx((0.5 + 0.6 + 0.3) / 3)
    assert s["flat-bayesian"]["hit@1"]["sd"] == pytest.approx(np.std([0.5, 0.6, 0.3], ddof=1))
    assert s["flat-bayesian"]["ece"]["n"] == 2  # NaN fold ignored
    assert s["gate"]["roc_auc"]["n"] == 1 and math.isnan(s["gate"]["roc_auc"]["sd"])


def test_results_dir_round_trip(tmp_path):
    r = _results()
    written = save_results(r, tmp_path)
    assert {p.name for p in written} == {"results.json", "folds.csv"}
    json.loads((tmp_path / "results.json").read_text())  # strict JSON (no NaN)
    assert "NaN" not in (tmp_path / "results.json").read_text()
    back = load_results(tmp_path)
    assert back.per_fold["flat-bayesian"]["hit@1"][2] == 0.1 + 0.2  # exact float
    assert math.isnan(back.per_fold["flat-bayesian"]["ece"][1])
    assert math.isnan(back.values("gate", "roc_auc")[2])  # missing fold -> NaN
    assert back.deviations_from_paper == r.deviations_from_paper
    assert back.settings == r.settings and back.timings == r.timings
    rows = read_folds_csv(tmp_path / "folds.csv")
    assert rows[:3] == [("flat-bayesian", 0, "hit@1", 0.5), ("flat-bayesian", 1, "hit@1", 0.6),
                        ("flat-bayesian", 2, "hit@1", 0.1 + 0.2)]
    assert (tmp_path / "folds.csv").read_text().splitlines()[0] == "model,fold,metric,value"
    assert len(rows) == 10


def test_folds_csv_errors_name_file_and_line(tmp_path):
    p = tmp_path / "folds.csv"
    p.write_text("model,fold,metric,value\nflat-bayesian,0,hit@1,0.5\nflat,x,hit@1,0.3\n"
                 "gate,1,roc_auc\n")
    with pytest.raises(DataError) as e:
        read_folds_csv(p)
    msg = str(e.value)
    assert f"{p}:3: fold must be an integer" in msg
    assert f"{p}:4: expected 4 fields, got 3" in msg
    p.write_text("a,b\n")
    with pytest.raises(DataError, match=":1: header must be model,fold,metric,value"):
        read_folds_csv(p)
    assert folds_csv_text([("m", 0, "hit@1", float("nan"))]).splitlines()[1] == "m,0,hit@1,"


def test_folds_csv_is_read_strictly_with_physical_line_numbers(tmp_path):
    p = tmp_path / "folds.csv"
    # a quoted model name over two lines: the bad row after it is on line 4, not record 3
    p.write_text('model,fold,metric,value\n"flat\nbayesian",0,hit@1,0.5\nm,x,hit@1,1\n')
    with pytest.raises(DataError) as e:
        read_folds_csv(p)
    assert [str(x) for x in e.value.problems] == [
        f"{p}:4: fold must be an integer and value a number, got 'x', '1'"]
    # over the csv module's field limit: a problem on its line, not a csv.Error
    p.write_text("model,fold,metric,value\n" + "m" * 140_000 + ",0,hit@1,0.5\n")
    with pytest.raises(DataError, match=":2: malformed CSV: field larger than field limit"):
        read_folds_csv(p)
    p.write_text('model,fold,metric,value\n"m"x,0,hit@1,0.5\n')
    with pytest.raises(DataError, match=":2: stray '\"' after a closed quoted field"):
        read_folds_csv(p)


def test_load_results_errors(tmp_path):
    with pytest.raises(DataError, match="no such results directory"):
        load_results(tmp_path / "nope")
    with pytest.raises(DataError, match="results.json: missing"):
        load_results(tmp_path)
    (tmp_path / "results.json").write_text("{\n  bad")
    with pytest.raises(DataError, match="results.json:2: invalid JSON"):
        load_results(tmp_path)
    (tmp_path / "results.json").write_text('{"format": 99}')
    with pytest.raises(DataError, match="not a hibridge results file"):
        load_results(tmp_path)


@pytest.mark.parametrize(("key", "value", "should"), [
    ("per_fold", "garbage", "'per_fold' must be a mapping of model -> metric -> per-fold "
                            "numbers, got \"garbage\""),
    ("per_fold", {"gate": "x"}, "'per_fold.gate' must be a mapping of metric -> per-fold "
                                "numbers, got \"x\""),
    ("per_fold", {"gate": {"roc_auc": ["a"]}},
     "'per_fold.gate.roc_auc' must be a list of numbers (null for a missing fold), got a list"),
    ("statistics", "garbage", "'statistics' must be a mapping (the statistics report), got "
                              "\"garbage\""),
    ("settings", "garbage", "'settings' must be a mapping of setting -> value, got \"garbage\""),
    ("dataset", 3, "'dataset' must be a mapping of dataset facts, got 3"),
    ("timings", [1], "'timings' must be a mapping of timings, got a list"),
    ("tuned", "garbage", "'tuned' must be a mapping of model -> fold -> tuned values, got "
                         "\"garbage\""),
    # a string is a sequence: the report listed its letters as the deviations
    ("deviations_from_paper", "garbage", "'deviations_from_paper' must be a list of strings, "
                                         "got \"garbage\""),
])
def test_a_damaged_results_file_names_the_key_and_what_to_do(tmp_path, key, value, should):
    save_results(_results(), tmp_path)
    p = tmp_path / "results.json"
    d = json.loads(p.read_text())
    d[key] = value
    p.write_text(json.dumps(d))
    with pytest.raises(DataError) as e:
        load_results(tmp_path)
    assert str(e.value) == (
        f"{p}: malformed results file: {should}"
        f"; recompute it by running the same `hibridge evaluate ... --out {tmp_path}` again "
          f"(finished folds are read from the checkpoints, nothing is retrained)")


def test_a_damaged_summary_or_fold_sizes_change_no_report(tmp_path):
    """Neither is read back: the summary is recomputed from per_fold, the sizes are notes."""
    r = _results()
    save_results(r, tmp_path)
    p = tmp_path / "results.json"
    d = json.loads(p.read_text())
    d["summary"] = d["folds"] = "garbage"
    p.write_text(json.dumps(d))
    back = load_results(tmp_path)
    assert json.dumps(back.summary()) == json.dumps(r.summary())
    assert back.folds == []


def test_predictions_round_trip_without_pickle(tmp_path):
    pred = Predictions.empty([0, 1, 0, 1], [1, 0, 1, 1], [3, -1, 9, -1],
                             np.array(["a", "b", "a", "c"], dtype=object), n_folds=2)
    pred.set_proba("flat-bayesian", np.array([0, 2]), np.eye(10)[[3, 9]])
    pred.set_extra("entropy:flat-bayesian", np.array([0, 2]), np.array([0.1, 0.2]))
    pred.p_speak[:] = [0.9, 0.1, 0.8, 0.4]
    pred.threshold[:] = [0.5, 0.45]
    save_results(_results(), tmp_path, pred)
    with zipfile.ZipFile(tmp_path / "predictions.npz") as z:
        assert "proba/flat-bayesian.npy" in z.namelist()
    with np.load(tmp_path / "predictions.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    back = load_predictions(tmp_path)
    assert back is not None
    assert back.conversation.tolist() == ["a", "b", "a", "c"]
    assert np.array_equal(back.proba["flat-bayesian"][[0, 2]], np.eye(10)[[3, 9]])
    assert np.isnan(back.proba["flat-bayesian"][1]).all()
    assert np.allclose(back.extra["entropy:flat-bayesian"][[0, 2]], [0.1, 0.2])
    assert back.threshold.tolist() == [0.5, 0.45]
    assert back.classes[0] == "Question|ALL"
    (tmp_path / "predictions.npz").write_bytes(b"garbage")
    with pytest.raises(DataError, match="not a readable predictions file"):
        load_predictions(tmp_path)


def test_checkpoints_resume_and_settings_guard(tmp_path):
    settings = {"folds": 2, "seed": 0}
    store = Checkpoints(tmp_path, settings)
    assert not store.done(0, "gate")
    proba = np.array([[0.25, 0.75] + [0.0] * 8, [1 / 3, 2 / 3] + [0.0] * 8])
    store.save(CheckpointEntry("flat-bayesian", 0, {"hit@1": 0.5, "ece": float("nan")},
                               seconds=1.25, rows=np.array([4, 7]),
                               arrays={"proba": proba, "mutual_information": np.array([0.1,
                                                                                       0.2])}))
    store.save(CheckpointEntry("gate", 0, {"roc_auc": 0.7}, rows=np.array([4, 7]),
                               arrays={"p_speak": np.array([0.2, 0.9])}, threshold=0.4))
    again = Checkpoints(tmp_path, settings)  # a resumed run
    e = again.load(0, "flat-bayesian")
    assert e is not None and e.seconds == 1.25 and math.isnan(e.metrics["ece"])
    assert np.array_equal(e.arrays["proba"], proba)  # floats round-trip exactly
    assert e.rows.tolist() == [4, 7]
    assert [x.model for x in again.entries()] == ["flat-bayesian", "gate"]
    pred = Predictions.empty(np.zeros(8, int), np.ones(8, int), np.full(8, -1), ["c"] * 8, 2)
    for entry in again.entries():
        pred.absorb(entry)
    assert pred.p_speak[7] == 0.9 and pred.threshold[0] == 0.4
    assert np.array_equal(pred.proba["flat-bayesian"][4], proba[0])
    assert pred.extra["mutual_information:flat-bayesian"][7] == 0.2
    # a corrupt checkpoint counts as not done (the work is redone)
    again.path(1, "gate").write_text("{truncated")
    assert not again.done(1, "gate")
    with pytest.raises(ConfigError, match="different settings \\(seed\\)"):
        Checkpoints(tmp_path, {"folds": 2, "seed": 1})
    run = tmp_path / "checkpoints" / "run.json"
    kept = run.read_bytes()
    run.write_text('{"format": "x"}')  # no settings at all: refused, not a traceback
    with pytest.raises(ConfigError, match="unreadable run.json"):
        Checkpoints(tmp_path, settings)
    run.write_bytes(kept)
    with pytest.raises(ConfigError, match="model name"):
        again.path(0, "bad/name")


def test_names_agree_with_the_models_package():
    from hibridge.evaluation import names
    from hibridge.models import MODEL_NAMES
    from hibridge.models.params import INFERENCES, model_name

    assert names.INFERENCES == INFERENCES
    assert set(names.PROPOSED) == set(MODEL_NAMES)
    assert names.proposed_name("addressee-first", "bayesian") == model_name("addressee-first",
                                                                            "bayesian")
    assert names.parse_proposed("dialogue-act-first-deterministic") == (
        "dialogue-act-first", "deterministic")
    assert names.parse_proposed("gillet") is None
    assert names.display_name("addressee-first-bayesian") == \
        "Hierarchical Bayesian NN (ADDR\u2192DACT)"
    assert names.order_models(["gate", "flat-bayesian", "gillet", "zzz", "flat-deterministic"]) \
        == ["gillet", "zzz", "flat-deterministic", "flat-bayesian"]

