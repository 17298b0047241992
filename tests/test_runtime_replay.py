"""``hibridge.runtime.replay`` and ``hibridge replay``: recorded conversations through the live
session; gold labels reproduce ``predict``, perceived labels change the decisions."""

from __future__ import annotations

import csv
import io
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import simulated, trained_bundle

from hibridge.cli import main
from hibridge.commands.models import predict_rows
from hibridge.data.io import read_dataset, write_dataset
from hibridge.data.schema import Conversation, Dataset, Turn
from hibridge.errors import DataError
from hibridge.evaluation.metrics import end_to_end, hit_at_k
from hibridge.features import decision_points
from hibridge.runtime.perception import RuleBasedPerception
from hibridge.runtime.replay import replay
from hibridge.runtime.session import Session


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))


def test_gold_replay_equals_predict(bundle: Any) -> None:
    ds = simulated()
    res = replay(bundle, ds)
    dp = decision_points(ds)
    header, rows = predict_rows(bundle, dp)
    assert len(res.points) == len(rows) == len(dp)
    ours = list(csv.DictReader(io.StringIO(res.to_csv())))
    n_cls = len(bundle.classes)
    for mine, theirs in zip(ours, rows, strict=True):
        ref = dict(zip(header, theirs, strict=True))
        for key in ("conversation_id", "after_turn", "speak", "behaviour"):
            assert mine[key] == ref[key]
        # one row through the session vs a batch: float32 GEMMs agree to rounding
        cols = ["p_speak", *(f"p_{c}" for c in bundle.classes)]
        np.testing.assert_allclose([float(mine[c]) for c in cols],
                                   [float(ref[c]) for c in cols], atol=2e-6)
        np.testing.assert_allclose(float(mine["entropy"]), float(ref["entropy"]), atol=2e-5)
        probs = [float(ref[f"p_{c}"]) for c in bundle.classes]
        assert mine["top1"] == bundle.classes[int(np.argmax(probs))]
        assert mine["decided_speak"] == str(int(float(ref["p_speak"])
                                                >= bundle.gate.threshold))
    assert n_cls == 10
    # the summary is the metrics module's numbers on the same arrays
    a = res.arrays()
    lab = a["y"] >= 0
    s = res.summary()
    assert s["hit@1"] == hit_at_k(a["proba"][lab], a["y"][lab], 1)
    assert s["end_to_end"] == end_to_end(a["p_speak"], bundle.gate.threshold, a["proba"],
                                         a["speak"], a["y"])
    assert s["perception_fine_act"] == 1.0 and s["perception_addressee"] == 1.0


def test_session_features_equal_the_batch_encoder(bundle: Any) -> None:
    """Exactly the offline features at every point (the premise of the equality above)."""
    conv = simulated().conversations[0]
    dp = decision_points([conv])
    s = Session(bundle, list(conv.humans), explain=False)
    for i, t in enumerate(conv.turns):
        assert np.array_equal(s.state.features(), dp.X[i])
        s.observe(t)


def test_a_name_spelt_decomposed_in_the_table_is_one_person_in_the_replay(bundle: Any) -> None:
    """A table whose names are not in NFC ("Zoe" + U+0308) replays as the same conversation:
    the session keeps one spelling of a name for its participants and for every turn it
    observes, so the person keeps one slot (it had become a fourth person, refused)."""
    conv = simulated().conversations[0]
    old = conv.humans[0]
    zoe = "Zoe\u0308"

    def renamed(name: str | None) -> str | None:
        return zoe if name == old else name

    odd = replace(conv, turns=[replace(t, speaker=renamed(t.speaker),
                                       addressee=renamed(t.addressee)) for t in conv.turns])
    assert len(odd.humans) == 3 and zoe in odd.humans
    res = replay(bundle, Dataset([odd]))
    ref = replay(bundle, Dataset([conv]))
    a, b = res.arrays(), ref.arrays()
    assert len(res.points) == len(ref.points)
    np.testing.assert_array_equal(a["p_speak"], b["p_speak"])
    np.testing.assert_array_equal(a["proba"], b["proba"])
    assert [p.behaviour for p in res.points] == [p.behaviour for p in ref.points]


def test_rules_replay_perceives_human_turns_and_keeps_robot_turns(bundle: Any) -> None:
    ds = simulated()
    gold = replay(bundle, ds)
    rules = replay(bundle, ds, RuleBasedPerception())
    assert rules.perception == "rules"
    assert rules.human_turns == gold.human_turns > 0
    s = rules.summary()
    assert 0.0 < s["perception_fine_act"] < 1.0  # the rules are imperfect on this data
    # the robot's own turns keep their labels: the previous-turn columns agree on them
    for p in rules.points:
        if p.after_turn and ds.by_id(p.conversation_id).turns[p.after_turn - 1].speaker \
                == "robot":
            assert p.previous_perceived == p.previous_gold
    # different inputs, different decisions somewhere
    diff = [a.decision.p_speak != b.decision.p_speak
            for a, b in zip(gold.points, rules.points, strict=True)]
    assert any(diff)
    # the first decision of every conversation sees no turn yet: identical
    firsts = [(a, b) for a, b in zip(gold.points, rules.points, strict=True)
              if a.after_turn == 0]
    assert len(firsts) == len(ds)
    assert all(a.decision.p_speak == b.decision.p_speak for a, b in firsts)


def _t(i: int, speaker: str, addressee: str | None, act: str, start: float, end: float,
       text: str = "x") -> Turn:
    return Turn(i, speaker, addressee, act, start, end, text)


def test_live_windows_follow_the_turn_taker(bundle: Any) -> None:
    turns = [
        _t(0, "ann", "robot", "Factual Question", 0.0, 1.0),     # before: start
        _t(1, "robot", "ann", "Positive Answer", 3.5, 4.0),      # 2.5 s after ann: turn_end
        _t(2, "ann", "robot", "Comment", 5.0, 5.5),              # 1 s after robot: robot_floor
        _t(3, "bob", "ann", "Statement", 6.0, 7.0),              # 0.5 s after ann: overlap
        _t(4, "robot", "ALL", "Statement", 8.0, 9.0),            # 1 s after bob: overlap
        _t(5, "robot", "ALL", "Offer", 12.5, 13.0),              # 3.5 s after robot: floor_open
    ]
    ds = Dataset([Conversation("c", turns)])
    res = replay(bundle, ds)
    assert [p.live_window for p in res.points] == ["start", "turn_end", "robot_floor",
                                                   "overlap", "overlap", "floor_open"]
    # the robot speaking next always counts as a live decision
    assert [p.live_decides for p in res.points] == [True, True, False, False, True, True]
    assert res.summary(live_only=True)["decision_points"] == 4
    untimed = Dataset([Conversation("u", turns, timing="estimated")])
    assert {p.live_window for p in replay(bundle, untimed).points} == {"untimed"}


def test_replay_errors(bundle: Any) -> None:
    with pytest.raises(DataError, match="no conversation 'nope'"):
        replay(bundle, simulated(), conversation="nope")
    with pytest.raises(DataError, match="no conversations"):
        replay(bundle, Dataset([]))


def test_replay_cli(bundle: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                    capsys: pytest.CaptureFixture[str]) -> None:
    ds = simulated()
    data = tmp_path / "d.csv"
    one = Dataset([replace(ds.conversations[0])])
    write_dataset(one, data)
    out = tmp_path / "r.csv"
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    rc = main(["replay", str(bundle.directory), str(data), "--perception", "rules",
               "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "perception rules" in text and "Hit@1" in text and "end-to-end" in text
    assert "perception on the human turns: fine act" in text
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == len(ds.conversations[0])
    assert {"top1", "p_top1", "entropy", "mutual_information", "decided_addressee",
            "live_window"} <= set(rows[0])
    # the table is the library's replay of that file with the rules perceiving (which
    # misread some turns here: not the gold replay under another name)
    want = replay(bundle, read_dataset(data), RuleBasedPerception(), perception_name="rules")
    assert out.read_text() == want.to_csv()
    assert want.summary()["perception_fine_act"] < 1.0
    rc = main(["replay", str(bundle.directory), str(data), "--perception", "nonsense"])
    err = capsys.readouterr().err
    assert rc == 1 and "--perception 'nonsense'" in err
    rc = main(["replay", str(bundle.directory), str(data), "--conversation", "zzz"])
    assert rc == 1 and "no conversation 'zzz'" in capsys.readouterr().err


def test_perceived_replay_of_a_table_without_text_is_refused(
        bundle: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Perception reads text: a table without it is refused (as train-tagger refuses it),
    not scored on empty strings; gold perception needs no text."""
    conv = simulated().conversations[0]
    bare = Dataset([replace(conv, turns=[replace(t, text="") for t in conv.turns])])
    with pytest.raises(DataError) as e:
        replay(bundle, bare, RuleBasedPerception(), perception_name="rules")
    assert str(e.value) == ("<input>: no text in its human turns; perception rules reads the "
                            "text of each turn: replay it with gold perception (--perception "
                            "gold, the data's own labels)")
    assert len(replay(bundle, bare).points) == len(conv.turns)
    data = tmp_path / "notext.csv"
    with data.open("w", newline="") as fh:  # no text column at all
        w = csv.writer(fh)
        w.writerow(["conversation_id", "turn", "speaker", "addressee", "dialogue_act", "start",
                    "end"])
        for t in conv.turns:
            w.writerow([conv.conversation_id, t.turn, t.speaker, t.addressee or "",
                        t.dialogue_act, t.start, t.end])
    assert main(["replay", str(bundle.directory), str(data), "--perception", "rules"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == (f"error: {data}: no text in its human turns; perception rules "
                           "reads the text of each turn: replay it with gold perception "
                           "(--perception gold, the data's own labels)")
    assert main(["replay", str(bundle.directory), str(data)]) == 0
    assert "perception gold" in capsys.readouterr().out
