"""The README's Python example runs as written (on SPRING, with the file it names)."""

from __future__ import annotations

import re
import sys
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


def _extending_blocks() -> list[str]:
    section = re.search(r"## Extending\n(.*?)\n## ", README.read_text(), re.S)
    assert section, "the README has no Extending section"
    return re.findall(r"```python\n(.*?)```", section.group(1), re.S)


def test_readme_own_hierarchy_example_trains(spring_dataset, capsys):
    """The "Your own hierarchy" block trains a tree whose leaves are listed in another order
    than the columns, on the X, y of the first block; its heads are the tree's."""
    from hibridge.estimators import behaviour_frame

    blocks = [b for b in _extending_blocks() if "Hierarchy.from_spec" in b]
    assert len(blocks) == 1, "the README's Extending section has no hierarchy example"
    X, y, _ = behaviour_frame(spring_dataset)
    code = blocks[0].replace("max_epochs=50", "max_epochs=2, predictive_samples=4, n_members=2")
    namespace = {"X": X, "y": y}
    exec(compile(code, "README.md", "exec"), namespace)
    heads = namespace["model"].hibridge_tags().has_heads
    assert heads and capsys.readouterr().out.strip().splitlines()[-1] == str(sorted(
        ["SPEAK", "INITIATIVE", "RESPONSIVE", "INITIATIVE/ALL", "INITIATIVE/INDIVIDUAL",
         "RESPONSIVE/ALL", "RESPONSIVE/INDIVIDUAL"]))


def test_readme_own_perception_example_is_what_shell_and_serve_load(tmp_path, monkeypatch):
    """The "perception of your own" block, saved as the module it names, is loaded by
    ``--perception my_adapters:QuestionsToRobot`` (the factory shell and serve use) and
    perceives as the README says."""
    from hibridge.runtime.perception import perception_factory

    blocks = [b for b in _extending_blocks() if "class QuestionsToRobot" in b]
    assert len(blocks) == 1, "the README's Extending section has no perception example"
    assert blocks[0].startswith("# my_adapters.py\n")
    (tmp_path / "my_adapters.py").write_text(blocks[0])
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "my_adapters", raising=False)  # another test's module
    line = re.search(r"hibridge shell bundle/ --perception (\S+)", README.read_text())
    assert line and line.group(1) == "my_adapters:QuestionsToRobot"
    perception = perception_factory(line.group(1))()
    asked = perception.perceive("ana", "Ben, is the shop open?", (), ["robot", "ana", "ben"],
                                "robot")
    assert (asked.addressee, asked.source) == ("robot", "mine")
    told = perception.perceive("ana", "Ben, the shop is open.", (), ["robot", "ana", "ben"],
                               "robot")
    assert told.addressee == "ben" and told.source == "mine"
