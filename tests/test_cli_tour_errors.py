"""Errors met on the README tour: each is one line saying what to do, and a failed command
writes nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from hibridge.cli import main
from hibridge.errors import DataError, Problem, error_message


def test_a_table_with_several_problems_is_one_line_naming_validate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["train", str(bad), "--out", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err == (f"error: {bad}:1: missing required column 'conversation_id' (required: "
                   "conversation_id, turn, speaker, addressee, dialogue_act; optional: start, "
                   f"end, text) (and 4 more problems; `hibridge validate {bad}` lists them "
                   "all)\n")
    assert not (tmp_path / "b").exists()


def test_error_message_of_several_problems() -> None:
    two = DataError([Problem("acts.json", None, "bad key 'x'"), Problem("acts.json", None, "y")])
    # no command lists every problem of such a file: the next one is shown
    assert error_message(two) == "acts.json: bad key 'x' (and 1 more problem; the next: " \
        "acts.json: y)"
    # a .csv that is not read as a conversation table does not name `hibridge validate`
    acts = DataError([Problem("acts.csv", 4, "bad act"), Problem("d.txt", 3, "no act"),
                      Problem("d.txt", 4, "no act")])
    assert error_message(acts) == "acts.csv:4: bad act (and 2 more problems; the next: " \
        "d.txt:3: no act)"
    table = DataError(acts.problems, listed_by="hibridge validate t.csv")
    assert error_message(table) == "acts.csv:4: bad act (and 2 more problems; `hibridge " \
        "validate t.csv` lists them all)"
    one = DataError([Problem("d.csv", 3, "bad turn")])
    assert error_message(one) == "d.csv:3: bad turn"
    assert error_message(DataError("no conversation 'x'")) == "no conversation 'x'"


def test_demo_refuses_an_unknown_scenario_before_writing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo-out"
    assert main(["demo", "--scenario", "zoo", "--out", str(out)]) == 1
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err == ("error: unknown scenario 'zoo'; choose one of mall, clinic, moderator, "
                       "tutor, guide\n")
    assert not out.exists()


def test_demo_help_names_every_scenario(capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "250")
    assert main(["demo", "--help"]) == 0
    assert "mall, clinic, moderator, tutor or guide" in " ".join(capsys.readouterr().out.split())


def test_tune_help_describes_the_ours_preset(capsys: pytest.CaptureFixture[str],
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """`tune --help` said every fold trains with an "80/20 early-stopping split", which is the
    paper preset only; the default `ours` has a fixed budget and held-out members."""
    monkeypatch.setenv("COLUMNS", "400")
    assert main(["tune", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # the help is wrapped to the terminal
    assert "80/20 early-stopping split" not in out
    assert ("early stopping with --preset paper; the ensemble members' held-out rows with "
            "ours") in out


def test_shell_bars_start_in_one_column() -> None:
    """'Acknowledgement|INDIVIDUAL' (26 characters) pushed its bar 2 columns right of the
    others, since the names were padded to 24."""
    import io
    from types import SimpleNamespace

    from rich.console import Console

    from hibridge.commands.shell import _render

    decision = SimpleNamespace(p_speak=0.9, threshold=0.5, speak=False, latency_ms=1.0,
                               entropy=1.0, mutual_information=0.1, explanation=None,
                               top=[("Question|ALL", 0.4), ("Acknowledgement|INDIVIDUAL", 0.3),
                                    ("Answer|ALL", 0.2)])
    buf = io.StringIO()
    _render(SimpleNamespace(human=None, decision=decision, robot=None),
            Console(file=buf, width=200))
    bars = [line for line in buf.getvalue().splitlines() if "█" in line]
    assert len(bars) == 3
    assert len({line.index("█") for line in bars}) == 1, bars


def test_a_usage_error_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    """A missing argument printed click's three lines (Usage, Try, Error)."""
    assert main(["replay", "data.csv"]) == 2
    assert capsys.readouterr().err == ("error: Missing argument 'DATA'; see `hibridge replay "
                                       "--help`\n")
    assert main(["simulate", "--conversations", "x", "--out", "a.csv"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: Invalid value for '--conversations'")
    assert err.endswith("; see `hibridge simulate --help`\n")


def test_import_spring_help_shows_the_acts_columns_whole(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """At 100 columns the --acts help was cut to 'dialogue_a…' (one unbreakable word)."""
    monkeypatch.setenv("COLUMNS", "100")
    assert main(["import", "spring", "--help"]) == 0
    out = capsys.readouterr().out
    assert "…" not in out
    assert "dialogue_act)" in out


def test_tree_font_ends_when_the_layout_is_a_hair_too_wide(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """`hibridge surrogates` hung for ever drawing the SPRING dialogue-act-first Bayesian
    bundle's GATE tree: at 6.9 pt its layout was 26.003 in wide (the cap 26), and
    6.9 x 26/26.003 rounded back to 6.9."""
    from hibridge.explain import drawing

    calls = []

    def layout(tree: object, widths: dict[int, float], gap: float) -> dict[int, tuple[float, int]]:
        calls.append(gap)
        if len(calls) > 500:
            raise AssertionError("tree_font does not end")
        return {0: (drawing.MAX_WIDTH + 0.003 - widths[0] / 2, 0)}

    monkeypatch.setattr(drawing, "tree_layout", layout)
    monkeypatch.setattr(drawing, "_box_size", lambda text, font: (1.0, 1.0))
    font = drawing.tree_font(object(), {0: "x"})  # type: ignore[arg-type]
    assert font == drawing.MIN_FONT
    assert len(calls) < 200
