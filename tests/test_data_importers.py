"""SPRING and AMI importers: hand-built corpora for every rule, then the real datasets."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from _helpers_data import ACTS, PAIRS, build_ami, build_spring

from hibridge.data.importers.ami import AMI_ACT_MAP, import_ami, load_act_map
from hibridge.data.importers.spring import import_spring
from hibridge.data.io import read_dataset, validate_file, write_dataset
from hibridge.data.schema import Turn
from hibridge.data.stats import dataset_stats
from hibridge.errors import ConfigError, DataError
from hibridge.taxonomy import FINE_ACTS, JOINT_CLASSES

# ---------------------------------------------------------------- SPRING, synthetic


def test_spring_rules(tmp_path: Path) -> None:
    ddir, acts = build_spring(tmp_path)
    ds = import_spring(ddir, acts)
    assert [c.conversation_id for c in ds] == ["dialogue_01", "dialogue_02"]
    c = ds.conversations[0]
    assert c.timing == "estimated"
    t1, t2, t3, t4 = c.turns
    assert (t1.speaker, t1.addressee, t1.dialogue_act) == ("robot", "ALL", "Offer")
    assert t1.text == "Hello, my name is ARI. How can I help you?"  # goal tag stripped
    # only the first ': ' ends the header, so the utterance keeps its own colon
    assert t2.text == "Where is the cafeteria: near here?"
    assert (t2.speaker, t2.addressee) == ("Pat", "robot")
    assert (t4.speaker, t4.addressee, t4.dialogue_act) == ("Com", "Pat", "Comment")
    # durations max(0.3, words / 2.5), no silence: 10 words -> 4.0 s, then 6 words -> 2.4 s
    assert (t1.start, t1.end) == (0.0, pytest.approx(4.0))
    assert (t2.start, t2.end) == (pytest.approx(4.0), pytest.approx(6.4))
    assert t4.end - t4.start == pytest.approx(0.4)  # "Ok." = 1 word
    assert ds.conversations[1].turns[1].dialogue_act == "Statement"  # case-insensitive label
    assert "untimed" in ds.notes[0] and "max(0.3, words / 2.5)" in ds.notes[0]


def test_spring_duration_constants_are_parameters(tmp_path: Path) -> None:
    ddir, acts = build_spring(tmp_path)
    ds = import_spring(ddir, acts, words_per_second=3.0, min_duration=0.5, robot="ARI")
    t = ds.conversations[0].turns
    assert t[0].end == pytest.approx(10 / 3) and t[3].end - t[3].start == pytest.approx(0.5)
    assert t[0].speaker == "ARI" and ds.conversations[0].robot == "ARI"


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda a: [r for r in a if not r.startswith("01,03,")],
     "{d}/dialogue_01.txt:3: no dialogue act for turn 03 in {acts} (dialogue 1)"),
    (lambda a: [r.replace("01,03,ARI,Pat,", "01,03,ARI,Com,") for r in a],
     "{d}/dialogue_01.txt:3: turn 03 is ARI->Pat but {acts}:4 says ARI->Com"),
    (lambda a: [*a, "01,07,Pat,ARI,Comment"],
     "{acts}:9: row for dialogue 1 turn 7 matches no line of that dialogue"),
    (lambda a: [*a, "02,02,ARI,Com,Comment"],
     "{acts}:9: duplicate row for dialogue 02 turn 02 (first at line 7)"),
    (lambda a: [r.replace("Positive Answer", "Answer") for r in a],
     "{acts}:4: unknown dialogue act 'Answer'; allowed: " + ", ".join(FINE_ACTS)),
])
def test_spring_join_errors(tmp_path: Path, edit, expected: str) -> None:
    from _helpers_data import SPRING_ACTS

    ddir, acts = build_spring(tmp_path, acts=edit(list(SPRING_ACTS)))
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts)
    assert expected.format(d=ddir, acts=acts) in [str(p) for p in ei.value.problems]


def test_spring_malformed_line_and_bad_turn_order(tmp_path: Path) -> None:
    ddir, acts = build_spring(tmp_path, dialogues={
        "dialogue_02": ["02 ARI->Com: Hello! @-$", "01 Com->ARI: Hello ARI. @-$", "garbage"]})
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts)
    got = [str(p) for p in ei.value.problems]
    assert got == [
        f"{ddir}/dialogue_02.txt:3: expected 'NN Speaker->Addressee: utterance @goal$'",
        f"{ddir}/dialogue_02.txt:2: turn 1 of conversation 'dialogue_02' does not increase "
        f"(previous 2)",
    ]


# ---------------------------------------------------------------- AMI, synthetic


def _turns(ds) -> list[tuple]:
    return [(t.turn, t.speaker, t.addressee, t.dialogue_act, t.start, t.end, t.text)
            for t in ds.conversations[0].turns]


def test_ami_turn_construction_act_mapping_and_answer_rule(tmp_path: Path) -> None:
    ds = import_ami(build_ami(tmp_path))
    assert [c.conversation_id for c in ds] == ["XX0001a"]
    assert ds.conversations[0].timing == "recorded"
    assert _turns(ds) == [
        # B's backchannel inside the PM's turn is ignored; the act is the turn's last act,
        # the addressee its last labelled one
        (1, "robot", "B", "Factual Question", 0.0, 3.0, "Hello team. What now?"),
        # inf answering an elicit act with a POS pair -> Positive Answer; A is the robot
        (2, "B", "robot", "Positive Answer", 3.5, 5.0, "Yes"),
        # C's lone fragment is no turn; a two-person subgroup is ALL
        (3, "D", "ALL", "Statement", 5.5, 6.0, "Let's go"),
        # a standalone backchannel is a Comment turn with unknown addressee
        (4, "C", None, "Comment", 6.5, 6.7, "yeah"),
        # inf answering a non-elicit act stays a Statement
        (5, "robot", "C", "Statement", 7.0, 8.0, "Fine"),
        (6, "B", "robot", "Opinion Question", 8.5, 9.0, "Good?"),
        (7, "robot", "B", "Negative Answer", 9.2, 10.0, "No"),
        # D's unlabelled act and C's untimed act make no turn
    ]
    assert validate_file(_write(ds, tmp_path / "x.csv")) == []


def _write(ds, path: Path) -> Path:
    write_dataset(ds, path)
    return path


def test_ami_turn_times_are_their_mapped_acts_and_a_minor_opening_keeps_the_turn(
        tmp_path: Path) -> None:
    """Three importer faults found by hand on the real meetings: a stall before and a
    fragment (a laugh) after the PM's words set that turn's start and end (ES2008a turn 32
    lasted 38 s for 5 s of words); "Yeah." - someone's "Mm." - a suggestion of one speaker
    was split into three turns; a vocal sound ending before its own start ended its act."""
    acts = [
        ("A", "a1", "stl", None, [("um", 0.0, 1.0)]),
        ("A", "a2", "inf", "B,C,D", [("We", 2.0, 2.5), ("start", 2.5, 3.0)]),
        ("A", "a3", "fra", None, [("haha", 3.0, 8.0)]),
        ("B", "b1", "bck", None, [("Yeah", 10.0, 10.5)]),
        ("C", "c1", "bck", None, [("Mm", 10.2, 10.4)]),
        ("B", "b2", "sug", "A", [("Let's", 10.5, 11.0), ("go", 11.0, 12.0)]),
        ("D", "d1", "inf", "A", [("Thank", 13.0, 13.5), ("you", 13.5, 14.0),
                                 ("cough", 14.0, 13.2)]),
    ]
    ds = import_ami(build_ami(tmp_path, acts=acts, pairs=[]))
    assert [t[:6] for t in _turns(ds)] == [
        (1, "robot", "ALL", "Statement", 2.0, 3.0),
        (2, "B", "robot", "Statement", 10.0, 12.0),
        (3, "D", "robot", "Statement", 13.0, 14.0),
    ]


def test_ami_other_robot_role_and_act_map_override(tmp_path: Path) -> None:
    root = build_ami(tmp_path)
    ds = import_ami(root, robot_role="ID")
    turns = _turns(ds)
    assert turns[0][1:3] == ("A", "robot")  # B (ID) is now the robot, A a human
    assert turns[1][1:3] == ("robot", "A")
    mapping = tmp_path / "map.json"
    mapping.write_text(json.dumps({"bck": None, "inf": "Comment",
                                   "answers": {"POS": "other answer"}}))
    amap, answers = load_act_map(mapping)
    assert amap["bck"] is None and amap["inf"] == "Comment" and amap["sug"] == "Statement"
    assert answers == {"POS": "Other Answer", "NEG": "Negative Answer", "*": "Other Answer"}
    ds2 = import_ami(root, act_map=amap, answer_map=answers)
    acts = [(t[1], t[3]) for t in _turns(ds2)]
    assert ("C", "Comment") not in acts  # the standalone backchannel is now dropped
    assert acts[1] == ("B", "Other Answer")
    assert acts[3] == ("robot", "Comment")  # inf -> Comment when not an answer
    assert AMI_ACT_MAP["bck"] == "Comment"  # the default table is not mutated


def test_ami_act_map_errors(tmp_path: Path) -> None:
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"inf": "Chat"}))
    with pytest.raises(ConfigError, match="'inf' maps to 'Chat', not a dialogue act; allowed: "):
        load_act_map(bad)
    bad.write_text(json.dumps({"xyz": "Comment"}))
    with pytest.raises(ConfigError, match="unknown AMI act 'xyz'; known: el.inf"):
        load_act_map(bad)
    bad.write_text("{nope")
    with pytest.raises(ConfigError, match="not a valid JSON file"):
        load_act_map(bad)


def test_ami_missing_role_and_not_a_corpus(tmp_path: Path) -> None:
    root = build_ami(tmp_path)
    with pytest.raises(DataError) as ei:
        import_ami(root, robot_role="CEO")
    assert str(ei.value) == (
        f"{root}/corpusResources/meetings.xml: meeting XX0001a has 0 speakers with role 'CEO' "
        f"(roles: A=PM, B=ID, C=UI, D=ME); choose another --robot-role")
    with pytest.raises(DataError, match="not an AMI annotation directory"):
        import_ami(tmp_path / "words")


def test_ami_broken_xml_names_file_and_line(tmp_path: Path) -> None:
    root = build_ami(tmp_path, acts=ACTS, pairs=PAIRS)
    f = root / "dialogueActs" / "XX0001a.B.dialog-act.xml"
    f.write_text(f.read_text(encoding="latin-1") + "<oops", encoding="latin-1")
    with pytest.raises(DataError, match=rf"{f}:\d+: malformed XML"):
        import_ami(root)


# ---------------------------------------------------------------- the real datasets


def test_real_spring(datasets_dir: Path, tmp_path: Path) -> None:
    d = datasets_dir / "spring-hospital"
    ds = import_spring(d / "dialogues", d / "dialogue_acts.csv")
    st = dataset_stats(ds)
    assert (st.conversations, st.turns, st.robot_turns) == (25, 790, 288)
    assert st.labelled_robot_turns == 288  # every ARI turn has an addressee
    assert ds.conversations[0].conversation_id == "dialogue_02"
    assert all(len(c.humans) == 2 and c.timing == "estimated" for c in ds)
    assert all("@" not in t.text for c in ds for t in c)
    out = tmp_path / "spring.csv"
    write_dataset(ds, out)
    assert validate_file(out) == []
    assert read_dataset(out).conversations == ds.conversations


def test_real_ami(datasets_dir: Path, tmp_path: Path) -> None:
    ds = import_ami(datasets_dir / "ami")
    st = dataset_stats(ds)
    assert st.conversations == 13
    assert {c.conversation_id for c in ds} >= {"ES2008a", "IS1000a", "TS3005a"}
    assert all(c.timing == "recorded" and c.robot_turns > 0 for c in ds)
    assert all(len(c.humans) == 3 for c in ds)
    assert all(t.end > t.start >= 0 for c in ds for t in c)
    assert st.labelled_robot_turns >= 300  # hundreds of PM turns with a behaviour label
    counts = Counter({k: v for k, v in st.class_counts.items() if v})
    assert len(counts) == len(JOINT_CLASSES)  # every joint class occurs
    assert (st.turns, st.robot_turns, st.labelled_robot_turns) == (3224, 968, 884)
    out = tmp_path / "ami.jsonl"
    write_dataset(ds, out)
    assert validate_file(out) == []
    back = read_dataset(out)
    assert back.conversations == ds.conversations
    first: Turn = ds.by_id("ES2008a").turns[1]
    # the PM's 'Okay.' at 32.58 s is a stall (stl, dropped with its time): the turn starts
    # with 'Good morning everybody.' at 32.79 s; its words stay in the text
    assert first.speaker == "robot" and first.start == 32.79
    assert first.text.startswith("Okay. Good morning everybody.")


# ---------------------------------------------------------------- audit: bad inputs, counts


def test_spring_acts_unclosed_quote_is_one_short_error(tmp_path: Path) -> None:
    from _helpers_data import SPRING_ACTS

    acts = list(SPRING_ACTS)
    acts[3] = '01,03,ARI,Pat,"Positive Answer'
    ddir, acts_csv = build_spring(tmp_path, acts=acts)
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts_csv)
    first = ei.value.problems[0]
    assert str(first).startswith(f"{acts_csv}:4: unterminated quoted field")
    assert all(len(str(p)) < 300 for p in ei.value.problems)
    # and it is the only one: the dialogue lines whose act rows lie in the unread rest of the
    # table are not blamed for missing rows
    assert len(ei.value.problems) == 1, [str(p) for p in ei.value.problems]


def test_spring_acts_superscript_turn_is_a_line_error(tmp_path: Path) -> None:
    from _helpers_data import SPRING_ACTS

    acts = [*SPRING_ACTS, "02,\u00b9,ARI,Com,Comment"]
    ddir, acts_csv = build_spring(tmp_path, acts=acts)
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts_csv)
    assert [str(p) for p in ei.value.problems] == [
        f"{acts_csv}:9: bad dialogue/turn number '02'/'\u00b9'"]


def test_spring_bad_utf8_dialogue_gives_line_and_no_follow_on_errors(tmp_path: Path) -> None:
    ddir, acts_csv = build_spring(tmp_path)
    f = ddir / "dialogue_01.txt"
    lines = f.read_bytes().split(b"\n")
    lines[2] = lines[2].replace(b"ground", b"gr\xf6und")
    f.write_bytes(b"\n".join(lines))
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts_csv)
    got = [str(p) for p in ei.value.problems]
    assert len(got) == 1, got
    assert got[0].startswith(f"{f}:3: not valid UTF-8: byte 0xf6")


def test_spring_empty_dialogue_is_dropped_and_named(tmp_path: Path) -> None:
    from _helpers_data import SPRING_DIALOGUES

    from hibridge.data.importers import ImportSummary

    ddir, acts_csv = build_spring(tmp_path, dialogues={**SPRING_DIALOGUES, "dialogue_03": []})
    (ddir / "dialogue_03.txt").write_text("")
    summary = ImportSummary()
    ds = import_spring(ddir, acts_csv, summary=summary)
    assert [c.conversation_id for c in ds] == ["dialogue_01", "dialogue_02"]
    assert "1 empty dialogue files (no turns; dropped: dialogue_03.txt)" in summary.line()


def test_spring_empty_dialogue_with_act_rows_blames_the_dialogue_file(tmp_path: Path) -> None:
    """A truncated (0-byte) dialogue whose acts are in the CSV: the CSV is not at fault."""
    ddir, acts_csv = build_spring(tmp_path)
    f = ddir / "dialogue_02.txt"
    rows = [n for n, line in enumerate(acts_csv.read_text().splitlines(), start=1)
            if line.startswith(("2,", "02,", "dialogue_02,"))]
    assert rows
    f.write_bytes(b"")
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts_csv)
    s = "s" if len(rows) > 1 else ""
    assert [str(p) for p in ei.value.problems] == [
        f"{f}: the dialogue file is empty, but {acts_csv} has {len(rows)} act row{s} for "
        f"dialogue 2 (from line {rows[0]}); restore the dialogue's text, or delete the file to "
        f"import the others"]
    f.unlink()  # what the message says to do
    assert [c.conversation_id for c in import_spring(ddir, acts_csv)] == ["dialogue_01"]


def test_ami_meeting_with_every_act_dropped_is_left_out(tmp_path: Path) -> None:
    from hibridge.data.importers import ImportSummary

    root = build_ami(tmp_path / "a")
    other = build_ami(tmp_path / "b", meeting="XX0002a", pairs=[],
                      acts=[("A", "a1", "stl", None, [("uh", 0.0, 1.0)]),
                            ("B", "b1", "fra", None, [("I", 1.0, 2.0)])])
    for sub in ("words", "dialogueActs"):
        for f in (other / sub).iterdir():
            (root / sub / f.name).write_bytes(f.read_bytes())
    meetings = root / "corpusResources" / "meetings.xml"
    text = meetings.read_text(encoding="latin-1")
    second = (other / "corpusResources" / "meetings.xml").read_text(encoding="latin-1")
    block = second[second.index("<meeting "):second.index("</meetings>")]
    meetings.write_text(text.replace("</meetings>", block + "</meetings>"), encoding="latin-1")
    summary = ImportSummary()
    ds = import_ami(root, summary=summary)
    assert [c.conversation_id for c in ds] == ["XX0001a"]
    assert "meetings whose acts were all dropped (no turns; left out: XX0002a)" in summary.line()


def test_ami_unknown_xml_encoding_is_a_file_error(tmp_path: Path) -> None:
    root = build_ami(tmp_path)
    f = root / "ontologies" / "da-types.xml"
    f.write_text(f.read_text(encoding="latin-1").replace("ISO-8859-1", "x-nope"),
                 encoding="latin-1")
    with pytest.raises(DataError) as ei:
        import_ami(root)
    assert str(ei.value).startswith(f"{f}:1: the XML declaration names an unknown encoding")


def test_spring_acts_csv_structure_errors_are_the_shared_readers(tmp_path: Path) -> None:
    """The act table is read by the same strict reader as the conversation table, so its
    structural problems get the same messages (on the acts file's lines)."""
    from _helpers_data import SPRING_ACTS

    ddir, acts_csv = build_spring(tmp_path)
    cases = {
        b"": "1: empty file: expected a header line with the columns dialogue, turn, speaker, "
             "addressee, dialogue_act",
        "\r".join(SPRING_ACTS).encode(): "1: line endings are bare CR (old Mac style); save "
                                         "the file with LF or CRLF line endings",
        ("\n".join([*SPRING_ACTS[:2], '01,02,Pat,ARI,"Factual" Question', *SPRING_ACTS[3:]])
         + "\n").encode(): "3: stray '\"' after a closed quoted field",
    }
    for data, expected in cases.items():
        acts_csv.write_bytes(data)
        with pytest.raises(DataError) as ei:
            import_spring(ddir, acts_csv)
        assert str(ei.value.problems[0]).startswith(f"{acts_csv}:{expected}"), data


def test_spring_given_one_dialogue_file_names_the_directory_to_give(tmp_path: Path) -> None:
    """The path exists: "dialogue directory not found" sent the user looking for it."""
    ddir, acts = build_spring(tmp_path)
    one = sorted(ddir.glob("*.txt"))[0]
    with pytest.raises(DataError) as e:
        import_spring(one, acts)
    assert str(e.value) == (f"{one}: is a file; give the directory of the dialogue_NN.txt "
                            f"files (its parent, {ddir}, if this is one of them)")
    with pytest.raises(DataError, match="dialogue directory not found"):
        import_spring(tmp_path / "nowhere", acts)


def test_ami_duplicate_ids_and_reversed_word_times_are_refused_by_file(tmp_path: Path) -> None:
    """A dialogue-act id given twice silently dropped the first act (two turns merged, no
    note); a word whose endtime is before its starttime surfaced as "XX0001a (constructed
    turns): end 39.0 < start ..." without a file or a word."""
    root = build_ami(tmp_path / "acts", acts=ACTS, pairs=PAIRS)
    f = root / "dialogueActs" / "XX0001a.B.dialog-act.xml"
    f.write_text(f.read_text(encoding="latin-1").replace(
        "XX0001a.B.dialog-act.b1", "XX0001a.B.dialog-act.b0"), encoding="latin-1")
    with pytest.raises(DataError, match=rf"{f}: dialogue act id XX0001a.B.dialog-act.b0 is "
                                        r"given twice \(first in XX0001a.B.dialog-act.xml\)"):
        import_ami(root)
    root = build_ami(tmp_path / "words", acts=ACTS, pairs=PAIRS)
    w = root / "words" / "XX0001a.A.words.xml"
    # (the real corpus has words that end before they start: an act is refused only if it
    # does, naming its file and words)
    w.write_text(w.read_text(encoding="latin-1").replace(
        'nite:id="XX0001a.A.words1"', 'nite:id="XX0001a.A.words0"').replace(
        'starttime="2.1" endtime="2.5"', 'starttime="2.1" endtime="2.2"').replace(
        'starttime="2.5" endtime="3.0"', 'starttime="1.5" endtime="1.9"').replace(
        'starttime="3.0" endtime="3.0"', 'starttime="1.9" endtime="1.9"'), encoding="latin-1")
    with pytest.raises(DataError) as e:
        import_ami(root)
    text = str(e.value)
    assert f"{w}: word id XX0001a.A.words0 is given twice (elements 1 and 2)" in text
    acts = root / "dialogueActs" / "XX0001a.A.dialog-act.xml"
    assert (f"{acts}: dialogue act XX0001a.A.dialog-act.a2 ends at 1.9 s, before it starts "
            f"at 2.1 s: check the times of its words XX0001a.A.words3..XX0001a.A.words5 in "
            f"{w}") in text


def test_spring_two_files_of_one_dialogue_number_or_a_directory_are_refused(
        tmp_path: Path) -> None:
    """dialogue_02.txt and dialogue_002.txt were both imported, from dialogue 2's act rows:
    one conversation twice (in two folds of the grouped CV)."""
    import shutil

    ddir, acts = build_spring(tmp_path)
    shutil.copy(ddir / "dialogue_02.txt", ddir / "dialogue_002.txt")
    (ddir / "dialogue_09.txt").mkdir()
    with pytest.raises(DataError) as ei:
        import_spring(ddir, acts)
    got = [str(p) for p in ei.value.problems]
    assert got == [f"{ddir}/dialogue_02.txt: dialogue 2 again (dialogue_002.txt has that "
                   "number too); keep one of the two files",
                   f"{ddir}/dialogue_09.txt: is a directory, not a dialogue file"]


def test_a_directory_where_an_importer_expects_a_file_is_said_so(tmp_path: Path) -> None:
    """It was "file not found" / "dialogue-act CSV not found" for something that exists."""
    ddir, acts = build_spring(tmp_path / "spring")
    with pytest.raises(DataError, match=rf"{ddir}: is a directory; --acts takes the "
                                        "dialogue-act CSV file"):
        import_spring(ddir, ddir)
    root = build_ami(tmp_path / "ami", acts=ACTS, pairs=PAIRS)
    meetings = root / "corpusResources" / "meetings.xml"
    meetings.unlink()
    meetings.mkdir()
    with pytest.raises(DataError, match=rf"{meetings}: is a directory, expected an XML file"):
        import_ami(root)
    with pytest.raises(ConfigError, match="is a directory; --act-map takes a JSON file"):
        load_act_map(tmp_path)
