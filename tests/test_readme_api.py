"""The README's Python example runs as written (on SPRING, with the file it names)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(spring_dataset, tmp_path, monkeypatch, capsys):
    from hibridge.data.io import write_dataset

    block = re.search(r"## Extending.*?```python\n(.*?)```", README.read_text(), re.S)
    assert block, "the README's Extending section has no python example"
    code = block.group(1)
    assert len(code.strip().splitlines()) <= 5
    write_dataset(spring_dataset, tmp_path / "spring.csv")
    monkeypatch.chdir(tmp_path)
    exec(compile(code.replace("max_epochs=50", "max_epochs=3"), "README.md", "exec"), {})
    score = float(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0.0 < score <= 1.0
