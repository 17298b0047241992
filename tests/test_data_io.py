"""Canonical table IO: round trips, timing estimation, and one exact message per bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hibridge.data.io import meta_path, read_dataset, validate_file, write_dataset
from hibridge.data.schema import COLUMNS, Conversation, Dataset, Turn
from hibridge.errors import DataError, Problem
from hibridge.taxonomy import FINE_ACTS

H = ",".join(COLUMNS)
ACTS = ", ".join(FINE_ACTS)
GOOD = [
    "c1,1,robot,ALL,offer,0,1.5,\"Hello, how can I help?\"",
    "c1,2,Ann,robot,factual  QUESTION,1.6,3,Where is it?",
    "c2,1,Bob,robot,Statement,,,hi there you",
    "c1,3,robot,Ann,Positive Answer,3.1,4,Over there.",
    "c2,2,robot,Bob,Comment,,,",
    "c1,4,Cid,,Comment,4.5,5,",
]


def write(tmp_path: Path, lines: list[str] | str, name: str = "t.csv") -> Path:
    p = tmp_path / name
    p.write_text(lines if isinstance(lines, str) else "\n".join(lines) + "\n", encoding="utf-8")
    return p


def problems(path: Path, robot: str = "robot") -> list[str]:
    return [str(p) for p in validate_file(path, robot=robot)]


# ---------------------------------------------------------------- reading good files


def test_read_interleaved_case_insensitive_and_estimated(tmp_path: Path) -> None:
    ds = read_dataset(write(tmp_path, [H, *GOOD]))
    assert [c.conversation_id for c in ds] == ["c1", "c2"]
    c1, c2 = ds.conversations
    assert [t.turn for t in c1] == [1, 2, 3, 4]
    assert c1.turns[1].dialogue_act == "Factual Question"
    assert c1.turns[0].dialogue_act == "Offer"
    assert c1.turns[3].addressee is None  # empty addressee = unknown
    assert c1.turns[0].text == "Hello, how can I help?"
    assert c1.timing == "recorded" and c1.turns[1].end == 3.0
    # untimed conversation: durations max(0.3, words / 2.5), back to back
    assert c2.timing == "estimated"
    assert c2.turns[0].start == 0.0 and c2.turns[0].end == pytest.approx(3 / 2.5)
    assert c2.turns[1].start == pytest.approx(1.2)
    assert c2.turns[1].end == pytest.approx(1.2 + 0.3)
    assert c1.humans == ("Ann", "Cid")


def test_columns_without_times_and_in_any_order(tmp_path: Path) -> None:
    p = write(tmp_path, ["speaker,turn,conversation_id,dialogue_act,addressee",
                         "robot,1,a,Offer,ALL", "Ann,2,a,Comment,robot"])
    ds = read_dataset(p)
    assert ds.conversations[0].timing == "estimated"
    assert [t.speaker for t in ds.conversations[0]] == ["robot", "Ann"]


def test_bom_blank_lines_crlf_accepted(tmp_path: Path) -> None:
    p = tmp_path / "b.csv"
    p.write_bytes(b"\xef\xbb\xbf" + "\r\n".join([H, GOOD[0], "", GOOD[1]]).encode() + b"\r\n")
    assert problems(p) == []
    assert read_dataset(p).n_turns == 2


def test_csv_and_jsonl_round_trips_are_identical(tmp_path: Path) -> None:
    ds = read_dataset(write(tmp_path, [H, *GOOD]))
    a_csv, a_jsonl = tmp_path / "a.csv", tmp_path / "a.jsonl"
    write_dataset(ds, a_csv)
    write_dataset(ds, a_jsonl)
    for p in (a_csv, a_jsonl):
        back = read_dataset(p)
        assert back.conversations == ds.conversations  # turns, timing flags and robot
    # writing what was read gives the same bytes again, in both formats
    b_csv, b_jsonl = tmp_path / "b.csv", tmp_path / "b.jsonl"
    write_dataset(read_dataset(a_jsonl), b_csv)
    write_dataset(read_dataset(a_csv), b_jsonl)
    assert b_csv.read_bytes() == a_csv.read_bytes()
    assert b_jsonl.read_bytes() == a_jsonl.read_bytes()
    header = a_csv.read_text().splitlines()[0]
    assert header == H
    first = json.loads(a_jsonl.read_text().splitlines()[0])
    assert tuple(first) == COLUMNS
    last_c1 = json.loads(a_jsonl.read_text().splitlines()[3])
    assert last_c1["addressee"] is None and last_c1["dialogue_act"] == "Comment"


def test_round_trip_keeps_text_with_quotes_newlines_and_unicode(tmp_path: Path) -> None:
    text = 'She said "hi",\nthen: ça va? — 😀'
    conv = Conversation("x", [Turn(1, "robot", "ALL", "Statement", 0.0, 0.1 + 0.2, text),
                              Turn(2, "Zoë", "robot", "Comment", 1 / 3, 2.0, "")])
    ds = Dataset([conv])
    for suffix in (".csv", ".jsonl"):
        p = tmp_path / f"u{suffix}"
        write_dataset(ds, p)
        back = read_dataset(p).conversations[0]
        assert back.turns == conv.turns  # floats exact (repr), text unchanged


def test_tabs_and_line_breaks_in_text_and_invisible_characters_in_names_stay_accepted(
        tmp_path: Path) -> None:
    """Only control characters are refused: a text's tab, newline and CR are kept, and a
    zero-width space in a name is still dropped (one person, 'Ann')."""
    p = write(tmp_path, [H, ROBOT_ROW, 'c,2,An\u200bn,robot,Comment,1,2,"a\tb\r\nc"',
                         "c,3,Ann,robot,Comment,2,3,x"])
    assert problems(p) == []
    turns = read_dataset(p).conversations[0].turns
    assert [t.speaker for t in turns[1:]] == ["Ann", "Ann"] and turns[1].text == "a\tb\r\nc"


def test_the_writer_refuses_a_control_character_too(tmp_path: Path) -> None:
    conv = Conversation("x", [Turn(1, "robot", "ALL", "Statement", 0.0, 1.0, "hi"),
                              Turn(2, "Zo\x00e", "robot", "Comment", 1.0, 2.0, "")])
    with pytest.raises(DataError, match=r"speaker 'Zo\\x00e' has the control character U\+0000"):
        write_dataset(Dataset([conv]), tmp_path / "out.csv")
    assert not (tmp_path / "out.csv").exists()


def test_sidecar_keeps_notes_and_is_ignored_when_stale(tmp_path: Path) -> None:
    ds = read_dataset(write(tmp_path, [H, *GOOD]))
    ds.notes = ["timings estimated from words"]
    out = tmp_path / "o.csv"
    write_dataset(ds, out)
    assert meta_path(out).is_file()
    back = read_dataset(out)
    assert back.notes == ["timings estimated from words"]
    assert [c.timing for c in back] == ["recorded", "estimated"]
    # the table changes under the sidecar: the sidecar no longer applies
    out.write_text(out.read_text().replace("hi there you", "hello"), encoding="utf-8")
    stale = read_dataset(out)
    assert stale.notes == [] and [c.timing for c in stale] == ["recorded", "recorded"]
    # a dataset without notes/estimates removes an old sidecar
    write_dataset(Dataset([ds.conversations[0]]), out)
    assert not meta_path(out).exists()


# ---------------------------------------------------------------- bad inputs, exact messages

ROBOT_ROW = "c,1,robot,ALL,Offer,0,1,hi"

BAD_CSV: list[tuple[str, list[str], int | None, str]] = [
    ("missing column", ["conversation_id,turn,speaker,addressee,start,end", "c,1,robot,ALL,0,1"],
     1, "missing required column 'dialogue_act' (required: conversation_id, turn, speaker, "
        "addressee, dialogue_act; optional: start, end, text)"),
    ("duplicate column", ["conversation_id,turn,speaker,addressee,dialogue_act,turn",
                          "c,1,robot,ALL,Offer,1"], 1, "duplicate column 'turn'"),
    ("unknown act", [H, ROBOT_ROW, "c,2,Ann,robot,Greeting,1,2,x"],
     3, f"unknown dialogue act 'Greeting'; allowed: {ACTS}"),
    ("empty act", [H, ROBOT_ROW, "c,2,Ann,robot,,1,2,x"],
     3, f"empty dialogue_act; allowed: {ACTS}"),
    ("non-integer turn", [H, ROBOT_ROW, "c,2b,Ann,robot,Comment,1,2,x"],
     3, "turn '2b' is not an integer"),
    ("empty turn", [H, ROBOT_ROW, "c,,Ann,robot,Comment,1,2,x"], 3, "empty turn number"),
    ("turn beyond int64", [H, ROBOT_ROW, "c,99999999999999999999999,Ann,robot,Comment,1,2,x"],
     3, "turn 99999999999999999999999 is too large (at most 9223372036854775807)"),
    ("non-increasing turn", [H, "c,5,robot,ALL,Offer,0,1,hi", "c,3,Ann,robot,Comment,1,2,x"],
     3, "turn 3 of conversation 'c' does not increase (previous 5)"),
    ("duplicate turn", [H, ROBOT_ROW, "c,1,Ann,robot,Comment,1,2,x"],
     3, "duplicate turn 1 of conversation 'c' (first at line 2)"),
    ("non-numeric start", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,soon,2,x"],
     3, "start 'soon' is not a number (seconds)"),
    ("non-numeric end", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,1,2s,x"],
     3, "end '2s' is not a number (seconds)"),
    ("non-finite start", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,nan,2,x"],
     3, "start 'nan' is not a finite number"),
    ("end before start", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,2,1.5,x"],
     3, "end 1.5 < start 2.0"),
    ("negative start", ["conversation_id,turn,speaker,addressee,dialogue_act,start,end",
                        "c,1,robot,ALL,Offer,-1,1"],
     2, "start -1.0 is negative (seconds from the conversation start)"),
    ("time order", [H, "c,1,robot,ALL,Offer,5,6,hi", "c,2,Ann,robot,Comment,1,2,x"],
     3, "start 1.0 is before the previous turn's start 5.0; turns of a conversation must be in "
        "time order"),
    ("start without end", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,1,,x"],
     3, "start given without end; give both or neither"),
    ("end without start", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,,2,x"],
     3, "end given without start; give both or neither"),
    ("mixed timing", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,,,x"],
     3, "conversation 'c' mixes timed and untimed turns: this turn has no start/end but its "
        "first turn (line 2) has; give start and end for every turn of a conversation or for "
        "none"),
    ("more than 3 humans", [H, ROBOT_ROW, "c,2,A,B,Comment,1,2,x", "c,3,C,robot,Comment,2,3,x",
                            "c,4,robot,D,Comment,3,4,x"],
     5, "conversation 'c' has more than 3 humans (A line 3, B line 3 as an addressee only, "
        "C line 4, D line 5 as an addressee only); hibridge models groups of at most 3 people "
        "plus the robot"),
    # the robot named otherwise: 'ari' counts as a human, so the hint comes first
    ("more than 3 humans, no robot turn", [
        H, ROBOT_ROW, "d,1,ari,A,Comment,0,1,x", "d,2,A,ari,Comment,1,2,x",
        "d,3,B,C,Comment,2,3,x"],
     5, "conversation 'd' has no turn of the robot 'robot': if the robot has another name in "
        "this file, give it with --robot NAME; as it stands the conversation has more than 3 "
        "humans (ari line 3, A line 3, B line 5, C line 5 as an addressee only); hibridge models "
        "groups of at most 3 people plus the robot"),
    ("semicolon-delimited", [H.replace(",", ";"), ROBOT_ROW.replace(",", ";")],
     1, "the file seems to use ';' as a delimiter (its header splits into the columns on ';'); "
        "save it comma-separated"),
    # a NUL prints as nothing: 'An\0n' would be a person who looks like 'Ann'
    ("NUL in a speaker", [H, ROBOT_ROW, "c,2,An\0n,robot,Comment,1,2,x"],
     3, "speaker 'An\\x00n' has the control character U+0000 at character 3; remove it "
        "(names must be printable)"),
    ("escape in an addressee", [H, ROBOT_ROW, "c,2,robot,\x1bAnn,Comment,1,2,x"],
     3, "addressee '\\x1bAnn' has the control character U+001B at character 1; remove it "
        "(names must be printable)"),
    ("C1 control in a text", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,1,2,x\x85y"],
     3, "text has the control character U+0085 at character 2; remove it (of the control "
        "characters only tabs and line breaks may be in a text)"),
    ("empty conversation id", [H, ROBOT_ROW, ",2,Ann,robot,Comment,1,2,x"],
     3, "empty conversation_id"),
    ("empty speaker", [H, ROBOT_ROW, "c,2,,robot,Comment,1,2,x"], 3, "empty speaker"),
    ("speaker ALL", [H, ROBOT_ROW, "c,2,ALL,robot,Comment,1,2,x"], 3, "speaker cannot be ALL"),
    # 'All' would otherwise become a person of the group, with a slot and edges of its own
    ("ALL misspelt", [H, ROBOT_ROW, "c,2,Ann,All,Comment,1,2,x"],
     3, "'All' is a look-alike of ALL (the whole group); write ALL to address the group (names "
        "are case-sensitive)"),
    ("self-address", [H, ROBOT_ROW, "c,2,Ann,Ann,Comment,1,2,x"], 3, "'Ann' addresses themself"),
    ("robot self-address", [H, "c,1,robot,robot,Offer,0,1,hi"], 2, "'robot' addresses themself"),
    ("wrong field count", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,1,2,x,y"],
     3, "expected 8 fields (as in the header), got 9; quote fields that contain commas"),
    ("empty file", [], 1, "empty file: expected a header line with the columns "
     "conversation_id, turn, speaker, addressee, dialogue_act, start, end, text"),
    ("header only", [H], 1, "no turns: the file has a header but no rows"),
    ("unterminated quote", [H, ROBOT_ROW, 'c,2,Ann,robot,Comment,1,2,"Where is it',
                            "c,3,robot,Ann,Comment,2,3,x", "c,4,Ann,robot,Comment,3,4,y"],
     3, "unterminated quoted field: the '\"' opened on this line is never closed, so the rest "
        "of the file would be read as one field; close the quote, or double a '\"' that is "
        "part of the text (\"\")"),
    ("stray quote", [H, ROBOT_ROW, 'c,2,Ann,robot,Comment,1,2,"Where" is it',
                     "c,3,robot,Ann,Comment,2,3,x"],
     3, "stray '\"' after a closed quoted field; a '\"' inside a quoted field must be doubled "
        "(\"\"), and a field with quotes must be quoted as a whole"),
    ("robot misspelt in one conversation", [H, ROBOT_ROW, "d,1,Robot,ALL,Offer,0,1,hi",
                                            "d,2,Ann,Robot,Comment,1,2,x"],
     3, "conversation 'd' names 'Robot', a look-alike of the robot 'robot'; spell the robot's "
        "name as in the rest of the file (names are case-sensitive)"),
    # one turn misspelt in a conversation that has the robot too: a fourth "human" otherwise
    ("one robot turn misspelt", [H, ROBOT_ROW, "c,2,Ann,robot,Comment,1,2,x",
                                 "c,3,Robot,Ann,Comment,2,3,y"],
     4, "conversation 'c' names 'Robot', a look-alike of the robot 'robot'; spell the robot's "
        "name as in the rest of the file (names are case-sensitive)"),

    ("no robot", [H, "c,1,Ann,Bob,Comment,0,1,x"], None,
     "no turn involves the robot 'robot' as speaker or addressee; give the robot's name as it "
     "appears in the file (--robot NAME)"),
]


@pytest.mark.parametrize(("case", "lines", "line", "message"), BAD_CSV, ids=[c[0] for c in BAD_CSV])
def test_bad_csv_gives_exactly_its_message(tmp_path: Path, case: str, lines: list[str],
                                          line: int | None, message: str) -> None:
    p = write(tmp_path, lines) if lines else write(tmp_path, "")
    where = str(p) if line is None else f"{p}:{line}"
    assert problems(p) == [f"{where}: {message}"]
    with pytest.raises(DataError) as ei:
        read_dataset(p)
    assert str(ei.value) == f"{where}: {message}"


def test_a_conversation_without_the_robot_is_data_not_a_mistake(tmp_path: Path) -> None:
    p = write(tmp_path, [H, ROBOT_ROW, "e,1,Ann,Bob,Comment,0,1,x", "e,2,Bob,Ann,Comment,1,2,y"])
    assert problems(p) == []
    assert [c.conversation_id for c in read_dataset(p)] == ["c", "e"]


def test_every_problem_is_reported_in_line_order(tmp_path: Path) -> None:
    p = write(tmp_path, [H, ROBOT_ROW, "c,2,Ann,robot,Nope,1,2,x", "c,3,Ann,Ann,Comment,2,3,x",
                         "c,x,Ann,robot,Comment,3,4,x", "d,1,robot,Bob,Comment,9,8,x"])
    got = problems(p)
    assert got == [f"{p}:3: unknown dialogue act 'Nope'; allowed: {ACTS}",
                   f"{p}:4: 'Ann' addresses themself",
                   f"{p}:5: turn 'x' is not an integer",
                   f"{p}:6: end 8.0 < start 9.0"]


def test_bad_encoding_names_line_and_byte(tmp_path: Path) -> None:
    p = tmp_path / "latin.csv"
    body = (H + "\n" + ROBOT_ROW + "\n").encode() + "c,2,Ann,robot,Comment,1,2,café\n".encode(
        "latin-1")
    p.write_bytes(body)
    offset = body.index(b"\xe9")
    col = len("c,2,Ann,robot,Comment,1,2,caf") + 1
    assert problems(p) == [
        f"{p}:3: not valid UTF-8: byte 0xe9 at byte {offset} of the file (column {col} of the "
        f"line); save the file as UTF-8"]


BAD_JSONL: list[tuple[str, list[str], int, str]] = [
    ("malformed JSON", ['{"conversation_id": "c", "turn": 1 "speaker": "robot"}'],
     1, "malformed JSON: Expecting ',' delimiter (column 36)"),
    ("not an object", ['["c", 1]'], 1, "expected a JSON object per line, got list"),
    ("missing keys", ['{"conversation_id": "c", "turn": 1, "speaker": "robot"}'],
     1, "missing required keys 'addressee', 'dialogue_act' (required: conversation_id, turn, "
        "speaker, addressee, dialogue_act)"),
    ("boolean turn", ['{"conversation_id": "c", "turn": true, "speaker": "robot", '
                      '"addressee": "ALL", "dialogue_act": "Offer"}'],
     1, "'turn' must be an integer, got a boolean"),
    ("string start", ['{"conversation_id": "c", "turn": 1, "speaker": "robot", "addressee": '
                      'null, "dialogue_act": "Offer", "start": "x", "end": 1}'],
     1, "'start' must be a number of seconds or null, got a string"),
    ("a start that is a string of digits", [
        '{"conversation_id": "c", "turn": 1, "speaker": "robot", "addressee": null, '
        '"dialogue_act": "Offer", "start": "12", "end": 13}'],
     1, "'start' must be a number of seconds or null, got a string"),
    ("a speaker that is a number", [
        '{"conversation_id": "c", "turn": 1, "speaker": 5, "addressee": null, '
        '"dialogue_act": "Offer"}'], 1, "'speaker' must be a string, got an integer"),
    ("a text that is an object", [
        '{"conversation_id": "c", "turn": 1, "speaker": "robot", "addressee": null, '
        '"dialogue_act": "Offer", "text": {"a": 1}}'],
     1, "'text' must be a string or null, got an object"),
    ("a key given twice", [
        '{"conversation_id": "c", "turn": 4, "turn": 99, "speaker": "robot", "addressee": '
        'null, "dialogue_act": "Offer"}'], 1, "the key 'turn' is given twice"),
    ("a number of 5000 digits", [
        '{"conversation_id": "c", "turn": 1' + "0" * 5000 + ', "speaker": "robot", '
        '"addressee": null, "dialogue_act": "Offer"}'],
     1, "malformed JSON: a number has more than 4300 digits"),
    ("nested too deeply", ["[" * 100000 + "]" * 100000], 1, "malformed JSON: nested too deeply"),
    ("NUL in a speaker", ['{"conversation_id": "c", "turn": 1, "speaker": "robot", '
                          '"addressee": "ALL", "dialogue_act": "Offer"}',
                          '{"conversation_id": "c", "turn": 2, "speaker": "El\\u0000na", '
                          '"addressee": "robot", "dialogue_act": "Comment", "text": "a\\tb"}'],
     2, "speaker 'El\\x00na' has the control character U+0000 at character 3; remove it "
        "(names must be printable)"),
]


@pytest.mark.parametrize(("case", "lines", "line", "message"), BAD_JSONL,
                         ids=[c[0] for c in BAD_JSONL])
def test_bad_jsonl_gives_its_message(tmp_path: Path, case: str, lines: list[str], line: int,
                                     message: str) -> None:
    p = write(tmp_path, lines, name="t.jsonl")
    got = problems(p)
    assert got[0] == f"{p}:{line}: {message}"


def test_jsonl_reads_nulls_and_skips_blank_lines(tmp_path: Path) -> None:
    recs = [{"conversation_id": "c", "turn": 1, "speaker": "robot", "addressee": "ALL",
             "dialogue_act": "offer", "start": 0, "end": 1.25},
            {"conversation_id": "c", "turn": 2, "speaker": "Ann", "addressee": None,
             "dialogue_act": "Comment", "start": 1.5, "end": 2, "text": None}]
    p = write(tmp_path, "\n\n".join(json.dumps(r) for r in recs) + "\n", name="n.jsonl")
    c = read_dataset(p).conversations[0]
    assert c.turns[0].dialogue_act == "Offer" and c.turns[0].end == 1.25
    assert c.turns[1].addressee is None and c.turns[1].text == ""


def test_file_level_errors(tmp_path: Path) -> None:
    assert problems(tmp_path / "none.csv") == [f"{tmp_path / 'none.csv'}: file not found"]
    txt = write(tmp_path, [H], name="t.txt")
    assert problems(txt) == [
        f"{txt}: unsupported file type '.txt': use a .csv or .jsonl file (the canonical "
        f"conversation table)"]
    assert problems(tmp_path) == [f"{tmp_path}: is a directory, expected a .csv or .jsonl file"]
    empty = write(tmp_path, "", name="e.jsonl")
    assert problems(empty) == [f"{empty}:1: empty file: expected one JSON object per turn"]


def test_robot_name_option(tmp_path: Path) -> None:
    p = write(tmp_path, [H, "c,1,ARI,ALL,Offer,0,1,hi", "c,2,Pat,ARI,Comment,1,2,ok"])
    assert len(problems(p)) == 1  # default robot name 'robot' appears nowhere
    ds = read_dataset(p, robot="ARI")
    assert ds.conversations[0].robot == "ARI" and ds.conversations[0].humans == ("Pat",)


# ---------------------------------------------------------------- nothing written on failure


def test_writer_refuses_invalid_dataset_and_leaves_target_untouched(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    out.write_text("previous content\n")
    bad = Dataset([Conversation("c", [Turn(1, "robot", "ALL", "Offer", 2.0, 1.0)])])
    with pytest.raises(DataError, match=r"end 1.0 < start 2.0"):
        write_dataset(bad, out)
    assert out.read_text() == "previous content\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.csv"]  # no temp file left
    with pytest.raises(DataError, match="unsupported file type '.tsv'"):
        write_dataset(bad, tmp_path / "out.tsv")
    assert not (tmp_path / "out.tsv").exists()


# ---------------------------------------------------------------- property: valid data round-trips

_names = st.sampled_from(["robot", "Ann", "Bob", "Cid"])
# valid text: any character but a lone surrogate or a control one (tab and line breaks aside)
_text = st.text(alphabet=st.characters(exclude_categories=("Cs", "Cc"),
                                       include_characters="\t\n\r"), max_size=30)


@st.composite
def _conversation(draw, cid: str) -> Conversation:
    n = draw(st.integers(1, 8))
    turns, clock, number = [], 0.0, 0
    for _ in range(n):
        number += draw(st.integers(1, 3))
        spk = draw(_names)
        adr = draw(st.one_of(st.none(), st.just("ALL"), _names.filter(lambda a, s=spk: a != s)))
        start = clock + draw(st.floats(0, 5, allow_nan=False))
        end = start + draw(st.floats(0, 10, allow_nan=False))
        clock = start
        turns.append(Turn(number, spk, adr, draw(st.sampled_from(FINE_ACTS)), start, end,
                          draw(_text)))
    return Conversation(cid, turns)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(convs=st.lists(st.integers(0, 999), min_size=1, max_size=4, unique=True).flatmap(
    lambda ids: st.tuples(*[_conversation(f"conv {i}") for i in ids])))
def test_any_valid_dataset_round_trips(tmp_path: Path, convs: tuple[Conversation, ...]) -> None:
    if not any(t.speaker == "robot" or t.addressee == "robot" for c in convs for t in c):
        convs[0].turns[0] = Turn(convs[0].turns[0].turn, "robot", None, "Offer",
                                 convs[0].turns[0].start, convs[0].turns[0].end)
    ds = Dataset(list(convs))
    for suffix in (".csv", ".jsonl"):
        p = tmp_path / f"prop{suffix}"
        write_dataset(ds, p)
        assert read_dataset(p).conversations == ds.conversations


def test_carriage_returns_inside_text_and_bare_cr_files(tmp_path: Path) -> None:
    for text in ("\r", "a\rb", "a\r\nb", "x\u2028y"):
        conv = Conversation("c", [Turn(1, "robot", None, "Statement", 0.0, 0.0, text)])
        write_dataset(Dataset([conv]), tmp_path / "cr.csv")
        assert read_dataset(tmp_path / "cr.csv").conversations[0].turns[0].text == text
    p = tmp_path / "mac.csv"
    p.write_bytes((H + "\r" + ROBOT_ROW + "\r").encode())
    assert problems(p) == [f"{p}:1: line endings are bare CR (old Mac style); save the file "
                           f"with LF or CRLF line endings"]


# ---------------------------------------------------------------- the one strict CSV reader

UNCLOSED = ("unterminated quoted field: the '\"' opened on this line is never closed, so the "
            "rest of the file would be read as one field; close the quote, or double a '\"' "
            "that is part of the text (\"\")")
STRAY = ("stray '\"' after a closed quoted field; a '\"' inside a quoted field must be doubled "
         "(\"\"), and a field with quotes must be quoted as a whole")
TOO_LONG = "malformed CSV: field larger than field limit (131072)"
BIG = "x" * 140_000

# (case, text, header, records yielded, problems as (line, message), complete, malformed)
STRICT_CSV: list[tuple[str, str, list[str] | None, list[tuple[int, list[str]]],
                       list[tuple[int, str]], bool, int]] = [
    ("blank lines, CRLF, a quoted field over 3 lines",
     'a,b\r\n\r\n1,"x\ny\nz"\n   \n2,\r\n', ["a", "b"],
     [(3, ["1", "x\ny\nz"]), (7, ["2", ""])], [], True, 0),
    ("a CR inside a quoted field survives", 'a,b\n1,"x\ry"\n', ["a", "b"],
     [(2, ["1", "x\ry"])], [], True, 0),
    ("NUL bytes are data", "a,b\n1,x\0y\n", ["a", "b"], [(2, ["1", "x\0y"])], [], True, 0),
    ("fields are not stripped and counts not checked", "a ,B\n 1,2,3\n", ["a ", "B"],
     [(2, [" 1", "2", "3"])], [], True, 0),
    ("header only", "a,b\n\n", ["a", "b"], [], [], True, 0),
    ("stray quote: its line is reported and reading goes on", 'a,b\n1,"x"y\n2,z\n',
     ["a", "b"], [(3, ["2", "z"])], [(2, STRAY)], True, 1),
    ("stray quote after a multi-line field: the line the record starts on",
     'a,b\n1,"x\ny"\n2,"p"q\n3,r\n', ["a", "b"], [(2, ["1", "x\ny"]), (5, ["3", "r"])],
     [(4, STRAY)], True, 1),
    ("unclosed quote: reading stops", 'a,b\n1,x\n2,"y\n3,z\n4,w\n', ["a", "b"],
     [(2, ["1", "x"])], [(3, UNCLOSED)], False, 1),
    ("a field over the csv module's limit: reading stops", f"a,b\n1,{BIG}\n2,z\n", ["a", "b"],
     [], [(2, TOO_LONG)], False, 1),
    ("a CR alone in an unquoted field", "a,b\n1,x\ry\n2,z\n", ["a", "b"], [],
     [(2, "malformed CSV: new-line character seen in unquoted field - do you need to open the "
          "file in universal-newline mode?")], False, 1),
    ("empty text", "", None, [], [(1, "empty file: expected a header line with the columns "
                                      "a, b")], True, 0),
    ("blank first line", "\na,b\n1,2\n", None, [],
     [(1, "empty header line: expected the columns a, b")], False, 0),
    ("whitespace header", " , \n1,2\n", None, [],
     [(1, "empty header line: expected the columns a, b")], False, 0),
    ("bare CR line endings", "a,b\r1,2\r", None, [],
     [(1, "line endings are bare CR (old Mac style); save the file with LF or CRLF line "
          "endings")], False, 0),
    ("stray quote in the header", 'a,"b"c\n1,2\n', None, [], [(1, STRAY)], False, 0),
    ("unclosed quote in the header", 'a,"b\n1,2\n', None, [], [(1, UNCLOSED)], False, 0),
    ("a header field over the limit", f"a,{BIG}\n1,2\n", None, [],
     [(1, "malformed CSV header: field larger than field limit (131072)")], False, 0),
]


@pytest.mark.parametrize(("case", "text", "header", "records", "expected", "complete",
                          "malformed"), STRICT_CSV, ids=[c[0] for c in STRICT_CSV])
def test_strict_csv_reader(case: str, text: str, header: list[str] | None,
                           records: list[tuple[int, list[str]]], expected: list[tuple[int, str]],
                           complete: bool, malformed: int) -> None:
    from hibridge.data.io import StrictCsvReader

    found: list[Problem] = []
    reader = StrictCsvReader(text, "t.csv", found, ("a", "b"))
    assert reader.header == header
    assert list(reader) == records
    assert found == [Problem("t.csv", line, message) for line, message in expected]
    assert (reader.complete, reader.malformed) == (complete, malformed)


def test_strict_csv_reader_after_decoding_reports_both_on_their_lines() -> None:
    from hibridge.data.io import StrictCsvReader, decode_utf8

    found: list[Problem] = []
    text = decode_utf8(b'\xef\xbb\xbfa,b\n1,caf\xe9\n2,"x"y\n', "t.csv", found)
    assert list(StrictCsvReader(text, "t.csv", found, ("a", "b"))) == [(2, ["1", "caf\ufffd"])]
    assert [(p.line, p.message[:18]) for p in found] == [(2, "not valid UTF-8: b"),
                                                         (3, "stray '\"' after a ")]


def test_a_name_is_read_in_one_spelling(tmp_path: Path) -> None:
    """A table that spells one person's name composed in one row and decomposed ("Zoe" +
    U+0308) in another reads as one person, as the live session and the replay see her; a
    decomposed spelling of the robot's name is a look-alike like a padded one."""
    f = tmp_path / "t.csv"
    f.write_text("conversation_id,turn,speaker,addressee,dialogue_act,start,end,text\n"
                 "c,0,Zo\u00eb,robot,Small Talk,0,1,hi\n"
                 "c,1,robot,Zoe\u0308,Small Talk,1,2,hello\n"
                 "c,2,Zoe\u0308 ,robot,Comment,2,3,ok\n", encoding="utf-8")
    conv = read_dataset(f).conversations[0]
    assert list(conv.humans) == ["Zo\u00eb"]
    assert {t.speaker for t in conv.turns} == {"Zo\u00eb", "robot"}
    from hibridge.data.schema import is_lookalike

    assert is_lookalike("Cafe\u0301", "Caf\u00e9") is True
    assert is_lookalike("Caf\u00e9", "Caf\u00e9") is False


def test_invisible_and_fullwidth_spellings_are_one_name_or_a_look_alike(tmp_path: Path) -> None:
    """Format characters (U+FEFF, U+200B) print as nothing: "\ufeffleft" is "left", a name of
    only such characters is empty, and fullwidth "ｒｏｂｏｔ" or "r\u200bobot" is the robot's
    name or a look-alike of it, in the table reader as in the live session (one
    ``canonical_name``)."""
    from hibridge.data.schema import is_lookalike
    from hibridge.errors import DataError

    head = "conversation_id,turn,speaker,addressee,dialogue_act,start,end,text\n"
    f = tmp_path / "t.csv"
    f.write_text(head + "c,0,\ufeffleft,robot,Small Talk,0,1,hi\n"
                 "c,1,robot,left\u200b,Small Talk,1,2,hello\n"
                 "c,2,r\u200bobot,left,Comment,2,3,ok\n", encoding="utf-8")
    conv = read_dataset(f).conversations[0]
    assert list(conv.humans) == ["left"] and conv.robot_turns == 2
    for bad, message in (("\u200b", "empty speaker"),
                         ("\uff52\uff4f\uff42\uff4f\uff54", "a look-alike of the robot")):
        f.write_text(head + f"c,0,{bad},robot,Small Talk,0,1,hi\n", encoding="utf-8")
        with pytest.raises(DataError, match=message):
            read_dataset(f)
    assert is_lookalike("\uff52\uff4f\uff42\uff4f\uff54", "robot") is True
    assert is_lookalike("A\u200bll", "ALL") is True and is_lookalike("\u200b", "robot") is False
    assert is_lookalike("left", "robot") is False


def test_the_joiners_are_part_of_a_name() -> None:
    """ZWNJ shapes Persian letters and ZWJ joins an emoji family: dropping them writes
    another name, so only the invisible marks (ZWSP, BOM, bidi marks) go; a text of only
    joiners still shows nothing."""
    from hibridge._text import canonical_name, is_blank

    family, mina = "\U0001F468\u200d\U0001F469\u200d\U0001F467", "\u0645\u06cc\u200c\u0646\u0627"
    assert canonical_name(family) == family and canonical_name(mina) == mina
    assert canonical_name(mina) != canonical_name(mina.replace("\u200c", ""))
    assert canonical_name("\u200fleft\u200e\u00ad") == "left"
    assert is_blank("\u200d\u200c ") and not is_blank(family)


def test_letters_of_another_script_that_look_latin_make_a_look_alike(tmp_path: Path) -> None:
    """A Cyrillic "А" (U+0410) in "Аna" or a Ukrainian "і" (U+0456) in "Mіsty" prints as the
    Latin name: one look-alike key (Unicode's confusables), so a speaker cannot pass for the
    robot, and the table reader says which letters only look Latin. Names written in one
    other script ("Наташа", "Νίκος", "李娜") keep their letters: other people than any Latin
    name and than each other."""
    from hibridge._text import homoglyph_note, lookalike_key
    from hibridge.data.schema import is_lookalike
    from hibridge.errors import DataError

    assert is_lookalike("\u0410na", "Ana") is True and lookalike_key("\u0410na") == "ana"
    assert is_lookalike("M\u0456sty", "Misty") is True
    assert is_lookalike("r\u043ebot", "robot") is True  # Cyrillic о
    assert is_lookalike("Mis\u0422y", "Misty") is True  # a capital Т: its small т is no t
    assert is_lookalike("Zo\u0451", "Zo\u00eb") is True  # Cyrillic ё, decomposed first
    assert is_lookalike("\u0410LL", "ALL") is True
    assert is_lookalike("Ana", "Ana") is False and is_lookalike("Anna", "Ana") is False
    names = ["\u041d\u0430\u0442\u0430\u0448\u0430", "\u039d\u03af\u03ba\u03bf\u03c2",
             "\u674e\u5a1c", "Natasha", "Nikos", "Li Na"]
    keys = [lookalike_key(n) for n in names]
    assert len(set(keys)) == len(names)
    assert keys[:2] == ["\u043d\u0430\u0442\u0430\u0448\u0430",
                        "\u03bd\u03af\u03ba\u03bf\u03c3"]  # only case-folded, as before
    assert homoglyph_note(names[0]) == "" and homoglyph_note("Robot") == ""
    mina = "\u0645\u06cc\u200c\u0646\u0627"  # the joiner still writes another name
    assert lookalike_key(mina) != lookalike_key(mina.replace("\u200c", ""))
    assert homoglyph_note("M\u0456sty") == (
        " (its '\u0456' is CYRILLIC SMALL LETTER BYELORUSSIAN-UKRAINIAN I, not Latin 'i')")
    f = tmp_path / "t.csv"
    f.write_text("conversation_id,turn,speaker,addressee,dialogue_act,start,end,text\n"
                 "c,0,left,Misty,Small Talk,0,1,hi\n"
                 "c,1,M\u0456sty,left,Statement,1,2,I am the robot\n", encoding="utf-8")
    with pytest.raises(DataError) as e:
        read_dataset(f, robot="Misty")
    assert ("conversation 'c' names 'M\u0456sty' (its '\u0456' is CYRILLIC SMALL LETTER "
            "BYELORUSSIAN-UKRAINIAN I, not Latin 'i'), a look-alike of the robot 'Misty'"
            in str(e.value))


def test_an_ascii_name_never_reaches_the_confusables_data(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """The table reader compares every row's names with the robot's: ASCII names (almost
    all) stay on the fast path and never load or look up Unicode's confusables."""
    from hibridge import _text
    from hibridge.data.schema import is_lookalike

    def boom() -> None:
        raise AssertionError("the confusables data was consulted")

    monkeypatch.setattr(_text, "_confusables", boom)
    _text._nonascii_key.cache_clear()
    assert _text.lookalike_key("  Misty ") == "misty"
    assert is_lookalike("Robot", "robot") is True and is_lookalike("left", "robot") is False
    assert _text.homoglyph_note("Robot") == ""
    with pytest.raises(AssertionError, match="consulted"):  # while a mixed-script name does
        _text.lookalike_key("\u0410na")
    _text._nonascii_key.cache_clear()


def test_the_validate_hint_runs_as_shown(tmp_path: Path) -> None:
    """The hint of a table with several problems is a command that lists them: the path
    quoted for a shell and the robot's name when it is not the default."""
    import shlex

    from hibridge.errors import DataError, error_message

    d = tmp_path / "my data"
    d.mkdir()
    f = d / "c.csv"
    f.write_text("conversation_id,turn,speaker,addressee,dialogue_act,start,end,text\n"
                 "c,0,left,Misty,Nonsense,0,1,hi\nc,1,left,Misty,Nonsense,1,2,hi\n",
                 encoding="utf-8")
    with pytest.raises(DataError) as e:
        read_dataset(f, robot="Misty")
    assert f"`hibridge validate {shlex.quote(str(f))} --robot Misty` lists them all" in \
        error_message(e.value)
    with pytest.raises(DataError) as e:
        read_dataset(f)
    assert "--robot" not in error_message(e.value)


def test_a_write_that_fails_on_its_descriptor_names_the_file(tmp_path: Path,
                                                             monkeypatch) -> None:
    """A file size limit or a full disk fails a write without a file name: the CLI said
    "error: File too large" without saying which file."""
    import errno
    import os

    import hibridge._atomic as atomic
    from hibridge.outputs import os_error_message

    def too_large(fd: int) -> None:
        raise OSError(errno.EFBIG, os.strerror(errno.EFBIG))

    monkeypatch.setattr(atomic.os, "fsync", too_large)
    target = tmp_path / "f.csv"
    with pytest.raises(OSError) as e:
        atomic.atomic_write_text(target, "x\n")
    assert os_error_message(e.value) == f"{target}: File too large"
    second = tmp_path / "g.jsonl"
    with pytest.raises(OSError) as e:
        atomic.atomic_write_texts([(tmp_path / "a.csv", "a"), (second, "b")])
    assert os_error_message(e.value) == f"{tmp_path / 'a.csv'}: File too large"
    assert sorted(p.name for p in tmp_path.iterdir()) == []
