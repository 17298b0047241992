"""`hibridge demo` (what `make demo` runs) end to end on a small simulated set."""

from __future__ import annotations

import pytest

from hibridge.cli import main


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(tmp_path, capsys, monkeypatch):
    """... and an earlier demo's results made with other settings or defaults (the protocol
    refuses to resume them) are replaced, not an error."""
    from hibridge.errors import RunMismatchError
    from hibridge.evaluation import protocol

    out = tmp_path / "demo"
    (out / "results" / "checkpoints").mkdir(parents=True)
    (out / "results" / "checkpoints" / "stale.json").write_text("{}")
    real, calls = protocol.run_protocol, []

    def older_run_first(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise RunMismatchError("holds a run with different settings (hyperparameters)")
        return real(*args, **kwargs)

    monkeypatch.setattr(protocol, "run_protocol", older_run_first)
    code = main(["demo", "--out", str(out), "--conversations", "12", "--folds", "2",
                 "--workers", "1", "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    for step in (">> simulate", ">> validate", ">> stats", ">> features", ">> evaluate"):
        assert step in text
    assert "differs from the paper: folds are grouped by conversation" in text
    assert "Table 1 layout" in text
    assert "Bayes-optimal Hit@1/3/5 on this data" in text
    assert "holds an earlier demo run with other settings: starting afresh" in text
    assert len(calls) == 2 and not (out / "results" / "checkpoints" / "stale.json").exists()
    for name in ("data.csv", "truth.jsonl", "features.csv", "results/report.md",
                 "results/table.tex", "results/plots/hit_at_k_boxplot.png"):
        assert (out / name).exists(), name
    report = (out / "results/report.md").read_text()
    for model in ("Flat Bayesian NN", "Hierarchical NN (ADDR→DACT)", "Gillet et al.",
                  "Gradient boosting", "Speak gate"):
        assert model in report
    header = (out / "features.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["conversation_id", "after_turn", "speak", "behaviour"]
    assert len(header) == 4 + 158
