"""Every command's --help ends with examples, and every example is a valid command line of
that command (its options and arguments parse)."""

from __future__ import annotations

import shlex
from typing import Any

import pytest
import typer

from hibridge.cli import app, main
from hibridge.commands._examples import EXAMPLES


def _commands() -> dict[str, Any]:
    """Every command and group of the CLI by its path (``"import spring"``)."""
    root = typer.main.get_command(app)
    out: dict[str, Any] = {}

    def walk(cmd: Any, path: str) -> None:
        if path:
            out[path] = cmd
        if hasattr(cmd, "commands"):  # a group (typer may vendor its own click)
            for name, sub in cmd.commands.items():
                walk(sub, f"{path} {name}".strip())

    walk(root, "")
    return out


def test_every_command_has_examples() -> None:
    assert sorted(_commands()) == sorted(EXAMPLES)


@pytest.mark.parametrize("path", sorted(EXAMPLES))
def test_help_ends_with_parsable_examples(path: str, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    assert main([*path.split(), "--help"]) == 0
    out = capsys.readouterr().out
    assert "Examples:" in out
    for line in EXAMPLES[path]:
        assert line in out, line
        args = shlex.split(line)
        assert args[0] == "hibridge"
        words = args[1:]
        cmd: Any = typer.main.get_command(app)
        while hasattr(cmd, "commands"):  # descend to the command the example runs
            cmd = cmd.commands[words.pop(0)]
        # parsing checks every option name, value type and required argument
        cmd.make_context(path, list(words), resilient_parsing=False)


@pytest.mark.parametrize("path", sorted(EXAMPLES))
def test_examples_read_whole_in_an_80_column_terminal(path: str,
                                                     capsys: pytest.CaptureFixture[str],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Each example fits the help panel of an 80-column terminal on one line: wrapped, the
    second line of one looked like an example of its own."""
    monkeypatch.setenv("COLUMNS", "80")
    assert main([*path.split(), "--help"]) == 0
    out = capsys.readouterr().out
    for line in EXAMPLES[path]:
        assert len(line) <= 76 and line in out, line


def test_python_dash_m_runs_the_same_command_line() -> None:
    """``python -m hibridge`` (no scripts directory on the PATH) is the ``hibridge`` CLI: its
    version, and a usage error's exit code and one-line message."""
    import subprocess
    import sys

    import hibridge

    ok = subprocess.run([sys.executable, "-m", "hibridge", "--version"], capture_output=True,
                        text=True, timeout=60)
    assert (ok.returncode, ok.stdout.strip()) == (0, f"hibridge {hibridge.__version__}")
    bad = subprocess.run([sys.executable, "-m", "hibridge", "no-such-command"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no-such-command" in bad.stderr


@pytest.mark.parametrize("argv", [[], ["import"]])
def test_a_bare_group_prints_its_help_and_no_empty_error(argv: list[str],
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    """``hibridge`` or ``hibridge import`` alone shows the help (as click does, exit 2); the
    one-line usage error had added "error: ; see `hibridge --help`" below it."""
    from hibridge.cli import main

    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert "Usage: hibridge" in out and "error" not in err


def test_the_command_list_gives_each_command_one_line(capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """`hibridge --help` lists every top-level command with its one-line summary, one line
    each in a 100-column terminal (the docstrings' first paragraphs ran to 5 lines), and the
    command's own --help still has the whole first paragraph."""
    from hibridge.cli import SUMMARIES

    top = {path for path in _commands() if " " not in path}
    assert set(SUMMARIES) == top
    monkeypatch.setenv("COLUMNS", "100")
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    listed = [line for line in out.splitlines() if line.startswith("│ ")
              and line.split()[1] in top]
    assert [line.split()[1] for line in listed] == list(SUMMARIES)
    for line in listed:
        name = line.split()[1]
        assert line.strip("│ ").split(None, 1)[1].strip() == SUMMARIES[name]
    assert main(["predict", "--help"]) == 0
    assert "0 only for a single deterministic" in " ".join(capsys.readouterr().out.split())


def test_tune_examples_name_models_tune_accepts() -> None:
    """Parsing cannot tell: `--model logreg` parsed, then tune refused it ("cannot tune")."""
    from hibridge.tuning import TUNABLE_MODELS

    for line in EXAMPLES["tune"]:
        words = shlex.split(line)
        flag = next(i for i, w in enumerate(words) if w in ("--model", "-m"))
        assert words[flag + 1] in TUNABLE_MODELS, line


@pytest.mark.parametrize("command", ["serve", "train", "tune", "train-tagger"])
def test_help_piped_to_a_file_cuts_no_option_name_or_value(command: str) -> None:
    """Piped or redirected (no terminal, no COLUMNS), rich drew the help 80 columns wide and
    cut names and values with "…" (``--max-sessions-per-cl…``, ``hibridge-sessions.sqli…``,
    the list of ``--model`` values)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "TERMINAL_WIDTH")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1] / "src")
    r = subprocess.run([sys.executable, "-m", "hibridge.cli", *command.split(), "--help"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Usage: hibridge" in r.stdout and "…" not in r.stdout, r.stdout
