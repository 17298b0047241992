"""``hibridge.runtime.tagger``: a trained act + addressee classifier used as perception."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _helpers_runtime import SMALL_PARAMS, simulated, trained_bundle

from hibridge.cli import main
from hibridge.data.io import write_dataset
from hibridge.data.schema import Turn
from hibridge.errors import BundleDamagedError, BundleError, ConfigError, DataError
from hibridge.runtime.perception import Perception, RuleBasedPerception, perception_factory
from hibridge.runtime.replay import replay
from hibridge.runtime.tagger import (
    ALL_ROLE,
    LAST_ROLE,
    OTHER_ROLE,
    ROBOT_ROLE,
    addressee_role,
    cross_validate,
    human_turns,
    load_tagger,
    normalise_text,
    role_to_name,
    score,
    train_tagger,
)


def _t(i: int, speaker: str, addressee: str | None, act: str = "Statement",
       text: str = "x") -> Turn:
    return Turn(i, speaker, addressee, act, float(i), float(i) + 1.0, text)


HIST = (_t(0, "robot", "ALL"), _t(1, "ann", "robot"), _t(2, "bob", "ann"))
PEOPLE = ("robot", "ann", "bob", "cy")


def test_roles_are_relative_and_map_back_to_names() -> None:
    # for cy: the last other human is bob
    assert addressee_role("cy", "bob", HIST, "robot") == LAST_ROLE
    assert addressee_role("cy", "ann", HIST, "robot") == OTHER_ROLE
    assert addressee_role("cy", "robot", HIST, "robot") == ROBOT_ROLE
    assert addressee_role("cy", "ALL", HIST, "robot") == ALL_ROLE
    assert addressee_role("cy", None, HIST, "robot") is None
    assert addressee_role("cy", "cy", HIST, "robot") is None
    # for bob the last other human is ann
    assert addressee_role("bob", "ann", HIST, "robot") == LAST_ROLE
    for speaker in ("ann", "bob", "cy"):
        for name in ("robot", "ALL", *(p for p in PEOPLE[1:] if p != speaker)):
            role = addressee_role(speaker, name, HIST, "robot")
            back = role_to_name(str(role), speaker, HIST, PEOPLE, "robot")
            if role != OTHER_ROLE:  # OTHER is ambiguous among several others
                assert back == name
    assert role_to_name(OTHER_ROLE, "cy", HIST, PEOPLE, "robot") == "ann"
    # nobody else spoke yet: LAST falls back to the first other participant
    assert role_to_name(LAST_ROLE, "ann", (), ("robot", "ann", "bob"), "robot") == "bob"


def test_names_become_role_tokens() -> None:
    t = normalise_text("cy", "Bob, ask Ann or the ROBOT, please", HIST, PEOPLE, "robot")
    assert t == "__last__, ask __other__ or the __robot__, please"


def test_words_that_are_names_become_tokens_only_where_the_rules_read_a_name() -> None:
    """The tagger's text and the rule perception agree on what calls a person: in cased
    text a lower-case "will" or "left" is the word, "Will you ..." opening a sentence is the
    verb, "Will?" is the person; a name of two letters is never looked for."""
    people = ("robot", "Will", "left", "Al")
    t = normalise_text("Al", "Where will the doctor be? Turn left. Will you come, Will?",
                       (), people, "robot")
    assert t == "where will the doctor be? turn left. will you come, __other__?"
    # a transcript in one case cannot tell the word from the name: every occurrence counts
    # (but the sentence-opening verb still does not)
    t = normalise_text("Al", "will you come? ask will or left, al", (), people, "robot")
    assert t == "will you come? ask __other__ or __other__, al"
    # the robot is called by its name under the same rule, and as "the robot" in any case
    t = normalise_text("Al", "Hi ari, ARI and the Robot", (), ("ARI", "Will", "Al"), "ARI")
    assert t == "hi ari, __robot__ and the __robot__"


@pytest.fixture(scope="module")
def tagger_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("tagger") / "t"
    train_tagger(simulated(8)).save(d)
    return d


def test_a_tagger_of_the_older_name_rule_is_refused_with_how_to_retrain(
        tagger_dir: Path, tmp_path: Path) -> None:
    """Format 1 replaced names by their roles under another rule: loaded now, it would see
    other tokens than it learnt from, so it is refused and the message says what to run."""
    import shutil

    old = tmp_path / "old"
    shutil.copytree(tagger_dir, old)
    doc = json.loads((old / "tagger.json").read_text())
    assert doc["format"] == "hibridge-tagger/2"
    doc["format"] = "hibridge-tagger/1"
    (old / "tagger.json").write_text(json.dumps(doc))
    with pytest.raises(BundleError, match=rf"^{old} is a tagger of an older hibridge "
                                          rf"\(hibridge-tagger/1\), .* hibridge train-tagger "
                                          rf"DATA --out {old} --force$"):
        load_tagger(old)


def test_trained_tagger_is_a_perception_and_round_trips(tagger_dir: Path) -> None:
    ds = simulated(8)
    fresh = train_tagger(ds)
    loaded = load_tagger(tagger_dir)
    assert isinstance(loaded, Perception)
    ex = human_turns(list(ds))
    items = [(e.speaker, e.text, e.history, e.participants, e.robot) for e in ex[:40]]
    a1, r1 = fresh.predict_proba(items)
    a2, r2 = loaded.predict_proba(items)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_allclose(a1.sum(1), 1.0)
    # it learns its training data well (simulated texts are templated)
    s = score(loaded, ex)
    assert s["fine_act"] > 0.9 and s["addressee"] > 0.6
    p = loaded.perceive("Jonas", "Where is the pharmacy?", (), ["robot", "Jonas", "Farid"],
                        "robot")
    assert p.source == "tagger" and p.dialogue_act in ("Factual Question", "Follow Up")
    assert p.addressee in ("robot", "Farid", "ALL")
    # nothing pickled: JSON + safetensors only
    assert sorted(x.name for x in tagger_dir.iterdir()) == ["tagger.json",
                                                           "weights.safetensors"]


def test_tampered_or_foreign_tagger_is_refused(tagger_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in tagger_dir.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    doc = json.loads((bad / "tagger.json").read_text())
    doc["config"]["act_classes"][0] = "Opinion"
    (bad / "tagger.json").write_text(json.dumps(doc))
    remedy = (rf"; restore it from a copy, or train it again with `hibridge train-tagger DATA "
              rf"--out {re.escape(str(bad))} --force`$")
    with pytest.raises(BundleDamagedError, match=rf"^{re.escape(str(bad))} was modified: "
                                                 rf"checksum mismatch for the config in "
                                                 rf"tagger.json{remedy}"):
        load_tagger(bad)
    for f in tagger_dir.iterdir():  # a truncated weights file: the same remedy
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "weights.safetensors").write_bytes((bad / "weights.safetensors").read_bytes()[:-9])
    with pytest.raises(BundleDamagedError, match=rf"checksum mismatch for "
                                                 rf"weights.safetensors{remedy}"):
        load_tagger(bad)
    with pytest.raises(BundleError, match="does not exist"):
        load_tagger(tmp_path / "missing")
    with pytest.raises(ConfigError, match="choose one of rules, llm, the directory of a tagger"):
        perception_factory(str(tmp_path))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(BundleError, match="refusing to overwrite"):
        train_tagger(simulated(8)).save(other)


def test_tagger_needs_text() -> None:
    from hibridge.data.schema import Conversation, Dataset

    ds = Dataset([Conversation("c", [_t(0, "ann", "robot", text="")])])
    with pytest.raises(DataError, match="human turns with text"):
        train_tagger(ds)


def test_grouped_cross_validation_scores_rules_and_tagger() -> None:
    ds = simulated(8)
    res = cross_validate(ds, {"rules": lambda tr: RuleBasedPerception(),
                              "tagger": lambda tr: train_tagger(tr)}, folds=4)
    n = len(human_turns(list(ds)))
    for name in ("rules", "tagger"):
        r = res[name]
        assert len(r["folds"]) == 4 and r["turns"] == n  # every human turn tested once
        assert 0.0 <= r["fine_act"] <= r["leaf_act"] <= 1.0
    # the rules score is independent of the folds: pooled == scoring all turns at once
    whole = score(RuleBasedPerception(), human_turns(list(ds)))
    assert res["rules"]["pooled_fine_act"] == pytest.approx(whole["fine_act"])
    with pytest.raises(ConfigError):
        cross_validate(ds, {}, folds=1)


def test_train_tagger_cli_and_use_as_perception(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "d.csv"
    write_dataset(simulated(8), data)
    out = tmp_path / "tg"
    assert main(["train-tagger", str(data), "--out", str(out), "--folds", "3"]) == 0
    text = capsys.readouterr().out
    assert "grouped 3-fold cross-validation" in text and "rules" in text and "tagger" in text
    report = json.loads((out / "tagger.json").read_text())["config"]["report"]
    assert report["cross_validation"]["grouped_by"] == "conversation"
    assert 0 < report["cross_validation"]["tagger"]["leaf_act"] <= 1
    make = perception_factory(str(out))
    assert make().source == "tagger"
    assert main(["train-tagger", str(data), "--out", str(out), "--folds", "1"]) == 1


def test_train_tagger_refuses_more_folds_than_conversations(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    data = tmp_path / "d.csv"
    write_dataset(simulated(6), data)
    out = tmp_path / "tg"
    capsys.readouterr()
    assert main(["train-tagger", str(data), "--out", str(out), "--folds", "50"]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert err == ("error: 6 conversations cannot fill 50 conversation-grouped folds: use "
                   "fewer folds (--folds 6), or --folds 0 to train without cross-validation")
    assert not out.exists()
    with pytest.raises(DataError, match="cannot fill 7 conversation-grouped folds"):
        cross_validate(simulated(6), {"rules": lambda tr: RuleBasedPerception()}, folds=7)


def test_replay_with_a_tagger(tagger_dir: Path, tmp_path_factory: pytest.TempPathFactory
                              ) -> None:
    bundle: Any = trained_bundle(str(tmp_path_factory.getbasetemp() / "runtime_bundles"))
    res = replay(bundle, simulated(), load_tagger(tagger_dir), perception_name="tagger")
    s = res.summary()
    assert res.perception == "tagger" and s["perception_fine_act"] > 0.8


def test_shell_and_serve_adapters_accept_a_tagger_directory(tagger_dir: Path) -> None:
    from hibridge.commands.runtime import _adapters

    make_perception, make_generator = _adapters(str(tagger_dir), "templates", "clinic", None)
    p = make_perception()
    assert p.source == "tagger"
    assert p.perceive("ann", "Where are the toilets?", (), ["robot", "ann", "bob"],
                      "robot").dialogue_act in ("Factual Question", "Follow Up")


@pytest.mark.slow
def test_tagger_beats_the_rules_on_spring_leaf_acts(datasets_dir: Path) -> None:
    """The issue's bar, on the real SPRING dialogues by 5 folds grouped by conversation
    (measured: leaf act rules 0.770, tagger 0.784; fine act 0.723 / 0.756; addressee
    0.761 / 0.810)."""
    from hibridge.data.importers.spring import import_spring

    d = datasets_dir / "spring-hospital"
    ds = import_spring(d / "dialogues", d / "dialogue_acts.csv")
    res = cross_validate(ds, {"rules": lambda tr: RuleBasedPerception(),
                              "tagger": lambda tr: train_tagger(tr)}, folds=5, seed=0)
    assert res["tagger"]["leaf_act"] > res["rules"]["leaf_act"]
    assert res["rules"]["leaf_act"] == pytest.approx(0.770, abs=0.005)
    assert res["tagger"]["fine_act"] > res["rules"]["fine_act"]
    assert res["tagger"]["addressee"] > res["rules"]["addressee"]


@pytest.mark.slow
def test_gold_replay_of_spring_equals_predict(datasets_dir: Path,
                                             tmp_path_factory: pytest.TempPathFactory) -> None:
    """Every SPRING dev dialogue through the live session with gold labels: the decisions of
    `predict` (a small bundle; float32 rounding only)."""
    from hibridge.commands.models import predict_rows
    from hibridge.data.importers.spring import import_spring
    from hibridge.features import decision_points
    from hibridge.models.bundle import train_bundle

    d = datasets_dir / "spring-hospital"
    ds = import_spring(d / "dialogues", d / "dialogue_acts.csv")

    b = train_bundle(ds, "addressee-first", "deterministic", SMALL_PARAMS, seed=0)
    res = replay(b, ds)
    header, rows = predict_rows(b, decision_points(ds))
    assert len(res.points) == len(rows) == 790
    p_col = header.index("p_speak")
    got = np.array([p.decision.p_speak for p in res.points])
    np.testing.assert_allclose(got, [float(r[p_col]) for r in rows], atol=2e-6)
    rules = replay(b, ds, RuleBasedPerception()).summary()
    assert rules["perception_leaf_act"] < 1.0


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_every_file_the_tagger_writes_has_the_normal_mode(tmp_path: Path, umask: int) -> None:
    """0666 minus the umask, as a plain open() makes it (safetensors' own writer made the
    weights 0600, unreadable to the group that reads tagger.json)."""
    import os
    import stat

    old = os.umask(umask)
    try:
        d = tmp_path / "t"
        train_tagger(simulated(8)).save(d)
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in d.iterdir()}
    from hibridge.runtime.tagger import TAGGER_FILE, TAGGER_WEIGHTS

    assert modes == {TAGGER_FILE: 0o666 & ~umask, TAGGER_WEIGHTS: 0o666 & ~umask}
    assert stat.S_IMODE(d.stat().st_mode) == 0o777 & ~umask


def test_the_shared_atomic_writers_give_the_normal_mode(tmp_path: Path) -> None:
    import os
    import stat

    from hibridge._atomic import (
        atomic_directory,
        atomic_open,
        atomic_write_bytes,
        atomic_write_text,
        atomic_write_texts,
    )

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "a")
        atomic_write_bytes(tmp_path / "b.bin", b"b")
        atomic_write_texts([(tmp_path / "c.csv", "c"), (tmp_path / "d.jsonl", "d")])
        with atomic_open(tmp_path / "e.npz", "wb") as fh:
            fh.write(b"e")
        with atomic_directory(tmp_path / "bundle") as tmp:
            (tmp / "model.json").write_text("{}")
            atomic_write_bytes(tmp / "weights.safetensors", b"w")
    finally:
        os.umask(old)
    files = {p.relative_to(tmp_path).as_posix(): stat.S_IMODE(p.stat().st_mode)
             for p in tmp_path.rglob("*")}
    assert files == {"a.txt": 0o644, "b.bin": 0o644, "c.csv": 0o644, "d.jsonl": 0o644,
                     "e.npz": 0o644, "bundle": 0o755, "bundle/model.json": 0o644,
                     "bundle/weights.safetensors": 0o644}
