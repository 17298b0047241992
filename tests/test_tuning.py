"""Optuna tuning (``hibridge.tuning``, ``hibridge tune``): search spaces, the objective (the
evaluation protocol's own per-fold scores), reproducibility, shared journal studies, storage
checks and the CLI. Tiny budgets: 20 simulated conversations, 2-3 folds, 2-3 trials, 3 epochs."""

from __future__ import annotations

import csv
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import optuna
import pytest

from hibridge.baselines.gillet import GilletGNN
from hibridge.cli import main
from hibridge.data.io import write_dataset
from hibridge.errors import ConfigError
from hibridge.features import decision_points
from hibridge.models.params import default_params, load_params, resolve_params
from hibridge.simulation import simulate
from hibridge.taxonomy import split_model_name
from hibridge.tuning import (
    FOLDS_TASK,
    TRAINING_TASK,
    TUNABLE_MODELS,
    TuneSettings,
    check_storage,
    make_objective,
    run_study,
    suggest_params,
    trials_path,
    tuning_data,
    write_outputs,
)

ROOT = Path(__file__).resolve().parents[1]
FAST = {"n_folds": 2, "max_epochs": 3}


@pytest.fixture(scope="module")
def sim():
    ds, _ = simulate("mall", 20, 0)
    return ds, decision_points(ds)


@pytest.fixture(scope="module")
def sim_file(sim, tmp_path_factory):
    p = tmp_path_factory.mktemp("tune") / "mall.csv"
    write_dataset(sim[0], p)
    return p


def _check_accepted(model: str, params: dict) -> None:
    """The params a trial samples are accepted by the model they are for."""
    if model == "gillet":
        GilletGNN(params=params)
    elif model == "gate":
        assert resolve_params("gate", overrides=params).items() >= params.items()
    else:
        s, i = split_model_name(model)
        assert resolve_params("behaviour", s, i, {model: params})[
            "hidden_units"] == params["hidden_units"]


@pytest.mark.parametrize("model", TUNABLE_MODELS)
def test_search_space_samples_valid_params(model):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    seen_layers = set()
    for _ in range(25):
        params = suggest_params(study.ask(), model)
        _check_accepted(model, params)
        seen_layers.add(params.get("hidden_layers", params.get("batch_size")))
    assert len(seen_layers) > 1  # it really searches


def _paper_values(model: str) -> dict:
    """The paper's best values (the defaults) of the keys the search space tunes."""
    if model == "gillet":
        d = GilletGNN.defaults
        out = {k: d[k] for k in ("batch_size", "replications", "noise")}
        for net in ("addressee", "act"):
            for k in ("message", "node", "message2", "node2"):
                out[f"{net}_{k}"] = "-".join(map(str, d[f"{net}_{k}"]))
            for k in ("second_layer", "dropout", "lr"):
                out[f"{net}_{k}"] = d[f"{net}_{k}"]
        return out
    if model == "gate":
        return default_params("gate")
    s, i = split_model_name(model)
    return default_params("behaviour", s, i)


@pytest.mark.parametrize("model", TUNABLE_MODELS)
def test_paper_best_values_lie_in_the_search_space(model):
    paper = _paper_values(model)
    with warnings.catch_warnings():
        # FixedTrial warns when a value is outside a distribution: make that a failure
        warnings.simplefilter("error")
        got = suggest_params(optuna.trial.FixedTrial(paper), model)
    for k, v in got.items():
        want = paper[k]
        if model == "gillet" and isinstance(v, list):
            want = [int(w) for w in want.split("-")]
        assert v == pytest.approx(want), k


def test_search_space_is_the_papers_per_family():
    fam = {m: set(suggest_params(optuna.trial.FixedTrial(_paper_values(m)), m))
           for m in ("gate", "flat-deterministic", "flat-bayesian")}
    # the paper's keys, and the input choices `ours` makes beyond it (renumbering and the
    # turn encoder only for behaviour models: the gate's labels do not ignore who is who, and
    # the gate has no turn encoder)
    ours = {"recency", "participation", "log_seconds", "last_turn"}
    # weight_decay_rows is pinned to 0, not searched: under `ours` (12 for the deterministic
    # behaviour nets) it would replace the weight_decay the trial samples
    assert fam["gate"] == {"hidden_layers", "hidden_units", "dropout", "weight_decay",
                           "weight_decay_rows", "aug_copies", "aug_noise"} | ours
    for m in ("gate", "flat-deterministic"):
        assert suggest_params(optuna.trial.FixedTrial(_paper_values(m)),
                              m)["weight_decay_rows"] == 0.0
    # class_weighted False in the paper: the cap is then not sampled
    assert fam["flat-deterministic"] == fam["gate"] | {"class_weighted", "ce_weight", "lambda_h",
                                                       "aug_permute", "turn_units"}
    assert fam["flat-bayesian"] == {"hidden_layers", "hidden_units", "dropout", "lr",
                                    "prior_std_weight", "prior_std_bias", "aug_copies",
                                    "aug_noise", "ce_weight", "lambda_h", "aug_permute",
                                    "turn_units"} | ours


def test_study_best_file_is_read_by_load_params_and_matches_evaluate(sim, tmp_path):
    ds, dp = sim
    settings = TuneSettings("flat-deterministic", **FAST)
    result = run_study(dp, settings, 2)
    assert len(result.trials) == 2 and result.added == 2
    best, table = write_outputs(result, tmp_path / "best.yaml")
    assert table == tmp_path / "best.trials.csv" == trials_path(best)
    sections = load_params(best)
    # the file: the tuned values, and the epoch cap they were measured under
    assert sections == {"flat-deterministic": {**result.best_params,
                                               "max_epochs": settings.max_epochs}}
    assert "max_epochs" not in result.best_params  # the cap is not a tuned value
    assert result.best_value == max(t.value for t in result.trials)

    rows = list(csv.DictReader(table.open()))
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    for r, t in zip(rows, result.trials, strict=True):
        assert float(r["value"]) == t.value
        assert float(r["value"]) == pytest.approx((float(r["fold_0"]) + float(r["fold_1"])) / 2)
        assert int(r["param_hidden_layers"]) == t.params["hidden_layers"]

    # the trial's value is exactly what `hibridge evaluate` computes with these params
    from hibridge.evaluation.protocol import ProtocolSettings, run_protocol

    proto = ProtocolSettings(structures=("flat",), inferences=("deterministic",), baselines=(),
                             n_folds=2, gate=False,
                             params={"flat-deterministic": sections["flat-deterministic"]})
    res = run_protocol(ds, proto, tmp_path / "eval")
    hits = res.scores()["flat-deterministic"]["hit@1"]
    assert np.mean(hits) == pytest.approx(result.best_value, abs=1e-12)


def test_same_seed_same_trials(sim):
    _, dp = sim
    a = run_study(dp, TuneSettings("gate", **FAST), 3)
    b = run_study(dp, TuneSettings("gate", **FAST), 3)
    c = run_study(dp, TuneSettings("gate", seed=1, **FAST), 3)
    assert [(t.params, t.value) for t in a.trials] == [(t.params, t.value) for t in b.trials]
    assert [t.params for t in a.trials] != [t.params for t in c.trials]


def test_each_fold_is_reported_and_the_pruner_can_stop_a_trial(sim):
    _, dp = sim
    settings = TuneSettings("gate", n_folds=3, max_epochs=2)
    events: list[tuple[str, int, int]] = []
    study = optuna.create_study(direction="maximize",
                                pruner=optuna.pruners.ThresholdPruner(lower=1.5))
    study.optimize(make_objective(tuning_data(dp, settings), settings,
                                  lambda *e: events.append(e)), n_trials=2)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.PRUNED] * 2
    t = study.trials[0]
    assert list(t.intermediate_values) == [0]  # stopped after the first fold
    assert t.intermediate_values[0] == t.user_attrs["fold_scores"][0]
    # the running trial's folds are progress too, starting again at 0 with each trial, and
    # so is each fold's training (here: the first fold's, 2 epochs, then pruned)
    folds = [e for e in events if e[0] == FOLDS_TASK]
    assert folds == [(FOLDS_TASK, 0, 3), (FOLDS_TASK, 1, 3)] * 2
    training = [e for e in events if e[0] == TRAINING_TASK]
    assert training and {e[2] for e in training} == {2} and training[-1][1] == 2
    assert events.index(training[0]) < events.index((FOLDS_TASK, 1, 3))

    study = optuna.create_study(direction="maximize")
    study.optimize(make_objective(tuning_data(dp, settings), settings), n_trials=1)
    (t,) = study.trials
    scores = t.user_attrs["fold_scores"]
    assert len(scores) == 3
    assert [t.intermediate_values[k] for k in range(3)] == pytest.approx(
        [np.mean(scores[:k + 1]) for k in range(3)])
    assert t.value == pytest.approx(np.mean(scores))


def test_storage_checks():
    msg = "SQLite cannot serve parallel workers"
    for kw in ({"workers": 2}, {"workers": 2, "join": True}):
        with pytest.raises(ConfigError, match=msg) as e:
            check_storage("sqlite:///study.db", **kw)
        assert "journal:PATH" in str(e.value) and "postgresql://" in str(e.value)
    assert check_storage("sqlite:///study.db") == "sqlite:///study.db"  # one process is fine
    # and so is one process resuming or extending a study (it was refused as parallel)
    assert check_storage("sqlite:///study.db", join=True) == "sqlite:///study.db"
    with pytest.raises(ConfigError, match="needs a storage the processes share"):
        check_storage(None, workers=3)
    with pytest.raises(ConfigError, match="unknown storage"):
        check_storage("study.db")
    assert check_storage("journal:/tmp/x.log", workers=4) == "journal:/tmp/x.log"
    assert check_storage("postgresql://u:p@db/hb", join=True) == "postgresql://u:p@db/hb"


def test_join_rules(sim, tmp_path, monkeypatch):
    _, dp = sim
    spec = f"journal:{tmp_path / 'study.log'}"
    with pytest.raises(ConfigError, match="no study 'hibridge-gate'"):
        run_study(dp, TuneSettings("gate", **FAST), 1, storage=spec, join=True)
    run_study(dp, TuneSettings("gate", **FAST), 1, storage=spec)
    with pytest.raises(ConfigError, match="already exists .* pass --join"):
        run_study(dp, TuneSettings("gate", **FAST), 1, storage=spec)
    with pytest.raises(ConfigError, match=r"other settings \(--folds: study 2 vs yours 3\); "
                                          "use the same --folds or another --study-name"):
        run_study(dp, TuneSettings("gate", n_folds=3, max_epochs=3), 1, storage=spec, join=True)
    with pytest.raises(ConfigError, match=r"other settings \(--params/--set: study none vs "
                                          r"yours n_members=1\); use the same --params/--set "
                                          "or another --study-name"):
        run_study(dp, TuneSettings("gate", base=(("n_members", 1),), **FAST), 1, storage=spec,
                  join=True)
    other = decision_points(simulate("mall", 20, 1)[0])
    with pytest.raises(ConfigError, match="started on different data"):
        run_study(other, TuneSettings("gate", **FAST), 1, storage=spec, join=True)
    from hibridge.evaluation import protocol

    mine = protocol.code_fingerprint()
    monkeypatch.setattr(protocol, "code_fingerprint", lambda: "0123456789ab")  # another version
    with pytest.raises(ConfigError, match=r"started by other hibridge model code \("
                                          + mine + " vs yours 0123456789ab"):
        run_study(dp, TuneSettings("gate", **FAST), 1, storage=spec, join=True)
    monkeypatch.undo()
    joined = run_study(dp, TuneSettings("gate", **FAST), 2, storage=spec, join=True)
    assert len(joined.trials) == 3 and joined.added == 2
    # a joining process draws other configurations than the first one did
    assert joined.trials[1].params != joined.trials[0].params


def test_a_sqlite_study_is_resumed_and_extended_by_join(sim, tmp_path):
    """One process at a time, --join on SQLite adds to the study (it was refused as if
    parallel, so a SQLite study could not be extended, nor resumed after Ctrl-C)."""
    _, dp = sim
    spec = f"sqlite:///{tmp_path / 'study.db'}"
    first = run_study(dp, TuneSettings("gate", **FAST), 1, storage=spec)
    again = run_study(dp, TuneSettings("gate", **FAST), 2, storage=spec, join=True)
    assert (len(first.trials), len(again.trials), again.added) == (1, 3, 2)
    assert again.trials[0] == first.trials[0]


@pytest.mark.slow
def test_processes_sharing_a_journal_study_add_up(sim, sim_file, tmp_path):
    _, dp = sim
    journal = tmp_path / "shared.log"
    spec = f"journal:{journal}"
    first = run_study(dp, TuneSettings("gate", **FAST), 3, storage=spec, workers=2)
    assert first.added == 3 and len(first.trials) == 3
    assert len({str(t.params) for t in first.trials}) == 3
    # another process (as on another machine) joins the same study through the CLI
    out = tmp_path / "joined.yaml"
    proc = subprocess.run(
        [sys.executable, "-m", "hibridge.cli", "tune", str(sim_file), "--model", "gate",
         "--trials", "2", "--folds", "2", "--max-epochs", "3", "--storage", spec, "--join",
         "--quiet", "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "2 added" in proc.stdout and "5 complete" in proc.stdout
    rows = list(csv.DictReader(trials_path(out).open()))
    assert [int(r["number"]) for r in rows] == [0, 1, 2, 3, 4]
    assert all(r["state"] == "COMPLETE" for r in rows)


def test_cli_end_to_end_and_train_accepts_the_file(sim_file, tmp_path, capsys):
    best = tmp_path / "BEST.yaml"
    rc = main(["tune", str(sim_file), "--model", "flat-bayesian", "--trials", "2", "--folds",
               "2", "--max-epochs", "2", "--quiet", "--out", str(best)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "best mean Hit@1" in text and "Top 2 trials by mean Hit@1" in text
    assert "differs from the paper: training capped at 2 epochs" in text
    assert best.read_text().startswith("# hibridge tune: best of 2 trials")
    assert (tmp_path / "BEST.trials.csv").is_file()
    assert set(load_params(best)) == {"flat-bayesian"}
    # the epoch cap the best score was measured under is part of the file
    assert load_params(best)["flat-bayesian"]["max_epochs"] == 2

    bundle = tmp_path / "bundle"
    rc = main(["train", str(sim_file), "--structure", "flat", "--bayesian", "--params",
               str(best), "--set", "max_epochs=1", "--out", str(bundle)])
    assert rc == 0, capsys.readouterr().out
    from hibridge.models.bundle import load_bundle

    saved = load_bundle(bundle).model.params_
    for k, v in load_params(best)["flat-bayesian"].items():
        if k != "max_epochs":  # --set max_epochs=1 overrides the file's cap
            assert saved[k] == pytest.approx(v), k


def test_cli_params_and_set_are_the_base_of_every_trial_and_go_into_the_file(
        sim_file, tmp_path, capsys, monkeypatch):
    from hibridge.evaluation import protocol

    base = tmp_path / "base.yaml"
    # batch_size is not searched (kept); hidden_units is (every trial replaces it)
    base.write_text("flat-deterministic:\n  batch_size: 16\n  hidden_units: 7\n")
    trained: list[dict] = []
    run_task = protocol._run_task

    def spy(task):
        trained.append(task.estimator.get_params(deep=False))
        return run_task(task)

    monkeypatch.setattr(protocol, "_run_task", spy)
    best = tmp_path / "best.yaml"
    rc = main(["tune", str(sim_file), "--model", "flat-deterministic", "--trials", "2",
               "--folds", "2", "--max-epochs", "2", "--quiet", "--params", str(base),
               "--set", "n_members=1", "--out", str(best)])
    text = " ".join(capsys.readouterr().out.split())
    assert rc == 0, text
    assert "every trial starts from: batch_size=16, n_members=1" in text
    assert "searched, so each trial replaces --params': hidden_units=7" in text
    assert len(trained) == 4  # 2 trials x 2 folds
    assert {(p["batch_size"], p["n_members"], p["max_epochs"]) for p in trained} == {(16, 1, 2)}
    assert all(p["hidden_units"] != 7 for p in trained)  # searched: the trial's own value
    saved = load_params(best)["flat-deterministic"]
    assert saved["batch_size"] == 16 and saved["n_members"] == 1 and saved["max_epochs"] == 2
    assert saved["hidden_units"] == trained[0]["hidden_units"] or \
        saved["hidden_units"] == trained[2]["hidden_units"]  # the best trial's, not 7
    assert "# trained on top of: batch_size=16, n_members=1" in best.read_text()

    # refused before any work: a key the model does not take, a bad value, an unknown preset
    for args, msg in [(["--set", "bogus=1"], "unexpected hyperparameter(s) bogus; allowed:"),
                      (["--set", "replications=2"],  # Gillet's key, not this model's
                       "unexpected hyperparameter(s) replications; allowed:"),
                      (["--set", "n_members=0"], "n_members must be >= 1, got 0"),
                      (["--preset", "mine"], "unknown preset 'mine'; choose one of ours, paper")]:
        out = tmp_path / "refused" / "b.yaml"
        out.parent.mkdir(exist_ok=True)
        trained.clear()
        rc = main(["tune", str(sim_file), "--model", "flat-deterministic", "--trials", "1",
                   "--folds", "2", "--quiet", "--out", str(out), *args])
        err = " ".join(capsys.readouterr().err.split())
        assert rc == 1 and msg in err, err
        assert trained == [] and list(out.parent.iterdir()) == []


def test_cli_errors_write_nothing(sim_file, tmp_path, capsys):
    out = tmp_path / "best.yaml"
    rc = main(["tune", str(sim_file), "--model", "gate", "--trials", "2", "--folds", "2",
               "--storage", "sqlite:///" + str(tmp_path / "s.db"), "--workers", "2",
               "--out", str(out)])
    assert rc == 1
    assert "error: SQLite cannot serve parallel workers" in capsys.readouterr().err
    rc = main(["tune", str(sim_file), "--model", "flat", "--out", str(out)])
    assert rc == 1
    assert "cannot tune 'flat'; choose one of gate, flat-deterministic" in capsys.readouterr().err
    rc = main(["tune", str(sim_file), "--model", "gate", "--out", str(tmp_path / "best.txt")])
    assert rc == 1
    assert "use a .yaml, .yml or .json file" in capsys.readouterr().err
    rc = main(["tune", str(sim_file), "--model", "gate", "--folds", "30", "--out", str(out)])
    assert rc == 1
    assert "cannot fill 30 conversation-grouped folds" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    # a journal that is the data file would have the study append to (and ruin) the data
    before = sim_file.read_bytes()
    rc = main(["tune", str(sim_file), "--model", "gate", "--trials", "2", "--folds", "2",
               "--storage", f"journal:{sim_file}", "--out", str(out)])
    assert rc == 1
    err = " ".join(capsys.readouterr().err.split())
    assert f"{sim_file}: --storage's journal is the input DATA" in err
    assert sim_file.read_bytes() == before and list(tmp_path.iterdir()) == []


def test_tune_creates_the_directory_of_its_out_as_train_does(sim_file, tmp_path, capsys,
                                                             monkeypatch):
    """`--out tune/best.yaml` without tune/ was refused ("directory tune does not exist");
    the two files are written together, their directory created; a failure leaves none."""
    out = tmp_path / "tune" / "deep" / "best.yaml"
    rc = main(["tune", str(sim_file), "--model", "flat-deterministic", "--trials", "1",
               "--folds", "2", "--max-epochs", "2", "--quiet", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.parent.iterdir()) == ["best.trials.csv", "best.yaml"]
    assert set(load_params(out)) == {"flat-deterministic"}
    # refused before the study, or the write failing: no directory, no file
    out2 = tmp_path / "later" / "best.yaml"
    rc = main(["tune", str(sim_file), "--model", "flat-deterministic", "--trials", "1",
               "--folds", "2", "--quiet", "--set", "n_members=0", "--out", str(out2)])
    assert rc == 1 and not out2.parent.exists()
    from hibridge.tuning import outputs

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device", str(out2.with_name("best.trials.csv")))

    monkeypatch.setattr(outputs, "trials_csv", lambda result: "number\n")
    monkeypatch.setattr("hibridge._atomic.os.fsync", full)
    rc = main(["tune", str(sim_file), "--model", "flat-deterministic", "--trials", "1",
               "--folds", "2", "--max-epochs", "2", "--quiet", "--out", str(out2)])
    assert rc == 1 and "no space left on the device" in capsys.readouterr().err
    assert not (tmp_path / "later").exists()


def test_gillet_best_params_build_the_baseline(sim, tmp_path):
    _, dp = sim
    result = run_study(dp, TuneSettings("gillet", **FAST), 1)
    best, _ = write_outputs(result, tmp_path / "gillet.json")
    import json
    section = json.loads(best.read_text())["gillet"]
    assert isinstance(section["addressee_message"], list)
    assert GilletGNN(params=section).params["addressee_lr"] == section["addressee_lr"]
    # the file holds the best trial's values as written (widths as lists of ints) and the
    # baseline takes every one of them unchanged
    assert section == {**result.best_params, "max_epochs": FAST["max_epochs"]}
    built = GilletGNN(params=section).params
    assert {k: built[k] for k in section} == section


def test_base_params_of_a_baseline_take_the_estimators_keys_and_check_the_engines_values():
    from hibridge.tuning.settings import base_params

    # the estimator's own keys are fine for every baseline (they were refused for Gillet)
    assert base_params("gillet", {}, {"n_threads": 1}) == (("n_threads", 1),)
    assert base_params("logreg", {}, {"C": 0.5}) == (("C", 0.5),)
    # a bad engine value is refused here, before any trial (it passed for logreg)
    with pytest.raises(ConfigError, match="logreg: C must be a non-negative float"):
        base_params("logreg", {}, {"C": "big"})
    # the shared settings too, for a baseline and a network alike (they failed every trial)
    with pytest.raises(ConfigError, match="logreg: seed must be an integer, got 'x'"):
        base_params("logreg", {}, {"seed": "x"})
    with pytest.raises(ConfigError, match="n_threads must be an integer >= 1 or None"):
        base_params("flat-bayesian", {}, {"n_threads": 0})


def _optuna_log():
    import io
    import logging

    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    logging.getLogger("optuna").addHandler(handler)
    return buf, handler


def test_ctrl_c_in_a_trial_logs_no_traceback_but_a_failing_trial_still_does(
        sim, monkeypatch, capsys):
    import logging

    from hibridge.tuning import studies

    _, dp = sim
    buf, handler = _optuna_log()
    try:
        def interrupted(*a, **k):
            raise KeyboardInterrupt

        monkeypatch.setattr(studies, "fold_score", interrupted)
        with pytest.raises(KeyboardInterrupt):
            run_study(dp, TuneSettings("gate", **FAST), 3)
        assert buf.getvalue() == ""  # neither the traceback nor "failed with value None"
        assert "Traceback" not in capsys.readouterr().err

        def broken(*a, **k):
            raise RuntimeError("a real bug")

        monkeypatch.setattr(studies, "fold_score", broken)
        with pytest.raises(RuntimeError, match="a real bug"):
            run_study(dp, TuneSettings("gate", **FAST), 3)
        log = buf.getvalue()
        assert "Trial 0 failed with parameters" in log and "RuntimeError: a real bug" in log
        assert "Traceback" in log and "Trial 0 failed with value None" in log
    finally:
        logging.getLogger("optuna").removeHandler(handler)


def test_cli_ctrl_c_during_tune_is_one_clean_line(sim_file, tmp_path, monkeypatch, capfd):
    from hibridge.tuning import studies

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    import logging

    monkeypatch.setattr(studies, "fold_score", interrupted)
    out = tmp_path / "best.yaml"
    buf, handler = _optuna_log()  # Optuna's own handler may hold an earlier sys.stderr
    try:
        rc = main(["tune", str(sim_file), "--model", "gate", "--trials", "3", "--folds", "2",
                   "--storage", f"journal:{tmp_path / 's.log'}", "--quiet", "--out",
                   str(out)])
    finally:
        logging.getLogger("optuna").removeHandler(handler)
    assert rc == 130
    err = capfd.readouterr().err + buf.getvalue()
    assert "Traceback" not in err and "failed with" not in err
    assert err.startswith("error: interrupted.")
    assert not out.exists()


@pytest.mark.parametrize(("spec", "message"), [
    ("postgresql://[::1", "--storage postgresql://[::1: not a database URL (its host, port or "
                          "name cannot be read); use journal:PATH, sqlite:///PATH or a database "
                          "URL such as postgresql://user:pass@host/db"),
    ("nonsense://", "--storage nonsense://: unknown database type 'nonsense'; use journal:PATH, "
                    "sqlite:///PATH or a database URL such as postgresql://user:pass@host/db"),
    ("sqlite:////nonexistent/x.db", "sqlite storage /nonexistent/x.db: directory /nonexistent "
                                    "does not exist"),
    ("postgresql://u:p@ss@127.0.0.1:1/db", "--storage postgresql://u:***@127.0.0.1:1/db: the "
                                           "password holds '@'; write it as %40"),
])
def test_bad_storage_urls_say_what_is_wrong(spec, message):
    from hibridge.tuning.settings import open_storage

    with pytest.raises(ConfigError) as e:
        open_storage(check_storage(spec))
    assert str(e.value).startswith(message)
    assert "ss@127" not in str(e.value)  # no part of the password


def test_a_database_error_is_its_first_line_without_sqlalchemys_link(tmp_path):
    from hibridge.tuning.settings import open_storage

    (tmp_path / "d").mkdir()
    with pytest.raises(ConfigError) as e:
        open_storage(check_storage(f"sqlite:///{tmp_path / 'd'}"))
    assert "is a directory; name a database file in it" in str(e.value)
    with pytest.raises(ConfigError) as e:  # a server that is not there: the driver's words
        open_storage(check_storage("postgresql://u:secret@127.0.0.1:1/db"))
    text = str(e.value)
    assert text.startswith("cannot open storage postgresql://u:***@127.0.0.1:1/db: ")
    assert "\n" not in text and "sqlalche.me" not in text and "secret" not in text


def test_cli_bad_storage_is_one_line_and_writes_nothing(sim_file, tmp_path, capsys):
    out = tmp_path / "best.yaml"
    rc = main(["tune", str(sim_file), "--model", "gate", "--trials", "1", "--folds", "2",
               "--storage", f"sqlite:///{tmp_path / 'no' / 'x.db'}", "--quiet",
               "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == (f"error: sqlite storage {tmp_path / 'no' / 'x.db'}: "
                                            f"directory {tmp_path / 'no'} does not exist")
    assert list(tmp_path.iterdir()) == []


def test_cli_never_prints_the_storage_password(sim_file, tmp_path, capsys):
    rc = main(["tune", str(sim_file), "--model", "gate", "--trials", "1", "--folds", "2",
               "--storage", "postgresql://u:secret@127.0.0.1:1/db", "--quiet",
               "--out", str(tmp_path / "best.yaml")])
    assert rc == 1
    captured = capsys.readouterr()
    assert "storage postgresql://u:***@127.0.0.1:1/db" in captured.out  # the header line
    assert "secret" not in captured.out + captured.err


def test_a_searched_key_given_by_set_is_pinned_in_every_trial(sim, monkeypatch):
    """`tune --set dropout=0.1` said "every trial starts from dropout=0.1" and wrote
    `dropout: 0.5` into the best file: the trial's draw won. Now a searched key that --set
    gives is pinned: every trial trains with it, and the table, the best params and the file
    say so (one from --params is still replaced by each trial: the test above)."""
    import hibridge.tuning.studies as studies
    from hibridge.tuning import base_params, searched_keys

    assert {"dropout", "hidden_units", "weight_decay_rows"} <= searched_keys("gate")
    assert "n_members" not in searched_keys("gate")
    trained: list[dict] = []
    real = studies.fold_score

    def spy(data, settings, fold, params, progress=None):
        trained.append(dict(params))
        return real(data, settings, fold, params, progress)

    monkeypatch.setattr(studies, "fold_score", spy)
    base = base_params("gate", {"dropout": 0.3}, {"dropout": 0.1, "n_members": 1})
    assert base == (("dropout", 0.1), ("n_members", 1))
    assert base_params("gate", {"dropout": 0.3, "n_members": 2}, {}) == (("n_members", 2),)
    settings = TuneSettings("gate", base=base, **FAST)
    result = run_study(sim[1], settings, 3)
    assert len(trained) == 6 and {p["dropout"] for p in trained} == {0.1}
    assert len({p["hidden_units"] for p in trained}) > 1 or \
        len({p["hidden_layers"] for p in trained}) > 1  # the rest is still searched
    assert {t.params["dropout"] for t in result.trials} == {0.1}
    assert result.best_params["dropout"] == 0.1
    assert result.sections()["gate"]["dropout"] == 0.1


@pytest.mark.parametrize("model, pinned, absent, present", [
    ("flat-deterministic", {"class_weighted": False}, "max_class_weight", None),
    ("flat-deterministic", {"class_weighted": True}, None, "max_class_weight"),
    ("gillet", {"addressee_second_layer": True}, None, "addressee_node2"),
    ("gillet", {"addressee_message2": [16, 32], "addressee_second_layer": True}, None,
     "addressee_message2"),
    ("flat-deterministic", {"weight_decay_rows": 3.0}, None, "weight_decay_rows"),
])
def test_a_pinned_key_is_never_drawn_and_sets_the_branch_it_switches(model, pinned, absent,
                                                                     present):
    """Pinning after the draw left the draw deciding a conditional space: with
    class_weighted pinned True, 13 of 20 trials trained without searching max_class_weight;
    Optuna also stored (and learned from) a value no trial trained with."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(20):
        trial = study.ask()
        params = suggest_params(trial, model, pinned=pinned)
        assert {k: params[k] for k in pinned} == pinned
        assert not set(pinned) & set(trial.params)  # never drawn
        if absent:
            assert absent not in params
        if present:
            assert present in params
        study.tell(trial, 0.5)


def _journal_states(journal: Path, name: str) -> list[str]:
    """The states of the trials of study ``name`` in a journal file ([] before it exists)."""
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    if not journal.exists():
        return []
    try:
        study = optuna.load_study(study_name=name,
                                  storage=JournalStorage(JournalFileBackend(str(journal))))
    except KeyError:
        return []
    return [t.state.name for t in study.get_trials(deepcopy=False)]


@pytest.mark.slow
@pytest.mark.parametrize("signame, code, words", [("SIGINT", 130, "interrupted."),
                                                  ("SIGTERM", 143, "stopped (SIGTERM).")])
def test_ctrl_c_on_parallel_workers_fails_their_running_trials_and_keeps_the_study(
        sim_file, tmp_path, signame, code, words):
    """Ctrl-C (or SIGTERM to the group, as a batch scheduler sends it) while both workers are
    inside a trial: one line, exit 130 (143), and the running trials are recorded as FAIL
    instead of staying RUNNING for ever (the workers end them at their next epoch); the
    journal's lock is released and ``--join`` goes on with the study.
    (Signalled once both workers run a trial, when every spawn is over: a group signal during
    a spawn is the resource tracker's business, not this test's.)"""
    import os
    import signal
    import time

    journal = tmp_path / "s.log"
    common = [sys.executable, "-m", "hibridge.cli", "tune", str(sim_file), "--model", "gate",
              "--folds", "2", "--max-epochs", "400", "--storage", f"journal:{journal}",
              "--quiet"]
    proc = subprocess.Popen([*common, "--trials", "40", "--workers", "2", "--out",
                             str(tmp_path / "a.yaml")], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    while _journal_states(journal, "hibridge-gate").count("RUNNING") < 2:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.2)
    os.killpg(proc.pid, getattr(signal, signame))  # the terminal's or a scheduler's
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1].startswith(f"error: {words}"), err
    states = _journal_states(journal, "hibridge-gate")
    assert "RUNNING" not in states and "FAIL" in states, states
    assert not Path(f"{journal}.lock").exists()
    assert not (tmp_path / "a.yaml").exists()
    done = subprocess.run([*common, "--trials", "1", "--join", "--out",
                           str(tmp_path / "b.yaml")], cwd=ROOT, capture_output=True,
                          text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert _journal_states(journal, "hibridge-gate").count("COMPLETE") >= 1


def test_a_study_joined_at_the_largest_seed_draws_its_sampler_seed_in_range(sim, tmp_path):
    """A joined study seeds its sampler with seed + 1000 x the trials before: at --seed
    2**32 - 1 that passed NumPy's range and Optuna's sampler failed ("unexpected ValueError")."""
    from hibridge._seeds import MAX_SEED

    _, dp = sim
    settings = TuneSettings(model="gate", seed=MAX_SEED, **FAST)
    spec = f"journal:{tmp_path / 's.log'}"
    run_study(dp, settings, n_trials=1, storage=spec)
    joined = run_study(dp, settings, n_trials=1, storage=spec, join=True)
    assert joined.added == 1 and len(joined.trials) == 2
