"""Read, write and validate the canonical conversation table (CSV or JSONL).

The format is chosen by the file suffix: ``.csv`` (UTF-8, a header row, columns
``schema.COLUMNS``) or ``.jsonl`` (one JSON object per turn with the same keys). Every reader
collects *all* problems of a file and reports them as ``file:line: message`` in one
``DataError``, so a user fixes a file in one pass instead of one error at a time.

Decisions (documented here because they are part of the format):

- Rows of different conversations may be interleaved in a file; conversations keep the order of
  their first row, and within a conversation turn numbers must strictly increase in file order.
  A repeated (conversation, turn) pair is reported as a duplicate.
- Dialogue acts are case- and space-insensitive on read (``"factual  question"``) and written in
  their canonical spelling. An empty addressee means unknown (``None``).
- ``start``/``end`` are optional. A conversation gives both for every turn or neither for any;
  a mixture is an error. An untimed conversation gets durations estimated from its text
  (``schema.estimate_timings``) and ``Conversation.timing = "estimated"``.
- Extra columns/keys are ignored (a file may carry its own annotations); duplicate header names
  are an error. A UTF-8 byte-order mark is accepted; blank lines are skipped.
- At least one turn of the file must involve the robot (as speaker or addressee), and no
  conversation may name a look-alike of it instead: otherwise the robot name is almost
  certainly wrong (``--robot``, or a
  misspelling in one conversation).
- CSV quoting is strict: an unclosed ``"`` (which would swallow the rest of the file) or a stray
  ``"`` after a closed quoted field is an error on the line where the field starts.

The writer always writes explicit ``start``/``end`` (``repr`` of floats, so values round-trip
exactly). Facts the table cannot hold — the dataset's notes (e.g. how timings were estimated) and
which conversations have estimated timings — go to a sidecar ``<file>.meta.json`` that records
the SHA-256 of the table it describes; the reader uses it only when the hash matches, so a stale
sidecar is never applied to a changed table.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shlex
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hibridge._atomic import atomic_open, atomic_write_text
from hibridge._json import digit_limit_problem
from hibridge._text import canonical_name, homoglyph_note
from hibridge.data.schema import (
    COLUMNS,
    DEFAULT_ROBOT,
    REQUIRED_COLUMNS,
    Conversation,
    Dataset,
    Turn,
    check_conversation,
    estimate_timings,
    is_lookalike,
)
from hibridge.errors import DataError, Problem
from hibridge.taxonomy import FINE_ACTS, canonical_act

#: Suffixes of the two canonical formats.
FORMATS: dict[str, str] = {".csv": "csv", ".jsonl": "jsonl"}
#: Sidecar suffix and format tag.
META_SUFFIX = ".meta.json"
META_FORMAT = "hibridge-conversations-meta"
META_VERSION = 1


def _format_of(path: Path) -> str:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise DataError(Problem(
            str(path), None,
            f"unsupported file type {path.suffix or '(no suffix)'!r}: "
            f"use a .csv or .jsonl file (the canonical conversation table)"))
    return fmt


def meta_path(path: str | os.PathLike[str]) -> Path:
    """The sidecar file holding a table's notes and timing provenance."""
    p = Path(path)
    return p.with_name(p.name + META_SUFFIX)


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


@dataclass(slots=True)
class _Row:
    """One parsed row before grouping: the turn (or None if unusable) and its source line."""

    line: int
    cid: str
    turn: int
    speaker: str
    addressee: str | None
    act: str
    start: float | None
    end: float | None
    text: str


def decode_utf8(data: bytes, file: str, problems: list[Problem]) -> str:
    """Decode UTF-8, reporting every undecodable line (with the byte's offset) and going on
    with replacement characters so the rest of the file is still checked."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        pass
    offset = 0
    for lineno, raw in enumerate(data.split(b"\n"), start=1):
        try:
            raw.decode("utf-8")
        except UnicodeDecodeError as e:
            problems.append(Problem(
                file, lineno,
                f"not valid UTF-8: byte 0x{raw[e.start]:02x} at byte {offset + e.start} of the "
                f"file (column {e.start + 1} of the line); save the file as UTF-8"))
        offset += len(raw) + 1
    return data.decode("utf-8", errors="replace")


def _number(value: Any, name: str, file: str, line: int,
            problems: list[Problem]) -> float | None:
    """A start/end value: None when empty/absent, else a finite float (problem otherwise)."""
    if value is None:
        return None
    if isinstance(value, bool):
        problems.append(Problem(file, line, f"{name} {value!r} is not a number"))
        return None
    if isinstance(value, int | float):
        x = float(value)
    else:
        s = str(value).strip()
        if not s:
            return None
        try:
            x = float(s)
        except ValueError:
            problems.append(Problem(file, line, f"{name} {s!r} is not a number (seconds)"))
            return None
    if not math.isfinite(x):
        problems.append(Problem(file, line, f"{name} {value!r} is not a finite number"))
        return None
    return x


#: The largest turn number a table may hold (an int64: numpy arrays and other tools read it).
_MAX_TURN = 2**63 - 1


def _integer(value: Any, file: str, line: int, problems: list[Problem]) -> int | None:
    if isinstance(value, bool):
        problems.append(Problem(file, line, f"turn {value!r} is not an integer"))
        return None
    if isinstance(value, int):
        turn = value
    elif isinstance(value, float) and value.is_integer():
        turn = int(value)
    else:
        s = "" if value is None else str(value).strip()
        if not s:
            problems.append(Problem(file, line, "empty turn number"))
            return None
        try:
            turn = int(s)
        except ValueError:
            problems.append(Problem(file, line, f"turn {s!r} is not an integer"))
            return None
    if not -_MAX_TURN <= turn <= _MAX_TURN:
        problems.append(Problem(file, line, f"turn {turn} is too large (at most {_MAX_TURN})"))
        return None
    return turn


def _text_field(value: Any) -> str:
    if value is None:
        return ""
    return value if isinstance(value, str) else str(value)


def _parse_record(rec: dict[str, Any], file: str, line: int,
                  problems: list[Problem]) -> _Row | None:
    """Field-level checks of one row; returns None when the row cannot become a turn."""
    n_before = len(problems)
    cid = _text_field(rec.get("conversation_id")).strip()
    if not cid:
        problems.append(Problem(file, line, "empty conversation_id"))
    turn = _integer(rec.get("turn"), file, line, problems)
    speaker = canonical_name(_text_field(rec.get("speaker")))
    if not speaker:
        problems.append(Problem(file, line, "empty speaker"))
    addressee = canonical_name(_text_field(rec.get("addressee"))) or None
    raw_act = _text_field(rec.get("dialogue_act")).strip()
    if not raw_act:
        problems.append(Problem(
            file, line, f"empty dialogue_act; allowed: {', '.join(FINE_ACTS)}"))
    # An unknown act is kept verbatim: check_conversation reports it (with the allowed labels).
    act = canonical_act(raw_act) or raw_act
    start = _number(rec.get("start"), "start", file, line, problems)
    end = _number(rec.get("end"), "end", file, line, problems)
    raw_start, raw_end = rec.get("start"), rec.get("end")
    has_start = raw_start is not None and str(raw_start).strip() != ""
    has_end = raw_end is not None and str(raw_end).strip() != ""
    if has_start and not has_end:
        problems.append(Problem(file, line, "start given without end; give both or neither"))
    elif has_end and not has_start:
        problems.append(Problem(file, line, "end given without start; give both or neither"))
    if len(problems) > n_before or turn is None:
        return None
    return _Row(line, cid, turn, speaker, addressee, act, start, end,
                _text_field(rec.get("text")))


def _check_header(names: list[str], file: str, problems: list[Problem]) -> bool:
    ok = True
    seen: set[str] = set()
    for n in names:
        if n in seen:
            problems.append(Problem(file, 1, f"duplicate column {n!r}"))
            ok = False
        seen.add(n)
    if any(col not in seen for col in REQUIRED_COLUMNS):
        joined = ",".join(names)
        for delimiter, label in ((";", "';'"), ("\t", "tabs")):
            split = {c.strip() for c in joined.split(delimiter)}
            if delimiter in joined and all(col in split for col in REQUIRED_COLUMNS):
                # one problem, not one per column the comma split could not find
                problems.append(Problem(
                    file, 1, f"the file seems to use {label} as a delimiter (its header "
                             f"splits into the columns on {label}); save it comma-separated"))
                return False
    for col in REQUIRED_COLUMNS:
        if col not in seen:
            problems.append(Problem(
                file, 1,
                f"missing required column {col!r} (required: {', '.join(REQUIRED_COLUMNS)}; "
                f"optional: start, end, text)"))
            ok = False
    return ok


def _fast_csv(names: list[str]):
    """A parser for regular CSV rows (the common case) that returns None at the first
    irregularity, so ``_parse_record`` re-parses that row and reports the problem. It makes
    reading several times faster without a second definition of what is valid."""
    i_cid, i_turn, i_spk, i_adr, i_act = (names.index(c) for c in REQUIRED_COLUMNS)
    i_start = names.index("start") if "start" in names else None
    i_end = names.index("end") if "end" in names else None
    i_text = names.index("text") if "text" in names else None
    acts: dict[str, str | None] = {}
    isfinite = math.isfinite

    def parse(f: list[str], line: int) -> _Row | None:
        cid, spk = f[i_cid].strip(), canonical_name(f[i_spk])
        raw_act = f[i_act]
        act = acts.get(raw_act)
        if act is None:
            act = acts[raw_act] = canonical_act(raw_act)
        if not cid or not spk or act is None:
            return None
        try:
            turn = int(f[i_turn])
        except ValueError:
            return None
        if not -_MAX_TURN <= turn <= _MAX_TURN:
            return None
        s = f[i_start].strip() if i_start is not None else ""
        e = f[i_end].strip() if i_end is not None else ""
        start = end = None
        if s or e:
            if not (s and e):
                return None
            try:
                start, end = float(s), float(e)
            except ValueError:
                return None
            if not (isfinite(start) and isfinite(end)):
                return None
        return _Row(line, cid, turn, spk, canonical_name(f[i_adr]) or None, act, start, end,
                    f[i_text] if i_text is not None else "")

    return parse


def _csv_error_message(e: csv.Error) -> tuple[str, bool]:
    """(message, whether reading can go on at the next line) for a ``csv.Error``.

    An unclosed quote makes the reader consume the rest of the file as one field, so nothing
    after it can be read; a stray quote after a closed one spoils only its own line."""
    text = str(e)
    if "unexpected end of data" in text:
        return ("unterminated quoted field: the '\"' opened on this line is never closed, so "
                "the rest of the file would be read as one field; close the quote, or double "
                "a '\"' that is part of the text (\"\")"), False
    if "expected after '\"'" in text:
        return ("stray '\"' after a closed quoted field; a '\"' inside a quoted field must be "
                "doubled (\"\"), and a field with quotes must be quoted as a whole"), True
    return f"malformed CSV: {e}", False


class StrictCsvReader:
    """The records of a strict CSV text as ``(line, fields)``, every malformation recorded
    in ``problems`` as ``file:line: message`` instead of raised.

    Every CSV file hibridge reads as data (the conversation table, an importer's side table,
    ``folds.csv``; not the shell's yes/no look at whether a file is its own recording) goes
    through this one reader, so a stray or unclosed quote, a field over
    the csv module's limit or bare-CR line endings get the same message on the same line
    whichever file it is. Lines are physical (LF-terminated, as in editors and in
    :func:`decode_utf8`'s reports) and a record's line is the one it starts on. Quoting is
    strict: an unclosed ``"`` would otherwise swallow the rest of the file into one field.

    ``header`` is the first record as read (not normalised), or None when the text has no
    usable header line (empty text, a blank first line, a malformed one, bare-CR line
    endings; the problem is recorded and iteration yields nothing). ``columns`` only words
    those messages. Iterating yields the records after the header, skipping blank lines; a
    malformed record is recorded and skipped (``malformed`` counts them). After an error the
    csv module cannot recover from (an unclosed quote, an over-long field) reading stops and
    ``complete`` is False: checks of the whole file must not judge the unread rest. The
    records can be iterated once.
    """

    def __init__(self, text: str, file: str, problems: list[Problem],
                 columns: Iterable[str]) -> None:
        self.file = file
        self.problems = problems
        self.complete = True
        self.malformed = 0
        self.header: list[str] | None = None
        expected = ", ".join(columns)
        # newline="\n": physical lines end at LF only, so a CR inside a quoted field survives
        # and line numbers agree with the encoding check and with editors.
        self._reader = csv.reader(io.StringIO(text, newline="\n"), strict=True)
        if "\r" in text and "\n" not in text:
            self._stop(1, "line endings are bare CR (old Mac style); save the file with LF or "
                          "CRLF line endings")
            return
        try:
            header = next(self._reader)
        except StopIteration:  # nothing unread: ``complete`` stays True
            problems.append(Problem(
                file, 1, f"empty file: expected a header line with the columns {expected}"))
            return
        except csv.Error as e:
            message, _ = _csv_error_message(e)
            self._stop(1, message if message.startswith(("unterminated", "stray"))
                       else f"malformed CSV header: {e}")
            return
        if not any(h.strip() for h in header):
            self._stop(1, f"empty header line: expected the columns {expected}")
            return
        self.header = header

    def _stop(self, line: int, message: str) -> None:
        """Record a problem that leaves the rest of the text unread."""
        self.problems.append(Problem(self.file, line, message))
        self.complete = False

    def __iter__(self) -> Iterator[tuple[int, list[str]]]:
        if self.header is None:
            return
        reader = self._reader
        last = reader.line_num
        while True:
            try:
                fields = next(reader)
            except StopIteration:
                return
            except csv.Error as e:
                self.malformed += 1
                message, recoverable = _csv_error_message(e)
                self.problems.append(Problem(self.file, last + 1, message))
                if not recoverable:  # the csv module consumed (or cannot read) the rest
                    self.complete = False
                    return
                last = reader.line_num
                continue
            line, last = last + 1, reader.line_num
            if not fields or (len(fields) == 1 and not fields[0].strip()):
                continue
            yield line, fields


def _csv_rows(text: str, file: str, problems: list[Problem],
              complete: list[bool] | None = None) -> list[_Row]:
    """The rows of a CSV table; ``complete[0]`` is set False when a structural error stopped
    reading before the end (later checks then must not judge the unread rest)."""
    complete = [True] if complete is None else complete
    records = StrictCsvReader(text, file, problems, COLUMNS)
    if records.header is None:
        return []
    names = [h.strip().lower() for h in records.header]
    if not _check_header(names, file, problems):
        return []
    width = len(names)
    fast = _fast_csv(names)
    rows: list[_Row] = []
    n_records = 0
    for line, fields in records:
        n_records += 1
        if len(fields) != width:
            problems.append(Problem(
                file, line,
                f"expected {width} fields (as in the header), got {len(fields)}; "
                f"quote fields that contain commas"))
            continue
        row = fast(fields, line)
        if row is None:  # something is irregular: the full checks say what
            row = _parse_record(dict(zip(names, fields, strict=True)), file, line, problems)
        if row is not None:
            rows.append(row)
    complete[0] = records.complete
    if n_records == 0 and records.malformed == 0:
        problems.append(Problem(file, 1, "no turns: the file has a header but no rows"))
    return rows


#: The JSON types each key of a JSONL turn may have (``None``: null). A table read from CSV
#: has strings only; JSON says what a value is, so a name that is a number or an object, a
#: time given as a string, is a mistake of the writer, said on its line.
_JSON_TYPES: dict[str, tuple[tuple[type, ...], str]] = {
    "conversation_id": ((str, int), "a string (or an integer)"),
    "turn": ((int, float), "an integer"),
    "speaker": ((str,), "a string"),
    "addressee": ((str, type(None)), "a string or null"),
    "dialogue_act": ((str,), "a string"),
    "start": ((int, float, type(None)), "a number of seconds or null"),
    "end": ((int, float, type(None)), "a number of seconds or null"),
    "text": ((str, type(None)), "a string or null"),
}


def _json_type_problems(rec: dict[str, Any]) -> list[str]:
    out = []
    for key, (types, what) in _JSON_TYPES.items():
        value = rec.get(key)
        if key in rec and (isinstance(value, bool) or not isinstance(value, types)):
            kind = "null" if value is None else {
                dict: "an object", list: "an array", bool: "a boolean", str: "a string",
                int: "an integer", float: "a number"}.get(type(value), "another value")
            out.append(f"{key!r} must be {what}, got {kind}")
    return out


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``json.loads``' object hook: a key given twice is refused (the last one would win
    silently, and the error would land on a later line)."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


class _DuplicateKey(Exception):
    pass


def _jsonl_rows(text: str, file: str, problems: list[Problem]) -> list[_Row]:
    rows: list[_Row] = []
    n_records = 0
    for line, raw in enumerate(text.split("\n"), start=1):
        if not raw.strip():
            continue
        n_records += 1
        try:
            rec = json.loads(raw, object_pairs_hook=_no_duplicate_keys)
        except json.JSONDecodeError as e:
            problems.append(Problem(file, line, f"malformed JSON: {e.msg} (column {e.colno})"))
            continue
        except _DuplicateKey as e:
            problems.append(Problem(file, line, f"the key {e.args[0]!r} is given twice"))
            continue
        except (ValueError, RecursionError) as e:  # Python's limits: int digits, nesting
            problem = digit_limit_problem(e) or "nested too deeply"
            problems.append(Problem(file, line, f"malformed JSON: {problem}"))
            continue
        if not isinstance(rec, dict):
            problems.append(Problem(
                file, line, f"expected a JSON object per line, got {type(rec).__name__}"))
            continue
        wrong = _json_type_problems(rec)
        if wrong:
            problems.extend(Problem(file, line, w) for w in wrong)
            continue
        missing = [c for c in REQUIRED_COLUMNS if c not in rec]
        if missing:
            problems.append(Problem(
                file, line,
                f"missing required key{'s' if len(missing) > 1 else ''} "
                f"{', '.join(repr(m) for m in missing)} (required: {', '.join(REQUIRED_COLUMNS)})"))
            continue
        row = _parse_record(rec, file, line, problems)
        if row is not None:
            rows.append(row)
    if n_records == 0:
        problems.append(Problem(file, 1, "empty file: expected one JSON object per turn"))
    return rows


def _group(rows: list[_Row], robot: str, file: str, problems: list[Problem],
           check_robot: bool = True) -> list[Conversation]:
    """Rows -> conversations: duplicates, timing consistency, estimation, shared checks.
    ``check_robot`` False skips the robot-involvement checks (the file was not read to its
    end, so a conversation's robot turns may be in the unread part)."""
    groups: dict[str, list[_Row]] = {}
    for r in rows:
        groups.setdefault(r.cid, []).append(r)
    conversations: list[Conversation] = []
    for cid, grp in groups.items():
        first_line: dict[int, int] = {}
        kept: list[_Row] = []
        for r in grp:
            if r.turn in first_line:
                problems.append(Problem(
                    file, r.line,
                    f"duplicate turn {r.turn} of conversation {cid!r} "
                    f"(first at line {first_line[r.turn]})"))
                continue
            first_line[r.turn] = r.line
            kept.append(r)
        timed = [r.start is not None for r in kept]
        mixed = 0 < sum(timed) < len(kept)
        if mixed:
            ref = kept[0]
            for r, t in zip(kept, timed, strict=True):
                if t != timed[0]:
                    problems.append(Problem(
                        file, r.line,
                        f"conversation {cid!r} mixes timed and untimed turns: this turn "
                        f"{'has' if t else 'has no'} start/end but its first turn "
                        f"(line {ref.line}) {'has' if timed[0] else 'has none'}; give start and "
                        f"end for every turn of a conversation or for none"))
            continue
        turns = [Turn(r.turn, r.speaker, r.addressee, r.act,
                      r.start if r.start is not None else 0.0,
                      r.end if r.end is not None else 0.0, r.text) for r in kept]
        timing = "recorded"
        if kept and not timed[0]:
            turns = estimate_timings(turns)
            timing = "estimated"
        conv = Conversation(cid, turns, robot=robot, timing=timing)
        problems.extend(check_conversation(conv, file, [r.line for r in kept]))
        conversations.append(conv)
    if not check_robot or not rows:
        return conversations
    if not any(r.speaker == robot or r.addressee == robot for r in rows):
        problems.append(Problem(
            file, None,
            f"no turn involves the robot {robot!r} as speaker or addressee; "
            f"give the robot's name as it appears in the file (--robot NAME)"))
        return conversations
    # Per conversation too: the robot's name misspelt ('Robot') would silently turn the robot
    # into a human there. Only a look-alike of the robot's name is refused: a conversation
    # the robot took no part in is legitimate data.
    for cid, grp in groups.items():
        hit = next(((r, n) for r in grp for n in (r.speaker, r.addressee)
                    if is_lookalike(n, robot)), None)
        if hit is not None:
            row, alike = hit
            problems.append(Problem(
                file, row.line,
                f"conversation {cid!r} names {alike!r}{homoglyph_note(alike)}, a look-alike of "
                f"the robot {robot!r}; "
                f"spell the robot's name as in the rest of the file (names are "
                f"case-sensitive)"))
    return conversations


def _read(path: Path, robot: str) -> tuple[Dataset | None, list[Problem]]:
    file = str(path)
    if not path.exists():
        return None, [Problem(file, None, "file not found")]
    if path.is_dir():
        return None, [Problem(file, None, "is a directory, expected a .csv or .jsonl file")]
    fmt = _format_of(path)
    data = path.read_bytes()
    problems: list[Problem] = []
    text = decode_utf8(data, file, problems)
    complete = [True]
    rows = (_csv_rows(text, file, problems, complete) if fmt == "csv"
            else _jsonl_rows(text, file, problems))
    conversations = _group(rows, robot, file, problems, check_robot=complete[0])
    if problems:
        problems.sort(key=lambda p: (p.line is None, p.line or 0))
        return None, problems
    ds = Dataset(conversations, name=path.stem, source=file)
    _apply_meta(ds, path, data)
    return ds, []


def _apply_meta(ds: Dataset, path: Path, data: bytes) -> None:
    """Restore notes and estimated-timing flags from a sidecar that matches this table."""
    mp = meta_path(path)
    if not mp.is_file():
        return
    try:
        meta = json.loads(mp.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return
    if (not isinstance(meta, dict) or meta.get("format") != META_FORMAT
            or meta.get("sha256") != hashlib.sha256(data).hexdigest()):
        return
    ds.name = str(meta.get("name") or ds.name)
    if meta.get("source"):
        ds.source = str(meta["source"])
    ds.notes = [str(n) for n in meta.get("notes", [])]
    estimated = set(meta.get("estimated_timing", []))
    for c in ds.conversations:
        if c.conversation_id in estimated:
            c.timing = "estimated"


def validate_file(path: str | os.PathLike[str], robot: str = DEFAULT_ROBOT) -> list[Problem]:
    """Every problem of a canonical CSV/JSONL file (empty list = valid), in line order."""
    p = Path(path)
    try:
        _, problems = _read(p, robot)
    except DataError as e:
        return e.problems
    return problems


def read_dataset(path: str | os.PathLike[str], robot: str = DEFAULT_ROBOT) -> Dataset:
    """Read and validate a canonical CSV/JSONL file; raises ``DataError`` listing every problem."""
    ds, problems = _read(Path(path), robot)
    if problems or ds is None:
        # validate_file reads with the same _read: `hibridge validate` lists every problem
        robot_opt = "" if robot == DEFAULT_ROBOT else f" --robot {shlex.quote(robot)}"
        raise DataError(problems, listed_by=f"hibridge validate {shlex.quote(str(path))}"
                                            f"{robot_opt}")
    return ds


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def _num(x: float) -> str:
    return repr(float(x))


def _records(dataset: Dataset) -> Iterable[tuple[Conversation, Turn]]:
    for conv in dataset.conversations:
        for t in conv.turns:
            yield conv, t


def _check_writable(dataset: Dataset) -> None:
    problems: list[Problem] = []
    for conv in dataset.conversations:
        problems.extend(check_conversation(conv, f"<conversation {conv.conversation_id}>"))
        if not conv.conversation_id.strip():
            problems.append(Problem("<dataset>", None, "empty conversation_id"))
    if problems:
        raise DataError(problems)


def dataset_text(dataset: Dataset, fmt: str = "csv") -> str:
    """The canonical table of ``dataset`` as CSV or JSONL text: what ``write_dataset``
    writes (invalid conversations refused, acts in canonical spelling)."""
    if fmt not in ("csv", "jsonl"):
        raise DataError(f"unknown table format {fmt!r}; expected csv or jsonl")
    _check_writable(dataset)
    buf = io.StringIO(newline="")
    if fmt == "csv":
        w = csv.writer(buf, lineterminator="\n")
        # QUOTE_MINIMAL only quotes characters of the line terminator ("\n"): a row with a bare
        # CR is written fully quoted, or the reader would take the CR for a line break.
        w_cr = csv.writer(buf, lineterminator="\n", quoting=csv.QUOTE_ALL)
        w.writerow(COLUMNS)
        for conv, t in _records(dataset):
            row = (conv.conversation_id, t.turn, t.speaker, t.addressee or "",
                   t.dialogue_act, _num(t.start), _num(t.end), t.text)
            (w_cr if "\r" in t.text or "\r" in conv.conversation_id else w).writerow(row)
    else:
        for conv, t in _records(dataset):
            rec = {"conversation_id": conv.conversation_id, "turn": t.turn,
                   "speaker": t.speaker, "addressee": t.addressee,
                   "dialogue_act": t.dialogue_act, "start": float(t.start),
                   "end": float(t.end), "text": t.text}
            buf.write(json.dumps(rec, ensure_ascii=False))
            buf.write("\n")
    return buf.getvalue()


def write_dataset(dataset: Dataset, path: str | os.PathLike[str]) -> None:
    """Write ``dataset`` atomically as CSV or JSONL (by suffix), acts in canonical spelling.

    Invalid conversations are refused (``DataError``) before anything is written. A sidecar
    ``<path>.meta.json`` is written when the dataset has notes or estimated timings, and
    removed otherwise so no stale one is left behind.
    """
    p = Path(path)
    data = dataset_text(dataset, _format_of(p)).encode("utf-8")
    with atomic_open(p, "wb") as fh:
        fh.write(data)
    estimated = [c.conversation_id for c in dataset.conversations if c.timing == "estimated"]
    mp = meta_path(p)
    if dataset.notes or estimated:
        meta = {"format": META_FORMAT, "version": META_VERSION,
                "sha256": hashlib.sha256(data).hexdigest(), "name": dataset.name,
                "source": dataset.source, "notes": list(dataset.notes),
                "estimated_timing": estimated}
        atomic_write_text(mp, json.dumps(meta, indent=2, ensure_ascii=False) + "\n")
    elif mp.exists():
        mp.unlink()
