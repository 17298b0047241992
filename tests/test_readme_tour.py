"""The README is a test: every ``hibridge ...`` command of its "CLI tour" section runs, in
order, on small simulated data, so a README command can never fail again.

Only sizes and epochs are changed, by the table ``SUBSTITUTIONS`` (regex -> replacement) and
``EXTRA_ARGS`` (subcommand -> arguments appended). Optional parts written ``[--flag ...]`` are
left out. The documented rules for what cannot run here (``RULES``):

- a command using ``--storage postgresql://`` is skipped (it needs a PostgreSQL server);
- ``--baselines all`` runs as ``--baselines offline`` (the llm baseline needs an endpoint);
- ``shell`` reads one scripted line on stdin;
- ``serve`` runs in a subprocess on a free port until ``/health`` answers, then is stopped;
- placeholders ``DIALOGUE_DIR`` / ``dialogue_acts.csv`` / ``ANNOTATION_DIR`` are tiny corpora.

A command added to the tour later (``replay``, ``train-tagger``...) is picked up
automatically; give it a row in these tables if it needs smaller sizes.
"""

from __future__ import annotations

import io
import os
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from _helpers_data import build_ami, build_spring

from hibridge.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"

#: (pattern, replacement) applied to every command, in order; {name} fields are filled in.
SUBSTITUTIONS: list[tuple[str, str]] = [
    (r"--conversations \d+", "--conversations 12"),
    (r"--folds \d+", "--folds 2"),
    (r"--trials \d+", "--trials 2"),
    (r"--port \d+", "--port {port}"),
    (r"--baselines all\b", "--baselines offline"),
    (r"\bDIALOGUE_DIR\b", "{spring_dir}"),
    (r"--acts dialogue_acts\.csv", "--acts {spring_acts}"),
    (r"\bANNOTATION_DIR\b", "{ami_dir}"),
]
#: subcommand -> (arguments appended, unless the option is already given)
EXTRA_ARGS: dict[str, list[list[str]]] = {
    "train": [["--set", "max_epochs=2"]],
    "evaluate": [["--folds", "2"], ["--params", "{params}"], ["--workers", "1"]],
    "tune": [["--folds", "2"], ["--max-epochs", "2"]],
}
#: Commands skipped here, with the reason (pattern -> reason).
SKIP: dict[str, str] = {r"--storage postgresql://": "needs a PostgreSQL server"}
#: Epoch cap for every model `evaluate` trains (gate, behaviour models, the Gillet GNN).
PARAMS = "gate:\n  max_epochs: 2\nbehaviour:\n  max_epochs: 2\ngillet:\n  max_epochs: 2\n"


def tour_commands(text: str) -> list[str]:
    """The ``hibridge ...`` lines of the README's CLI tour section, continuations joined,
    comments and ``[--optional ...]`` parts removed."""
    m = re.search(r"^## CLI tour\n(.*?)^## ", text, flags=re.S | re.M)
    assert m, "README has no '## CLI tour' section"
    lines = m.group(1).splitlines()
    commands: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if not line.startswith("hibridge "):
            continue
        while line.endswith("\\") and i < len(lines):
            line = line[:-1].rstrip() + " " + lines[i].strip()
            i += 1
        line = re.sub(r"\s+#\s.*$", "", line)           # trailing comment
        line = re.sub(r"\[--[^\]]*\]", "", line)        # optional parts
        commands.append(" ".join(line.split()))
    return commands


def adapt(command: str, fields: dict[str, str]) -> list[str] | None:
    """The command as run here (None = skipped by a rule)."""
    for pattern in SKIP:
        if re.search(pattern, command):
            return None
    for pattern, repl in SUBSTITUTIONS:
        command = re.sub(pattern, repl, command)
    args = shlex.split(command)[1:]
    for extra in EXTRA_ARGS.get(args[0], []):
        if extra[0] not in args:
            args += extra
    return [a.format(**fields) for a in args]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(args: list[str], port: int, cwd: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(README.parent / "src"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "hibridge.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert proc.poll() is None, f"serve exited: {proc.communicate()[1]}"
            try:
                if httpx.get(f"http://127.0.0.1:{port}/health", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise AssertionError("serve did not answer /health within 60 s")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_tour_extraction_is_robust() -> None:
    text = ("## CLI tour\n\n    hibridge a x.csv --out y/   [--raw]   # comment\n"
            "    hibridge replay b/ x.csv --speed 2 \\\n        --out r.jsonl   # later\n"
            "    not a command\n\n## Next\n    hibridge outside\n")
    assert tour_commands(text) == ["hibridge a x.csv --out y/",
                                   "hibridge replay b/ x.csv --speed 2 --out r.jsonl"]
    assert adapt("hibridge train d.csv --out b/", {}) == ["train", "d.csv", "--out", "b/",
                                                         "--set", "max_epochs=2"]
    assert adapt("hibridge tune d --storage postgresql://h/db --out x.yaml", {}) is None


@pytest.mark.slow
def test_every_readme_tour_command_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    commands = tour_commands(README.read_text(encoding="utf-8"))
    assert len(commands) >= 15, commands
    spring_dir, spring_acts = build_spring(tmp_path / "corpora" / "spring")
    ami_dir = build_ami(tmp_path / "corpora" / "ami")
    (tmp_path / "tour-params.yaml").write_text(PARAMS)
    port = _free_port()
    fields = {"spring_dir": str(spring_dir), "spring_acts": str(spring_acts),
              "ami_dir": str(ami_dir), "params": "tour-params.yaml", "port": str(port)}
    monkeypatch.chdir(tmp_path)
    for key in [k for k in os.environ if k.startswith("HIBRIDGE_LLM_")]:
        monkeypatch.delenv(key)
    ran, skipped = [], []
    for command in commands:
        args = adapt(command, fields)
        if args is None:
            skipped.append(command)
            continue
        t0 = time.perf_counter()
        if args[0] == "serve":
            _serve(args, port, tmp_path)
        else:
            if args[0] == "shell":
                monkeypatch.setattr(sys, "stdin", io.StringIO("left: where is the pharmacy?\n"))
            rc = main(args)
            cap = capsys.readouterr()
            assert rc == 0, f"README command failed (exit {rc}): {command}\n  ran: " \
                            f"hibridge {' '.join(args)}\n{cap.err[-3000:]}"
            assert "Traceback" not in cap.err, command
        ran.append((command, time.perf_counter() - t0))
    assert len(skipped) == 1, skipped  # the PostgreSQL one
    print("\n".join(f"{s:6.1f} s  {c}" for c, s in ran))
