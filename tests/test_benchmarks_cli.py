"""The benchmark scripts' command lines (benchmarks/_common.py): ``--help`` describes every
option, a bad argument is argparse's one ``error:`` line with exit 2, a data problem one
``error:`` line with exit 1, and none of them prints a traceback. Nothing here trains."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


def _bench(script: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}"
           f"{os.environ.get('PYTHONPATH', '')}", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(BENCH / script), *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def _error_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr + r.stdout, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1, r.stderr
    return errors[0]


@pytest.mark.parametrize("script", ["data_io.py", "features.py", "defaults.py"])
def test_help_describes_every_option(script: str) -> None:
    r = _bench(script, "--help")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    head = r.stdout.split("options:")[0]
    assert head.rstrip().endswith("."), head  # the docstring's whole first paragraph
    # every option of the listing has a help text: on its line, or indented on the next
    lines = r.stdout.split("options:")[1].split("\n\n")[0].splitlines()
    for i, ln in enumerate(lines):
        if ln.startswith("  -"):
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            assert re.match(r"^  -\S.*?\s{2,}\S", ln) or re.match(r"^ {6,}\S", nxt), ln


@pytest.mark.parametrize(("script", "args"), [
    ("data_io.py", ["--turns", "0"]),
    ("data_io.py", ["10"]),
    ("features.py", ["--scenario", "nope"]),
    ("features.py", ["--repeats", "0"]),
    ("defaults.py", ["--datasets", "nope"]),
    ("defaults.py", ["--candidates", "nope"]),
    ("replay_cv.py", ["missing.csv"]),
    ("replay_cv.py", ["--folds", "1", "x.csv"]),
])
def test_bad_argument_is_one_error_line_exit_2(script: str, args: list[str],
                                               tmp_path: Path) -> None:
    r = _bench(script, *args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert _error_line(r).startswith(f"{script}: error: argument") or "unrecognized" in r.stderr
    assert r.stdout == ""


def test_data_problem_is_one_error_line_exit_1(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("not,a,canonical,table\n1,2,3,4\n")
    r = _bench("replay_cv.py", str(bad), cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert _error_line(r).startswith("error: ")
    assert r.stdout == ""


def test_data_io_measures_the_size_asked_for(tmp_path: Path) -> None:
    r = _bench("data_io.py", "--turns", "50", cwd=tmp_path)  # not a multiple of 40
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert r.stdout.splitlines()[0] == "50 turns in 2 conversations"
    assert [ln.split(":")[1].split()[0] for ln in r.stdout.splitlines()[1:]] == ["50", "50"]
    assert list(tmp_path.iterdir()) == []  # writes nothing where it runs


def test_defaults_refuses_a_held_out_scenario_outside_the_final_check(tmp_path: Path) -> None:
    r = _bench("defaults.py", "--datasets", "mall20,guide40", "--candidates", "none",
               cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert _error_line(r) == ("error: guide40: guide is held out from choosing defaults; run it "
                              "with --final only")
    assert r.stdout == "" and not list(tmp_path.iterdir())
