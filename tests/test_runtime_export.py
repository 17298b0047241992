"""``hibridge.runtime.export`` and the shell's /export, /undo, /why, /help, --record: a live
session comes back as a canonical table that validate accepts and train learns from."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import SMALL_PARAMS, trained_bundle, with_threshold

from hibridge.cli import main
from hibridge.commands.shell import undo, why_text
from hibridge.data.io import read_dataset, validate_file
from hibridge.errors import DataError, HibridgeError
from hibridge.models.bundle import train_bundle
from hibridge.runtime.checkpoint import checkpoint, manager_state
from hibridge.runtime.export import decisions_path, export_session, session_export
from hibridge.runtime.generation import TemplateGenerator
from hibridge.runtime.manager import DialogueManager
from hibridge.runtime.session import Explainers, Session

LINES = [("alice", "Hello robot!"), ("bob", "Where is the cafeteria?"),
         ("alice", "And where are the toilets?"), ("bob", "Thank you."),
         ("alice", "What do you think, bob?"), ("bob", "I think it is nice."),
         ("alice", "How are you, robot?"), ("bob", "Okay, bye everyone.")]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def _manager(bundle: Any) -> DialogueManager:
    s = Session(bundle, ["alice", "bob"], explain=False)
    return DialogueManager(s, generator=TemplateGenerator("clinic"), scenario="clinic")


def test_export_validate_train_round_trip(bundle: Any, tmp_path: Path) -> None:
    m = _manager(bundle)
    for speaker, text in LINES * 2:
        m.handle_utterance(speaker, text)
    path = tmp_path / "session.csv"
    exp = export_session(m, path, "field-001")
    assert validate_file(path) == []
    ds = read_dataset(path)
    conv = ds.conversations[0]
    assert conv.conversation_id == "field-001"
    assert [(t.speaker, t.text, t.dialogue_act, t.addressee) for t in conv.turns] == [
        (t.speaker, t.text, t.dialogue_act, t.addressee) for t in m.session.transcript]
    robot_turns = [t for t in conv.turns if t.speaker == "robot"]
    assert robot_turns, "the small bundle should speak at least once"
    docs = [json.loads(x) for x in decisions_path(path).read_text().splitlines()]
    assert len(docs) == len(exp.decisions) == len(LINES) * 2  # one decision per typed line
    spoken = [d for d in docs if d["robot_turn"] is not None]
    assert [d["robot_text"] for d in spoken] == [t.text for t in robot_turns]
    assert all(d["decision"]["speak"] == (d["robot_turn"] is not None) for d in docs)
    # train learns from it (the tiny budget of the runtime tests)
    b = train_bundle(ds, "addressee-first", "deterministic", SMALL_PARAMS, seed=0)
    assert b.config["training_data"]["speak_points"] == len(robot_turns)
    # JSONL too, and the in-memory form an HTTP endpoint returns
    export_session(m, tmp_path / "session.jsonl")
    assert validate_file(tmp_path / "session.jsonl") == []
    d = session_export(m, "s1").to_dict("jsonl")
    assert d["conversation_id"] == "s1" and d["table"].count("\n") == len(conv.turns)


def test_export_errors(bundle: Any, tmp_path: Path) -> None:
    m = _manager(bundle)
    with pytest.raises(DataError, match="no turns yet"):
        export_session(m, tmp_path / "x.csv")
    m.handle_utterance("alice", "Hello")
    with pytest.raises(DataError, match="unsupported file type '.txt'"):
        export_session(m, tmp_path / "x.txt")
    assert not (tmp_path / "x.txt").exists()
    with pytest.raises(DataError, match="cannot be empty"):
        session_export(m, " ")
    with pytest.raises(DataError, match="expected a DialogueManager or a Session"):
        session_export(object())
    # a bare Session exports its transcript and last decision
    s = m.session
    exp = session_export(s)
    assert len(exp.dataset.conversations[0].turns) == s.n_turns
    assert len(exp.decisions) == 1


def test_undo_and_why(bundle: Any) -> None:
    m = _manager(bundle)
    assert "No decision yet" in why_text(m)
    for speaker, text in LINES[:3]:
        m.handle_utterance(speaker, text)
    before = [t.text for t in m.session.transcript]
    x_before = m.session.state.features()
    n_out = len(m.outcomes)
    history = [checkpoint(m)]
    m.handle_utterance("bob", "Thank you.")
    m2 = undo(m, history)
    assert history == []
    assert [t.text for t in m2.session.transcript] == before
    assert len(m2.outcomes) == n_out
    # the rebuilt state is exactly the state of those turns
    assert np.array_equal(m2.session.state.features(), x_before)
    w = why_text(m2)
    assert "p(speak) =" in w and "threshold" in w and "Most likely behaviours" in w
    empty = _manager(bundle)
    with pytest.raises(HibridgeError, match="nothing to undo"):
        undo(empty, [])


def run(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], stdin: str,
        *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "stdin", io.StringIO(stdin))
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_shell_slash_commands_and_record(bundle: Any, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "rec.csv"
    # a path longer than a terminal's line: the messages print it whole (the terminal wraps
    # it on screen, a copy of it stays one path), as on an 80-column terminal
    from hibridge.commands._console import console

    monkeypatch.setattr(console, "width", 80)
    (tmp_path / ("a-long-directory-name-" * 4)).mkdir()
    exp = tmp_path / ("a-long-directory-name-" * 4) / "exp.jsonl"
    script = ("/help\nalice: Hello robot!\nbob: Where is the cafeteria?\n/why\n/undo\n"
              f"bob: Where are the toilets?\n/export {exp}\n/quit\n")
    rc, out, err = run(monkeypatch, capsys, script, "shell", str(bundle.directory),
                       "--names", "alice,bob", "--scenario", "clinic", "--record", str(rec))
    assert rc == 0 and err == ""
    assert "/undo" in out and "/export FILE" in out  # the help
    assert "Most likely behaviours" in out  # /why
    assert "undone;" in out and f"wrote {exp}" in out and str(decisions_path(exp)) in out
    table = read_dataset(rec).conversations[0]
    texts = [t.text for t in table.turns if t.speaker != "robot"]
    assert texts == ["Hello robot!", "Where are the toilets?"]  # the undone turn is gone
    assert validate_file(exp) == [] and decisions_path(exp).is_file()
    assert decisions_path(rec).is_file()


def test_shell_command_errors(bundle: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                              capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run(monkeypatch, capsys, "/undo\n/frobnicate\n/export\nhello\n", "shell",
                       str(bundle.directory))
    assert rc == 1
    assert "line 1: nothing to undo" in err
    assert "line 2: unknown command '/frobnicate'; /help lists the commands" in err
    assert "line 3: /export needs a file name" in err
    assert "line 4: expected `name: text`, got 'hello'" in err
    rc, _, err = run(monkeypatch, capsys, "", "shell", str(bundle.directory), "--record",
                     str(tmp_path / "r.txt"))
    assert rc == 1 and "use a .csv or .jsonl file name" in err


@pytest.fixture(scope="module")
def speaking(bundle: Any) -> Any:
    return with_threshold(bundle, 0.0)  # the robot always speaks


def test_undo_restores_the_rotation_and_the_clock(speaking: Any) -> None:
    """Redoing the undone line gives exactly the same reply: same sentence (the template
    rotation is back), same times (the session clock keeps its origin), same state after."""
    import dataclasses

    now = [100.0]
    for started_at in (100.0, None):
        s = Session(speaking, ["alice", "bob"], explain=False, clock=lambda: now[0],
                    started_at=started_at)
        m = DialogueManager(s, generator=TemplateGenerator("generic"), scenario="generic")
        for speaker, text in LINES[:3]:
            now[0] += 5.0
            m.handle_utterance(speaker, text)
        now[0] += 5.0
        cp = checkpoint(m)
        history = [cp]
        first = m.handle_utterance("bob", "What do you think?")
        transcript, after = list(m.session.transcript), manager_state(m)
        m = undo(m, history)
        assert manager_state(m) == cp.state and m.session.n_turns == cp.n_turns
        assert m.session.last_decision is cp.last_decision
        again = m.handle_utterance("bob", "What do you think?")
        assert again.robot is not None and first.robot is not None
        assert again.human == first.human and again.robot.turn == first.robot.turn
        assert again.decision == dataclasses.replace(first.decision,
                                                     latency_ms=again.decision.latency_ms)
        assert list(m.session.transcript) == transcript and manager_state(m) == after


def test_shell_undo_of_every_turn_removes_the_record(bundle: Any, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "rec.csv"
    script = "alice: Hello robot!\nbob: Where is the cafeteria?\n/undo\n"
    rc, out, err = run(monkeypatch, capsys, script, "shell", str(bundle.directory),
                       "--names", "alice,bob", "--record", str(rec))
    assert rc == 0 and err == ""
    assert [t.text for t in read_dataset(rec).conversations[0].turns
            if t.speaker != "robot"] == ["Hello robot!"]
    rc, out, err = run(monkeypatch, capsys, "/undo\n", "shell", str(bundle.directory),
                       "--names", "alice,bob", "--record", str(rec), "--force")
    assert rc == 1 and "nothing to undo" in err  # this shell's session: no line yet
    rc, out, err = run(monkeypatch, capsys, "alice: Hello robot!\n/undo\n", "shell",
                       str(bundle.directory), "--names", "alice,bob", "--record", str(rec),
                       "--force")
    assert rc == 0 and err == "" and "undone; 0 turns remain" in out
    assert not rec.exists() and not decisions_path(rec).exists()  # equal to the session


def test_export_writes_the_table_and_its_decisions_or_neither(
        bundle: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    import hibridge._atomic as atomic
    from hibridge.outputs import OutputError

    m = _manager(bundle)
    m.handle_utterance("alice", "Hello robot!")
    half = tmp_path / "half.csv"
    decisions_path(half).mkdir()
    with pytest.raises(OutputError, match="half.decisions.jsonl: is a directory"):
        export_session(m, half)
    assert not half.exists()
    # the second rename fails: the first file gets its old contents back
    table = tmp_path / "s.csv"
    export_session(m, table)
    old = (table.read_bytes(), decisions_path(table).read_bytes())
    m.handle_utterance("bob", "Where is the cafeteria?")
    real = os.replace

    def replace(src: Any, dst: Any) -> None:
        if Path(dst) == decisions_path(table) and str(src).endswith(".tmp"):
            raise OSError(28, "No space left on device")  # the new file, not the rollback
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OutputError) as e:
        export_session(m, table)
    assert str(e.value) == (f"{table}: cannot write the export (no space left on the "
                            f"device); nothing was written")
    monkeypatch.setattr(atomic.os, "replace", real)
    assert (table.read_bytes(), decisions_path(table).read_bytes()) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["half.decisions.jsonl", "s.csv",
                                                           "s.decisions.jsonl"]
    export_session(m, table)
    assert len(read_dataset(table).conversations[0].turns) == m.session.n_turns


def test_shell_export_refuses_in_one_line_and_the_session_goes_on(
        bundle: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import hibridge._atomic as atomic

    data = tmp_path / "data.csv"
    data.write_text("precious\n")
    rec, new, full = tmp_path / "rec.csv", tmp_path / "new.csv", tmp_path / "full.csv"
    real = atomic.atomic_write_texts

    def write(files: Any) -> None:
        if any(Path(p).name == "full.csv" for p, _ in files):
            raise OSError(28, "No space left on device")
        real(files)

    monkeypatch.setattr(atomic, "atomic_write_texts", write)
    script = (f"alice: Hello robot!\n/export /sys/x.csv\n/export {data}\n/export {rec}\n"
              f"/export {decisions_path(rec)}\n/export {new}\n/export {new}\n"
              f"/export {new} --force\n/export --force\n/export {full}\n"
              "bob: Where is the cafeteria?\n/quit\n")
    rc, out, err = run(monkeypatch, capsys, script, "shell", str(bundle.directory),
                       "--names", "alice,bob", "--record", str(rec))
    assert rc == 1
    assert err.splitlines() == [
        "line 2: /sys/x.csv: /sys is a system directory; write the session table elsewhere",
        f"line 3: {data}: already exists; /export would replace it: add --force (/export "
        f"{data} --force) or choose another file",
        f"line 4: {rec}: /export would write over the --record files ({rec} and "
        f"{decisions_path(rec)}), which already hold this session; export to another file",
        f"line 5: {decisions_path(rec)}: /export would write over the --record files ({rec} "
        f"and {decisions_path(rec)}), which already hold this session; export to another "
        f"file",
        f"line 7: {new}: already exists; /export would replace it: add --force (/export "
        f"{new} --force) or choose another file",
        "line 9: /export needs a file name, e.g. /export session.csv",
        f"line 10: {full}: cannot write the export (no space left on the device); nothing "
        f"was written",
        "7 lines of the script failed (lines 2, 3, 4, 5, 7, 9, 10); the session went on "
        "without them, so the exit status is 1"]
    assert data.read_text() == "precious\n"
    assert out.count(f"wrote {new} (") == 2  # line 6, and line 8 with --force
    assert not full.exists() and not decisions_path(full).exists()
    # the line after the errors was read and recorded
    assert [t.text for t in read_dataset(rec).conversations[0].turns
            if t.speaker != "robot"] == ["Hello robot!", "Where is the cafeteria?"]


class _Readdressing:
    """LLM-like generation that addresses someone else than the decision did."""

    def __init__(self) -> None:
        self.inner = TemplateGenerator("generic")

    def generate(self, request: Any) -> Any:
        import dataclasses

        g = self.inner.generate(request)
        other = next(h for h in request.speakers if h != request.addressee)
        return dataclasses.replace(g, addressee=other, source="llm")


def test_the_shell_shows_whom_the_robot_addressed(speaking: Any) -> None:
    from rich.console import Console

    from hibridge.commands.shell import _render

    s = Session(speaking, ["alice", "bob"], explain=False)
    m = DialogueManager(s, generator=_Readdressing())
    out = m.handle_utterance("alice", "Hello robot, where is the cafeteria?")
    d, r = out.decision, out.robot
    assert d is not None and r is not None and r.turn.addressee != d.addressee
    buf = io.StringIO()
    _render(out, Console(file=buf, width=300, color_system=None))
    lines = buf.getvalue().splitlines()
    robot_line = next(x for x in lines if x.startswith("  robot -> "))
    assert robot_line.startswith(f"  robot -> {r.turn.addressee} [")
    assert f"    addressee {r.turn.addressee}: chosen by the llm generation (the decision's " \
        f"rule gave {d.addressee}: {d.addressee_reason})" in lines
    assert f"It addressed {r.turn.addressee}: chosen by the llm generation" in why_text(m)


def test_undo_shares_the_loaded_explanations_instead_of_reading_them_again(
        bundle: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    loads: list[Session] = []
    real = Session._load_surrogates
    monkeypatch.setattr(Session, "_load_surrogates", lambda s: loads.append(s) or real(s))
    m = _manager(bundle)
    assert len(loads) == 1
    history = [checkpoint(m)]
    m.handle_utterance(*LINES[0])
    sentinel = object()
    m.session.explainers = Explainers(sentinel)  # as if loaded
    m2 = undo(m, history)
    assert len(loads) == 1  # the rebuild read nothing
    assert m2.session.explainers is m.session.explainers and m2.session.explains
    assert m2.session.explain == m.session.explain and m2.session.explain_reason is None
