"""The data commands via ``hibridge.cli.main``: exit codes, printed figures, no partial output."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from _helpers_data import build_ami, build_spring

from hibridge.cli import main
from hibridge.data.io import meta_path, read_dataset
from hibridge.data.schema import COLUMNS
from hibridge.simulation import bayes_optimal_hits

H = ",".join(COLUMNS)
TABLE = [H,
         "c1,1,robot,ALL,Offer,0,1,Hello",
         "c1,2,Ann,robot,Factual Question,1,2,Where?",
         "c1,3,robot,Ann,Positive Answer,2,3,There.",
         "c1,4,Bob,Ann,Comment,3,4,Ok",
         "c2,1,Cid,robot,Statement,0,1,Hi",
         "c2,2,robot,,Comment,1,2,Hm"]


def table(tmp_path: Path, rows: list[str] = TABLE, name: str = "t.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return p


def test_validate_ok(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(table(tmp_path))]) == 0
    assert capsys.readouterr().out.strip() == "ok: 2 conversations, 6 turns"


def test_validate_lists_every_problem_and_exits_1(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    p = table(tmp_path, [H, "c1,1,robot,ALL,Offer,0,1,Hello",
                         "c1,1,Ann,robot,Chit chat,1,2,x", "c1,3,Ann,robot,Comment,3,2.5,y"])
    assert main(["validate", str(p)]) == 1
    cap = capsys.readouterr()
    assert cap.out.splitlines() == [
        f"{p}:3: duplicate turn 1 of conversation 'c1' (first at line 2)",
        f"{p}:4: end 2.5 < start 3.0",
    ]
    assert "error: 2 problems in" in cap.err


def test_validate_robot_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = table(tmp_path, [H, "c,1,ARI,ALL,Offer,0,1,hi", "c,2,Pat,ARI,Comment,1,2,ok"])
    assert main(["validate", str(p)]) == 1
    assert "no turn involves the robot 'robot'" in capsys.readouterr().out
    assert main(["validate", str(p), "--robot", "ARI"]) == 0


def test_stats_prints_counts_and_classes(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    p = table(tmp_path)
    assert main(["stats", str(p)]) == 0
    out = capsys.readouterr().out
    assert "conversations: 2" in out and "turns: 6" in out and "robot turns: 3" in out
    assert "speak ratio: 0.5000" in out
    assert "robot turns with a behaviour label: 2" in out  # c2's robot turn has no addressee
    assert main(["stats", str(p), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["speak_ratio"] == 0.5 and d["robot_turns"] == 3
    assert d["class_counts"]["Question|ALL"] == 1 and d["class_counts"]["Answer|INDIVIDUAL"] == 1
    assert sum(d["class_counts"].values()) == 2 and len(d["class_counts"]) == 10


def test_stats_bad_file_is_an_error_not_a_traceback(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    p = table(tmp_path, [H])
    assert main(["stats", str(p)]) == 1
    assert "no turns: the file has a header but no rows" in capsys.readouterr().err


def test_import_spring_writes_a_valid_table(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    ddir, acts = build_spring(tmp_path)
    out = tmp_path / "out" / "spring.jsonl"
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out", str(out),
                 "--words-per-second", "2", "--min-duration", "0.5"]) == 0
    assert f"wrote {out}: 2 conversations, 6 turns, 3 robot turns" in capsys.readouterr().out
    ds = read_dataset(out)
    assert ds.conversations[0].turns[0].end == pytest.approx(5.0)  # 10 words / 2 w/s
    assert [c.timing for c in ds] == ["estimated", "estimated"]
    assert "max(0.5, words / 2.0)" in json.loads(meta_path(out).read_text())["notes"][0]
    assert main(["validate", str(out)]) == 0


def test_import_spring_failure_writes_nothing(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from _helpers_data import SPRING_ACTS

    ddir, acts = build_spring(tmp_path, acts=[r for r in SPRING_ACTS if not r.startswith("01,02")])
    out = tmp_path / "spring.csv"
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "dialogue_01.txt:2: no dialogue act for turn 02" in err
    assert not out.exists() and not meta_path(out).exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_import_error_names_no_command_that_cannot_check_the_act_table(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`hibridge validate` checks conversation tables, not SPRING's act table: the one line
    gives the next problem instead of sending the user there."""
    from _helpers_data import SPRING_ACTS

    acts = [r.replace("Positive Answer", "Statem") for r in SPRING_ACTS
            if not r.startswith("01,04")]
    ddir, acts_csv = build_spring(tmp_path, acts=acts)
    out = tmp_path / "spring.csv"
    assert main(["import", "spring", str(ddir), "--acts", str(acts_csv), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err == (f"error: {acts_csv}:4: unknown dialogue act 'Statem'; allowed: Statement, "
                   "Factual Question, Opinion Question, Offer, Small Talk, Opinion, Comment, "
                   "Follow Up, Positive Answer, Negative Answer, Other Answer (and 2 more "
                   f"problems; the next: {ddir / 'dialogue_01.txt'}:3: no dialogue act for "
                   f"turn 03 in {acts_csv} (dialogue 1))\n")
    assert not out.exists()


def test_import_spring_help_says_untimed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["import", "spring", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "UNTIMED" in out and "max(MIN_DURATION, words / WORDS_PER_SECOND)" in out
    assert "--words-per-second" in out and "--min-duration" in out


def test_import_ami_and_act_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = build_ami(tmp_path / "ami")
    out = tmp_path / "ami.csv"
    assert main(["import", "ami", str(root), "--out", str(out)]) == 0
    assert f"wrote {out}: 1 conversations, 7 turns, 3 robot turns" in capsys.readouterr().out
    assert main(["validate", str(out)]) == 0
    capsys.readouterr()
    amap = tmp_path / "map.json"
    amap.write_text(json.dumps({"bck": None}))
    out2 = tmp_path / "ami2.csv"
    assert main(["import", "ami", str(root), "--act-map", str(amap), "--out", str(out2),
                 "--robot-role", "ID"]) == 0
    assert f"wrote {out2}: 1 conversations, 6 turns, 2 robot turns" in capsys.readouterr().out
    amap.write_text(json.dumps({"bck": "Chatter"}))
    out3 = tmp_path / "ami3.csv"
    assert main(["import", "ami", str(root), "--act-map", str(amap), "--out", str(out3)]) == 1
    assert "'bck' maps to 'Chatter', not a dialogue act" in capsys.readouterr().err
    assert not out3.exists()


def test_stats_truth_prints_bayes_optimal_hits(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    data, truth = tmp_path / "sim.csv", tmp_path / "truth.jsonl"
    assert main(["simulate", "--scenario", "mall", "--conversations", "4", "--seed", "3",
                 "--out", str(data), "--truth", str(truth)]) == 0
    capsys.readouterr()
    assert main(["stats", str(data), "--truth", str(truth), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    hits = d["bayes_optimal"]
    assert 0 < hits["hit@1"] <= hits["hit@3"] <= hits["hit@5"] <= 1
    # the numbers of the truth against this table's own labels (its decision points)
    assert hits == bayes_optimal_hits(truth, dataset=read_dataset(data))
    assert set(hits) == {"hit@1", "hit@3", "hit@5",
                         "empirical_hit@1", "empirical_hit@3", "empirical_hit@5"}
    assert main(["stats", str(data), "--truth", str(truth)]) == 0
    out = capsys.readouterr().out
    assert f"bayes-optimal hit@1: {hits['hit@1']:.4f}" in out


def test_real_spring_through_the_cli(datasets_dir: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    d = datasets_dir / "spring-hospital"
    out = tmp_path / "spring.csv"
    assert main(["import", "spring", str(d / "dialogues"), "--acts",
                 str(d / "dialogue_acts.csv"), "--out", str(out)]) == 0
    assert main(["validate", str(out)]) == 0
    assert main(["stats", str(out), "--json"]) == 0
    lines = capsys.readouterr().out
    d = json.loads(lines[lines.index("{"):])
    assert (d["conversations"], d["turns"], d["robot_turns"]) == (25, 790, 288)
    assert d["speak_ratio"] == pytest.approx(288 / 790)
