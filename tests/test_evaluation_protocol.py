"""The protocol runner end to end on small simulated data: every report file, resume after a
crash gives the same numbers, grouped folds, and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hibridge.cli import main
from hibridge.data.io import write_dataset
from hibridge.errors import ConfigError
from hibridge.evaluation.protocol import ProtocolSettings, code_fingerprint, run_protocol
from hibridge.evaluation.report import render_report
from hibridge.evaluation.results import load_results, read_folds_csv
from hibridge.simulation import simulate

#: tiny training budgets: the protocol's plumbing is under test here, not the models
FAST = {"gate": {"max_epochs": 4}, "behaviour": {"max_epochs": 4, "patience": 2}}


@pytest.fixture(scope="module")
def small():
    dataset, _ = simulate("mall", 24, seed=5)
    return dataset


def _settings(**kw) -> ProtocolSettings:
    base = dict(structures=("flat", "addressee-first"), inferences=("deterministic", "bayesian"),
                baselines=("majority", "logreg"), n_folds=3, seed=1, params=FAST, workers=1)
    base.update(kw)
    return ProtocolSettings(**base)


class _Crash(RuntimeError):
    pass


def _rows(directory: Path) -> list[tuple[str, int, str, float]]:
    return sorted(read_folds_csv(directory / "folds.csv"))


def test_run_writes_every_report_file_and_resume_after_crash_is_identical(small, tmp_path):
    settings = _settings()
    clean = tmp_path / "clean"
    results = run_protocol(small, settings, clean)
    written = render_report(clean)
    for name in ("results.json", "folds.csv", "predictions.npz", "report.md", "table.tex"):
        assert (clean / name).exists(), name
    pngs = {p.name for p in (clean / "plots").glob("*.png")}
    assert "hit_at_k_boxplot.png" in pngs and "gate_roc.png" in pngs
    assert any(n.startswith("reliability_") for n in pngs)
    assert written[0].name == "report.md"

    # every (model, fold) scored; hierarchical head accuracies and end-to-end present
    models = set(settings.models)
    rows = _rows(clean)
    assert {r[0] for r in rows} == models
    assert {r[1] for r in rows} == {0, 1, 2}
    metrics = {(r[0], r[2]) for r in rows}
    assert ("addressee-first-bayesian", "head_acc:ALL/INITIATIVE") in metrics
    assert ("flat-deterministic", "end_to_end") in metrics
    assert ("gate", "roc_auc") in metrics
    stats = json.loads((clean / "results.json").read_text())["statistics"]
    assert stats["baselines"] and stats["factorial"]
    assert results.summary()["gate"]["roc_auc"]["n"] == 3

    # crash after 5 finished tasks, then resume in the same directory
    crashed = tmp_path / "crashed"
    calls = {"n": 0}

    def crash(task: str, done: int, total: int) -> None:
        if task == "protocol" and done >= 5:
            calls["n"] += 1
            raise _Crash("simulated crash")

    with pytest.raises(_Crash):
        run_protocol(small, settings, crashed, progress=crash)
    finished = list((crashed / "checkpoints").glob("fold*__*.json"))
    assert len(finished) == 5
    assert not (crashed / "results.json").exists()
    seen: list[int] = []
    run_protocol(small, settings, crashed,
                 progress=lambda t, d, n: seen.append(d) if t == "protocol" else None)
    assert seen[0] == 5  # resumed, not restarted
    assert _rows(crashed) == rows


def test_resume_refuses_different_settings(small, tmp_path):
    run_protocol(small, _settings(structures=("flat",), inferences=("deterministic",),
                                  baselines=("majority",)), tmp_path)
    with pytest.raises(ConfigError, match="different settings"):
        run_protocol(small, _settings(structures=("flat",), inferences=("deterministic",),
                                      baselines=("majority",), seed=2), tmp_path)


def test_resume_refuses_a_preset_whose_values_changed(small, tmp_path, monkeypatch):
    """A checkpoint made under an older version of a preset (same name, other values: e.g.
    before an upgrade) is not resumed: the identity holds every model's resolved params."""
    from hibridge.errors import RunMismatchError
    from hibridge.models import params as P

    kw = dict(structures=("flat",), inferences=("deterministic",), baselines=("majority",))
    run_protocol(small, _settings(**kw), tmp_path)
    run_protocol(small, _settings(**kw), tmp_path)  # the same values: resumed
    key = ("behaviour", "deterministic")
    changed = dict(P._OURS)
    changed[key] = {**P._OURS[key], "recency": 0.5}
    monkeypatch.setattr(P, "_OURS", changed)
    run_json = (tmp_path / "checkpoints" / "run.json").read_bytes()
    with pytest.raises(RunMismatchError, match=r"different settings \(hyperparameters of "
                                               r"flat-deterministic\)"):
        run_protocol(small, _settings(**kw), tmp_path)
    assert (tmp_path / "checkpoints" / "run.json").read_bytes() == run_json  # refused: unchanged


def test_a_run_made_by_other_code_is_not_resumed(small, tmp_path, monkeypatch):
    """Checkpoints made by another version of the model code (an upgrade, a local change to a
    model) are refused, named as such, and the run directory is left as it was; the same code
    resumes."""
    from hibridge.errors import RunMismatchError
    from hibridge.evaluation import protocol

    kw = dict(structures=("flat",), inferences=("deterministic",), baselines=("majority",))
    run_protocol(small, _settings(**kw), tmp_path)
    fp = protocol.code_fingerprint()
    assert len(fp) == 12 and fp == protocol.code_fingerprint()  # stable within a version
    run_json = (tmp_path / "checkpoints" / "run.json").read_bytes()
    assert fp.encode() in run_json
    monkeypatch.setattr(protocol, "code_fingerprint", lambda: "0123456789ab")
    with pytest.raises(RunMismatchError, match=r"different settings \(the code: another "
                                               r"hibridge version or a local change"):
        run_protocol(small, _settings(**kw), tmp_path)
    assert (tmp_path / "checkpoints" / "run.json").read_bytes() == run_json


def test_the_code_fingerprint_covers_model_code_and_not_rendering(tmp_path):
    """A change to a model, a feature or a metric changes the fingerprint; a change to the
    report's rendering, the explanations, the CLI or the live loop does not (a copy of the
    package tree, edited file by file)."""
    import shutil

    from hibridge.evaluation import protocol

    src = Path(protocol.__file__).resolve().parents[1]
    tree = tmp_path / "hibridge"
    shutil.copytree(src, tree, ignore=shutil.ignore_patterns("__pycache__"))
    base = protocol.source_fingerprint(tree)
    assert base == protocol.code_fingerprint()  # the copy hashes as the installed code
    for rel in ("evaluation/report.py", "explain/narrate.py", "commands/models.py",
                "runtime/session.py"):
        with (tree / rel).open("a") as f:
            f.write("\n# an edit\n")
        assert protocol.source_fingerprint(tree) == base, rel
    for rel in ("estimators/ensemble.py", "features.py", "evaluation/metrics.py"):
        original = (tree / rel).read_bytes()
        (tree / rel).write_bytes(original + b"\n# an edit\n")
        assert protocol.source_fingerprint(tree) != base, rel
        (tree / rel).write_bytes(original)
    assert protocol.source_fingerprint(tree) == base


def test_a_finished_run_grows_by_a_baseline_computing_only_its_folds(small, tmp_path):
    """Adding a baseline (or a model) to a finished run fits only the new model's folds, and
    the grown run's numbers equal a fresh run's with both; leaving it out again reuses it."""
    kw = dict(structures=("flat",), inferences=("deterministic",), gate=False)
    grown, fresh = tmp_path / "grown", tmp_path / "fresh"
    run_protocol(small, _settings(baselines=("majority",), **kw), grown)
    before = {p.name: p.stat().st_mtime_ns for p in (grown / "checkpoints").glob("fold*")}
    seen: list[tuple[int, int]] = []
    run_protocol(small, _settings(baselines=("majority", "prior"), **kw), grown,
                 progress=lambda t, d, n: seen.append((d, n)) if t == "protocol" else None)
    assert seen[0] == (6, 9)  # 3 folds x 2 models were done; only prior's 3 folds ran
    after = {p.name: p.stat().st_mtime_ns for p in (grown / "checkpoints").glob("fold*")}
    assert {k: after[k] for k in before} == before  # the old checkpoints were not rewritten
    assert sorted(set(after) - set(before)) == [f"fold{f:02d}__prior.json" for f in range(3)]
    run_protocol(small, _settings(baselines=("majority", "prior"), **kw), fresh)
    assert _rows(grown) == _rows(fresh)
    # a smaller run of the same directory reports only its models and keeps the others
    run_protocol(small, _settings(baselines=("prior",), **kw), grown)
    assert {r[0] for r in _rows(grown)} == {"flat-deterministic", "prior"}
    assert (grown / "checkpoints" / "fold00__majority.json").exists()


def test_a_run_json_from_before_runs_could_grow_is_resumed(small, tmp_path):
    """A run.json whose settings hold the model lists and the hyperparameters (round 9 and
    earlier) resumes as before and is rewritten in today's layout."""
    import json

    kw = dict(structures=("flat",), inferences=("deterministic",), baselines=("majority",))
    run_protocol(small, _settings(**kw), tmp_path)
    run = tmp_path / "checkpoints" / "run.json"
    d = json.loads(run.read_text())
    legacy = {**d["settings"], "hyperparameters": d.pop("models")}
    legacy.update(structures=["flat"], inferences=["deterministic"], baselines=["majority"],
                  gate=True)
    run.write_text(json.dumps({"format": d["format"], "settings": legacy}))
    seen: list[int] = []
    run_protocol(small, _settings(**kw), tmp_path,
                 progress=lambda t, done, n: seen.append(done) if t == "protocol" else None)
    assert seen[0] == 9  # nothing to redo
    assert json.loads(run.read_text())["models"].keys() == {"gate", "flat-deterministic",
                                                            "majority"}


def test_conversation_folds_never_share_a_conversation(small, tmp_path):
    run_protocol(small, _settings(structures=("flat",), inferences=("deterministic",),
                                  baselines=("prior",)), tmp_path)
    z = np.load(tmp_path / "predictions.npz", allow_pickle=False)
    fold, conv = z["fold"], z["conversation"]
    for c in np.unique(conv):
        assert np.unique(fold[conv == c]).size == 1


def test_settings_errors_name_the_choices():
    with pytest.raises(ConfigError, match="unknown baseline 'gnn'"):
        ProtocolSettings(baselines=("gnn",))
    with pytest.raises(ConfigError, match="unknown structure"):
        ProtocolSettings(structures=("tree",))
    devs = " ".join(ProtocolSettings(n_folds=5, params=FAST).deviations_from_paper())
    assert "5 folds" in devs and "grouped by conversation" in devs and "max_epochs=4" in devs


def test_evaluate_cli_end_to_end(small, tmp_path, capsys):
    data = tmp_path / "data.csv"
    write_dataset(small, data)
    params = tmp_path / "params.json"
    params.write_text(json.dumps(FAST))
    out = tmp_path / "res"
    code = main(["evaluate", str(data), "--out", str(out), "--structures", "flat",
                 "--inference", "deterministic", "--baselines", "prior", "--folds", "3",
                 "--params", str(params), "--workers", "1", "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    assert "Flat NN" in text and "report:" in text
    assert (out / "report.md").exists()
    # the options reached the run: these models (the gate too), 3 folds, the params file
    results = load_results(out)
    assert sorted(results.models()) == ["flat-deterministic", "gate", "prior"]
    assert results.n_folds == 3
    assert results.code == code_fingerprint()  # the report can tell older numbers
    assert "computed by hibridge" not in (out / "report.md").read_text()
    assert {m: s["hit@1"]["n"] for m, s in results.summary().items() if "hit@1" in s} == {
        "flat-deterministic": 3, "prior": 3}
    assert any("max_epochs=4" in d for d in results.deviations_from_paper)
    # a bad baseline name is a one-line error, exit 1, nothing written
    code = main(["evaluate", str(data), "--out", str(tmp_path / "bad"), "--baselines", "gnn"])
    assert code == 1
    assert "unknown baseline gnn" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_tuning_inside_each_training_fold(tmp_path, monkeypatch):
    """--tune N: an inner study per (fold, model) on the fold's training part only; the best
    values are used for that fold and reported."""
    import hibridge.evaluation.protocol as protocol
    from hibridge.data.simulate import simulate
    from hibridge.evaluation.protocol import ProtocolSettings, run_protocol
    from hibridge.evaluation.report import render_report

    ds, _ = simulate("mall", 12, seed=3)
    settings = ProtocolSettings(structures=("flat",), inferences=("deterministic",),
                                baselines=("prior",), n_folds=2, gate=False, tune=2,
                                tune_folds=2,
                                params={"behaviour": {"max_epochs": 2, "n_members": 1}})
    trained: list[dict] = []
    run_task = protocol._run_task

    def spy(task):  # every fit, outer and inner: the run's params file applies to all
        if task.model == "flat-deterministic":
            trained.append(task.estimator.get_params(deep=False))
        return run_task(task)

    monkeypatch.setattr(protocol, "_run_task", spy)
    events: list[tuple[str, int, int]] = []
    results = run_protocol(ds, settings, tmp_path / "r", progress=lambda *e: events.append(e))
    _check_inner_progress(events)  # in process: the inner studies report each trial
    assert len(trained) > 2  # the inner trials' fits and the two outer folds
    assert {(p["max_epochs"], p["n_members"]) for p in trained} == {(2, 1)}
    tuned = results.tuned["flat-deterministic"]
    assert sorted(tuned) == ["0", "1"]
    for t in tuned.values():
        assert t["trials"] == 2 and 0.0 <= t["value"] <= 1.0
        assert {"hidden_units", "dropout", "weight_decay"} <= set(t["params"])
    assert "prior" not in results.tuned  # nothing to tune there
    assert any("tuned inside each training fold" in d for d in results.deviations_from_paper)
    report = (render_report(tmp_path / "r")[0]).read_text()
    assert "## Hyperparameters tuned inside each training fold" in report
    assert "| flat-deterministic | 1 |" in report
    assert "the speak gate was not run (--no-gate)" in report  # gate=False, not "no classes"


def _check_inner_progress(events: list[tuple[str, int, int]]) -> None:
    for fold in (1, 2):  # every trial of both folds' inner studies, passed on to the caller
        label = f"fold {fold} flat-deterministic: tuning trials"
        assert [(d, n) for t, d, n in events if t == label] == [(0, 2), (1, 2), (2, 2)]
        label = f"fold {fold} flat-deterministic: tuning folds of this trial"  # 2 inner folds
        assert [(d, n) for t, d, n in events if t == label] == [(0, 2), (1, 2), (2, 2)] * 2
    assert events[-1] == ("protocol", 4, 4)
    assert not any(t.startswith("fold") and "prior: tuning" in t for t, _, _ in events)


def test_inner_studies_report_each_trial_also_from_worker_processes(tmp_path):
    """As the in-process run above (test_tuning_inside_each_training_fold), with 2 worker
    processes: their studies' trials reach the caller through the parent."""
    from hibridge.data.simulate import simulate
    from hibridge.evaluation.protocol import ProtocolSettings, run_protocol

    ds, _ = simulate("mall", 12, seed=3)
    settings = ProtocolSettings(structures=("flat",), inferences=("deterministic",),
                                baselines=("prior",), n_folds=2, gate=False, tune=2,
                                tune_folds=2, workers=2,
                                params={"behaviour": {"max_epochs": 2, "n_members": 1}})
    events: list[tuple[str, int, int]] = []
    run_protocol(ds, settings, tmp_path / "r", progress=lambda *e: events.append(e))
    _check_inner_progress(events)


def test_tuning_refuses_too_few_conversations_for_its_inner_folds_before_writing(tmp_path):
    from hibridge.data.simulate import simulate
    from hibridge.errors import DataError
    from hibridge.evaluation.protocol import ProtocolSettings, run_protocol

    ds, _ = simulate("mall", 4, seed=3)
    settings = ProtocolSettings(structures=("flat",), inferences=("deterministic",),
                                baselines=("prior",), n_folds=2, gate=False, tune=1)
    with pytest.raises(DataError, match="--tune: the training part of outer fold 1 cannot hold "
                                        "the inner study's 3 conversation-grouped folds"):
        run_protocol(ds, settings, tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_evaluate_runs_an_installed_plugins_estimator(small, tmp_path, capsys,
                                                      install_estimator_plugin):
    """README "Extending": a package declaring an estimator in the hibridge.estimators
    entry-point group is found by a process that never called register_estimator (the CLI,
    and its spawned workers). --baselines checked the fixed built-in names before."""
    from conftest import PLUGIN_ESTIMATOR

    from hibridge.estimators import baseline_names, load_estimator, make_estimator

    install_estimator_plugin("hibridge_mine_plugin", PLUGIN_ESTIMATOR,
                             {"mine": "hibridge_mine_plugin:MineClassifier"})
    data = tmp_path / "data.csv"
    write_dataset(small, data)
    out = tmp_path / "res"
    code = main(["evaluate", str(data), "--out", str(out), "--structures", "none", "--no-gate",
                 "--baselines", "mine,prior", "--folds", "3", "--workers", "1", "--quiet"])
    assert code == 0, capsys.readouterr().err
    results = load_results(out)
    assert sorted(results.models()) == ["mine", "prior"]
    assert {m: s["hit@1"]["n"] for m, s in results.summary().items() if "hit@1" in s} == {
        "mine": 3, "prior": 3}
    # a saved plugin estimator loads in a process that has not loaded the plugin yet
    from hibridge.estimators import behaviour_frame

    X, y, _ = behaviour_frame(small)
    est = make_estimator("mine").fit(X, y)
    est.save(tmp_path / "m")
    install_estimator_plugin.fresh()
    back = load_estimator(tmp_path / "m")
    assert type(back).__name__ == "MineClassifier" and "mine" in baseline_names()
    np.testing.assert_array_equal(back.predict_proba(X), est.predict_proba(X))
