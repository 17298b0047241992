"""End to end on real (small, shallow) networks trained on simulated data: ``hibridge
surrogates`` and ``hibridge explain`` through ``hibridge.cli.main``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from hibridge.cli import main
from hibridge.data.io import write_dataset
from hibridge.explain import WHAT_HEADING, WHO_HEADING, load_surrogates
from hibridge.explain.surrogates import SURROGATE_DIR
from hibridge.models.bundle import load_bundle, train_bundle
from hibridge.simulation import simulate

pytestmark = pytest.mark.slow

#: shallow, briefly trained nets: enough to be a real model, fast enough for CI on 2 cores
PARAMS = {"gate": {"max_epochs": 12, "hidden_units": 16, "aug_copies": 0},
          "behaviour": {"max_epochs": 12, "hidden_units": 16, "aug_copies": 0}}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("explain_cli")
    ds, _ = simulate("mall", 16, seed=3)
    data = root / "mall.csv"
    write_dataset(ds, data)
    out = {"data": data}
    for structure in ("flat", "addressee-first"):
        b = train_bundle(ds, structure, "deterministic", PARAMS, seed=0)
        b.save(root / structure)
        out[structure] = root / structure
    return out


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_explain_without_surrogates_says_what_to_do(world: dict[str, Path],
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["explain", str(world["flat"]), str(world["data"]),
                        "--conversation", "mall-00000", "--after-turn", "3"], capsys)
    assert code == 1
    assert "the bundle has no surrogate trees; run `hibridge surrogates" in " ".join(err.split())


@pytest.mark.parametrize("structure", ["flat", "addressee-first"])
def test_surrogates_command_reports_held_out_fidelity(world: dict[str, Path], structure: str,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    bundle = world[structure]
    code, out, _ = run(["surrogates", str(bundle), str(world["data"]), "--max-depth", "3",
                        "--no-plots", "--single-split"], capsys)
    assert code == 0, out
    assert "surrogate fidelity" in out and "held-out fidelity by tree depth" in out
    assert "on the held-out 25% of the real points" in " ".join(out.split())
    assert re.search(r"wrote .*surrogates \(\d+ trees\)", out)
    ss = load_surrogates(bundle, load_bundle(bundle).hierarchy)
    heads = ["SPEAK"] if structure == "flat" else list(load_bundle(bundle).hierarchy
                                                       .internal_nodes)
    assert list(ss.trees) == ["GATE", *heads]
    gate = ss.reports["GATE"]
    # held-out rows are a quarter of the decision points, disjoint from the fitted ones
    assert gate.n_holdout == pytest.approx(0.25 * ss.n_points, abs=1)
    assert gate.n_train + gate.n_holdout == ss.n_points
    # measured on this config (distilled trees): gate ~0.9, SPEAK 0.55-0.7 (flat, 10 classes) /
    # 0.8-0.9 (addressee-first root), other heads 0.6-0.95; thresholds leave headroom
    assert gate.fidelity >= 0.8
    if structure == "flat":
        assert ss.reports["SPEAK"].fidelity >= 0.4
        # a loaded bundle lists its classes in another order than the network's columns:
        # the one tree's labels must still be the network's (joint = that tree's fidelity)
        assert ss.joint_fidelity == pytest.approx(ss.reports["SPEAK"].fidelity)
    else:
        assert ss.joint_fidelity >= 0.5
        assert ss.reports["SPEAK"].fidelity >= 0.7
        assert np.mean([ss.reports[h].fidelity for h in heads]) >= 0.6
    for r in ss.reports.values():
        assert sorted(r.depth_table) == list(range(1, 9))
        if r.depth == 0:  # the network never varies this head here: a one-leaf tree
            assert r.n_leaves == 1
        else:
            assert r.depth_table[r.depth] == pytest.approx(r.fidelity)
        assert r.depth <= 3 and r.n_synthetic > 0


def test_surrogates_command_cross_fits_by_default(world: dict[str, Path],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    bundle = world["addressee-first"]
    code, out, _ = run(["surrogates", str(bundle), str(world["data"]), "--max-depth", "3",
                        "--no-plots", "--json"], capsys)
    assert code == 0, out
    doc = json.loads(out)
    assert doc["folds"] == 4
    ss = load_surrogates(bundle, load_bundle(bundle).hierarchy)
    assert ss.folds == 4
    robot = ss.reports["SPEAK"].n_holdout
    for rep in ss.reports.values():
        # every real point judged once, by the trees of the fold fitted without it; the
        # trees kept are fitted on all of them
        n = ss.n_points if rep.name == "GATE" else robot
        assert rep.n_holdout == rep.n_train == n == sum(rep.fold_n_holdout)
        assert len(rep.fold_n_holdout) == 4
        assert max(rep.fold_n_holdout) - min(rep.fold_n_holdout) <= 0.1 * n
        assert rep.fidelity == pytest.approx(
            sum(f * k for f, k in zip(rep.fold_fidelity, rep.fold_n_holdout, strict=True)) / n)
    code, out, _ = run(["surrogates", str(bundle), str(world["data"]), "--max-depth", "3",
                        "--no-plots"], capsys)
    assert code == 0
    assert "every real point, each judged by the trees of the 4 folds fitted without it" in \
        " ".join(out.split())


def test_depth_table_stars_a_tree_kept_at_depth_0() -> None:
    """A tree that is one leaf is stored at depth 0, which the curve (depths 1..8) does not
    cut at: the table gets a depth-0 column with its held-out fidelity, starred."""
    from types import SimpleNamespace

    from hibridge.commands.explain import depth_cells
    from hibridge.explain.surrogates import TreeReport

    def report(name: str, depth: int, fidelity: float, table: dict[int, float]) -> TreeReport:
        return TreeReport(name=name, classes=("a", "b"), depth=depth, n_leaves=depth + 1,
                          fidelity=fidelity, train_fidelity=1.0, routed_fidelity=1.0,
                          n_train=10, n_holdout=10, n_routed=10, depth_table=table)

    ss = SimpleNamespace(reports={"SPEAK": report("SPEAK", 2, 0.93, {1: 0.9, 2: 0.93}),
                                  "INDIVIDUAL": report("INDIVIDUAL", 0, 0.99,
                                                       {1: 0.99, 2: 0.99})})
    assert depth_cells(ss) == ([0, 1, 2], {"SPEAK": ["-", "90%", "93%*"],
                                           "INDIVIDUAL": ["99%*", "99%", "99%"]})
    # no tree at depth 0: no such column
    ss.reports["INDIVIDUAL"] = report("INDIVIDUAL", 1, 0.99, {1: 0.99, 2: 0.99})
    assert depth_cells(ss) == ([1, 2], {"SPEAK": ["90%", "93%*"],
                                        "INDIVIDUAL": ["99%*", "99%"]})


@pytest.mark.parametrize("structure", ["flat", "addressee-first"])
def test_explain_prints_decision_paths_and_narration(world: dict[str, Path], structure: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    bundle = world[structure]
    if not (bundle / SURROGATE_DIR).exists():
        assert main(["surrogates", str(bundle), str(world["data"]), "--no-plots"]) == 0
        capsys.readouterr()
    code, out, err = run(["explain", str(bundle), str(world["data"]), "--conversation",
                          "mall-00001", "--after-turn", "4", "--contrastive", "--names",
                          "left,right", "--format", "paper"], capsys)
    assert code == 0, err
    assert re.search(r"p\(speak\) = \d\.\d{3} \(threshold \d\.\d\d\) -> (speak|stay silent)",
                     out)
    assert re.search(r"uncertainty: entropy \d\.\d{3} nats, mutual information \d\.\d{3} nats",
                     out)
    lines = out.splitlines()
    assert "Predicted class: " in out and "-" * 40 in lines
    # a shown path ends in a leaf of the decision's class, or says the (depth-3) tree has none
    assert any(re.fullmatch(r"=> (Leaf node \d+: predict class|no leaf of this surrogate "
                            r"predicts) [A-Z /]+", ln) for ln in lines), out
    if structure == "flat":
        assert "Decision path for head" not in out
    else:
        assert "Decision path for head 'SPEAK':" in lines
    i = lines.index(WHO_HEADING)
    assert lines[i + 3] == WHAT_HEADING
    assert lines[i + 1].startswith(("The robot decided to ", "Had it spoken, the robot"))
    assert "Why " in out and "rather than" in out
    assert "z-score" not in out and "= 0.000 <=" not in out  # raw values, in real units


def test_default_text_is_for_a_person(world: dict[str, Path],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    bundle = world["addressee-first"]
    if not (bundle / SURROGATE_DIR).exists():
        assert main(["surrogates", str(bundle), str(world["data"]), "--no-plots"]) == 0
        capsys.readouterr()
    for turn in (3, 6, 9):
        code, out, err = run(["explain", str(bundle), str(world["data"]), "--conversation",
                              "mall-00002", "--after-turn", str(turn)], capsys)
        assert code == 0, err
        lines = out.splitlines()
        # a simulated table numbers its turns from 0: the header says which one is last
        assert lines[0] == (f"conversation mall-00002, after turn {turn} (the last of them is "
                            f"turn {turn - 1} in the file)")
        assert lines[1].startswith("recent speakers (oldest first): ")
        assert not lines[1].rstrip().endswith(",")
        assert [ln.split("?")[0] for ln in lines[3::2]] == ["Who", "What",
                                                            "Why not the runner-up"]
        assert lines[4::2] == ["", ""]  # a blank line between the paragraphs
        assert not re.search(r"seq_chunk|global_|part_\d|\bROBOT\b|INDIVIDUAL|RESPONSIVE|"
                             r"INITIATIVE|Predicted class", out)
    code, out, err = run(["explain", str(bundle), str(world["data"]), "--conversation",
                          "mall-00002", "--after-turn", "3", "--gate-path"], capsys)
    assert code == 0, err
    paras = out.splitlines()[3::2]
    assert [ln.split("?")[0] for ln in paras] == ["Who", "Why now", "What",
                                                  "Why not the runner-up"]
    assert paras[1].startswith(("Why now? The robot speaks now", "Why now? The robot stays "
                                                                 "silent now"))
    # --json carries the same paragraph (it was left out)
    code, out, err = run(["explain", str(bundle), str(world["data"]), "--conversation",
                          "mall-00002", "--after-turn", "3", "--gate-path", "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["why_now"]["text"] == paras[1]


def test_explain_refuses_a_looping_surrogate_tree(world: dict[str, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A crafted surrogate file whose child links loop is refused at load (exit 1, one clear
    line), instead of making explain hang."""
    import shutil
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from test_explain_surrogates import forge

    bundle = world["addressee-first"]
    if not (bundle / SURROGATE_DIR).exists():
        assert main(["surrogates", str(bundle), str(world["data"]), "--no-plots"]) == 0
        capsys.readouterr()
    copy = tmp_path / "b"
    shutil.copytree(bundle, copy)
    forge(copy / SURROGATE_DIR, "ancestor")
    code, _, err = run(["explain", str(copy), str(world["data"]), "--conversation",
                        "mall-00002", "--after-turn", "5"], capsys)
    assert code == 1
    assert "the child links loop or join" in " ".join(err.split())
    assert "Traceback" not in err


def test_explain_json_and_llm_fallback(world: dict[str, Path], capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    bundle = world["addressee-first"]
    if not (bundle / SURROGATE_DIR).exists():
        assert main(["surrogates", str(bundle), str(world["data"]), "--no-plots"]) == 0
        capsys.readouterr()
    for var in [v for v in __import__("os").environ if v.startswith("HIBRIDGE_LLM")]:
        monkeypatch.delenv(var)
    code, out, err = run(["explain", str(bundle), str(world["data"]), "--conversation",
                          "mall-00002", "--after-turn", "5", "--json", "--narrator", "llm",
                          "--contrastive"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["conversation_id"] == "mall-00002" and doc["after_turn"] == 5
    assert [p["head"] for p in doc["paths"]][0] == "SPEAK"
    assert len(doc["decision"]["top"]) == 3
    assert 0.0 <= doc["decision"]["p_speak"] <= 1.0
    assert doc["narration"]["source"] == "template"
    assert "no LLM endpoint configured" in doc["narration"]["fallback_reason"]
    assert doc["contrast"]["chosen"] == doc["decision"]["top"][0]["class"]
    assert doc["gate_path"]["head"] == "GATE"


@pytest.mark.parametrize(("args", "message"), [
    (["--conversation", "nope", "--after-turn", "1"], "unknown conversation 'nope'"),
    (["--conversation", "mall-00000", "--after-turn", "999"],
     "--after-turn 999 is out of range: conversation 'mall-00000' has"),
    (["--conversation", "mall-00000", "--after-turn", "2", "--narrator", "gpt"],
     "unknown --narrator 'gpt'"),
    (["--conversation", "mall-00000", "--after-turn", "2", "--names", "left"],
     "but --names gives 1; give one name per person"),
])
def test_explain_errors(world: dict[str, Path], capsys: pytest.CaptureFixture[str],
                        args: list[str], message: str) -> None:
    bundle = world["addressee-first"]
    if not (bundle / SURROGATE_DIR).exists():
        assert main(["surrogates", str(bundle), str(world["data"]), "--no-plots"]) == 0
        capsys.readouterr()
    code, _, err = run(["explain", str(bundle), str(world["data"]), *args], capsys)
    assert code == 1
    assert message in " ".join(err.split())


def test_a_name_too_many_is_refused(world: dict[str, Path],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Three names for two people would have the text address someone who is not there."""
    from hibridge.data.io import read_dataset

    two = next(c for c in read_dataset(world["data"]) if len(c.humans) == 2)
    bundle = world["addressee-first"]
    if not (bundle / SURROGATE_DIR).exists():
        assert main(["surrogates", str(bundle), str(world["data"]), "--no-plots"]) == 0
        capsys.readouterr()
    code, _, err = run(["explain", str(bundle), str(world["data"]), "--conversation",
                        two.conversation_id, "--after-turn", "2", "--names",
                        "left,middle,right"], capsys)
    assert code == 1
    assert (f"conversation {two.conversation_id!r} has 2 people" in " ".join(err.split())
            and "--names gives 3; give one name per person" in " ".join(err.split()))


def test_real_spring_dialogues_end_to_end(datasets_dir: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """The real SPRING hospital triads (Pat, Com and the ARI robot): surrogates and an
    explanation that calls the people by their names in the data, or as the user names them."""
    from hibridge.data.importers.spring import import_spring

    root = datasets_dir / "spring-hospital"
    ds = import_spring(root / "dialogues", root / "dialogue_acts.csv")
    data = tmp_path / "spring.csv"
    write_dataset(ds, data)
    b = train_bundle(ds, "addressee-first", "deterministic", PARAMS, seed=0)
    b.save(tmp_path / "b")
    code, out, err = run(["surrogates", str(tmp_path / "b"), str(data), "--no-plots",
                          "--single-split"], capsys)
    assert code == 0, err
    ss = load_surrogates(tmp_path / "b")
    assert ss.reports["SPEAK"].n_train + ss.reports["SPEAK"].n_holdout == \
        int(sum(c.robot_turns for c in ds))
    conv = ds.conversations[0]
    code, out, err = run(["explain", str(tmp_path / "b"), str(data), "--conversation",
                          conv.conversation_id, "--after-turn", "4", "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    humans = list(conv.humans)
    assert set(doc["participant_names"].values()) == {"robot", *humans}
    assert set(doc["speaker_list"]) <= {"robot", *humans}
    assert len(doc["speaker_list"]) == 4
    code, out, err = run(["explain", str(tmp_path / "b"), str(data), "--conversation",
                          conv.conversation_id, "--after-turn", "4", "--names", "left,right",
                          "--format", "paper"], capsys)
    assert code == 0, err
    text = out[out.index(WHO_HEADING):]
    for h in humans:
        assert h not in text.split("Why ")[0]
