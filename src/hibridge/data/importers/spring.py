"""Importer for the SPRING hospital corpus (2 people + the ARI robot; see its README).

Raw format, one line per turn: ``NN Speaker->Addressee: utterance @goal$``.

- One conversation per dialogue file; ``conversation_id`` = the file's stem (``dialogue_02``).
- Speaker/addressee ``ARI`` becomes the robot (``robot`` by default); ``Pat`` and ``Com`` keep
  their names; ``Pat+Com`` (any ``X+Y`` group) becomes ``ALL``.
- Only the first ``": "`` after the addressee ends the header (utterances may contain ``:``).
  The trailing ``@...$`` goal tag (the corpus authors' goal annotation) is not a dialogue act and
  is stripped from the text.
- Dialogue acts come from a separate CSV (``dialogue,turn,speaker,addressee,dialogue_act``),
  joined on (dialogue number, turn number). Its speaker/addressee are cross-checked against the
  dialogue line: a turn without a row, a row that contradicts its line, a duplicate row, an
  unknown label, or a row for a turn missing from a dialogue that was imported are errors naming
  file and line. Rows for dialogues that are not in the directory are ignored (a directory may
  hold a subset of the corpus). An empty dialogue file is not a conversation: it is left out
  and named in the summary of what was dropped, unless the act CSV has rows for it (a
  truncated copy): then it is one error naming the dialogue file, not one per act row.
- **The corpus is untimed.** Each turn's duration is estimated as
  ``max(min_duration, words / words_per_second)`` seconds (words = whitespace-separated tokens of
  the utterance without its goal tag; defaults 0.3 s and 2.5 words/s) and the silence before each
  turn as 0 s: turns are laid back to back. Conversations are marked ``timing="estimated"`` and
  the dataset's notes say how; ``write_dataset`` keeps that note in the ``.meta.json`` sidecar.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import replace
from pathlib import Path

from hibridge.data.importers import ImportSummary, round_time
from hibridge.data.io import StrictCsvReader, decode_utf8
from hibridge.data.schema import (
    DEFAULT_ROBOT,
    MIN_DURATION,
    WORDS_PER_SECOND,
    Conversation,
    Dataset,
    Turn,
    check_conversation,
    estimate_timings,
)
from hibridge.errors import DataError, Problem
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import ALL, FINE_ACTS, canonical_act

#: The robot's name in the corpus.
SPRING_ROBOT = "ARI"

_LINE = re.compile(r"^\s*(\d+)\s+([^\s>:-]+)\s*->\s*([^\s:]+?)\s*:\s(.*)$")
_GOAL = re.compile(r"\s*@[^@]*\$\s*$")
_ACT_COLUMNS = ("dialogue", "turn", "speaker", "addressee", "dialogue_act")


def _dialogue_number(stem: str) -> str | None:
    m = re.search(r"(\d+)$", stem, re.ASCII)
    return None if m is None else str(int(m.group(1)))


def _name(raw: str, robot: str) -> str:
    if "+" in raw:
        return ALL
    return robot if raw == SPRING_ROBOT else raw


def _read_utf8(path: Path) -> str:
    """The text of ``path`` (a BOM dropped); bytes that are not UTF-8 are ``file:line``
    errors (:func:`hibridge.data.io.decode_utf8`), raised before anything is checked against
    a half-decoded file."""
    problems: list[Problem] = []
    text = decode_utf8(path.read_bytes(), str(path), problems)
    if problems:
        raise DataError(problems)
    return text


def _read_acts(acts_csv: Path, problems: list[Problem]
               ) -> dict[tuple[str, int], tuple[int, str, str, str]]:
    """(dialogue number, turn) -> (csv line, speaker, addressee, canonical act). A table that
    cannot be read to its end raises its problems before any dialogue is matched to it."""
    file = str(acts_csv)
    if acts_csv.is_dir():
        raise DataError(Problem(file, None, "is a directory; --acts takes the dialogue-act "
                                            "CSV file (dialogue_acts.csv)"))
    if not acts_csv.is_file():
        raise DataError(Problem(file, None, "dialogue-act CSV not found"))
    records = StrictCsvReader(_read_utf8(acts_csv), file, problems, _ACT_COLUMNS)
    if records.header is None:
        raise DataError(problems)
    header = [h.strip().lower() for h in records.header]
    missing = [c for c in _ACT_COLUMNS if c not in header]
    if missing:
        raise DataError(Problem(
            file, 1, f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(expected {','.join(_ACT_COLUMNS)})"))
    idx = {c: header.index(c) for c in _ACT_COLUMNS}
    out: dict[tuple[str, int], tuple[int, str, str, str]] = {}
    for line, row in records:
        if not any(f.strip() for f in row):  # a row of empty fields (",,,,") is blank too
            continue
        if len(row) != len(header):
            problems.append(Problem(file, line, f"expected {len(header)} fields, got {len(row)}"))
            continue
        f = {c: row[i].strip() for c, i in idx.items()}
        dnum = _dialogue_number(f["dialogue"])
        # isascii: str.isdigit() accepts '¹' or '²', which int() refuses
        if dnum is None or not (f["turn"].isascii() and f["turn"].isdigit()):
            problems.append(Problem(
                file, line, f"bad dialogue/turn number {f['dialogue']!r}/{f['turn']!r}"))
            continue
        act = canonical_act(f["dialogue_act"])
        if act is None:
            problems.append(Problem(
                file, line,
                f"unknown dialogue act {f['dialogue_act']!r}; allowed: {', '.join(FINE_ACTS)}"))
            continue
        key = (dnum, int(f["turn"]))
        if key in out:
            problems.append(Problem(
                file, line, f"duplicate row for dialogue {f['dialogue']} turn {f['turn']} "
                f"(first at line {out[key][0]})"))
            continue
        out[key] = (line, f["speaker"], f["addressee"], act)
    if not records.complete:
        # the rest of the table was never read (an unclosed quote, an over-long field): every
        # dialogue line past that point would be blamed for a missing act row
        raise DataError(problems)
    return out


def import_spring(dialogue_dir: str | os.PathLike[str], acts_csv: str | os.PathLike[str],
                  *, robot: str = DEFAULT_ROBOT, words_per_second: float = WORDS_PER_SECOND,
                  min_duration: float = MIN_DURATION,
                  progress: ProgressCallback | None = None,
                  summary: ImportSummary | None = None) -> Dataset:
    """Import every ``*.txt`` dialogue of ``dialogue_dir`` with acts from ``acts_csv``.

    Raises ``DataError`` listing every problem (file:line) across all files. ``summary`` (if
    given) receives the counts of what was left out: goal tags stripped from the text and
    act rows of dialogues not in the directory. Times are rounded to microseconds.
    """
    summary = ImportSummary() if summary is None else summary
    if not (math.isfinite(words_per_second) and words_per_second > 0
            and math.isfinite(min_duration) and min_duration >= 0):
        raise DataError(f"words_per_second must be a finite number > 0 and min_duration a "
                        f"finite number >= 0 (got {words_per_second!r} and {min_duration!r})")
    ddir = Path(dialogue_dir)
    if ddir.is_file():  # one dialogue given for the corpus
        raise DataError(Problem(str(ddir), None, "is a file; give the directory of the "
                                                 "dialogue_NN.txt files (its parent, "
                                                 f"{ddir.parent}, if this is one of them)"))
    if not ddir.is_dir():
        raise DataError(Problem(str(ddir), None, "dialogue directory not found"))
    files = sorted(ddir.glob("*.txt"))
    if not files:
        raise DataError(Problem(str(ddir), None, "no dialogue files (*.txt) in the directory"))
    problems: list[Problem] = []
    acts = _read_acts(Path(acts_csv), problems)
    used: set[tuple[str, int]] = set()
    imported: set[str] = set()
    unreadable: set[str] = set()
    empty: list[str] = []
    empty_files: dict[str, str] = {}  # dialogue number -> its empty file
    conversations: list[Conversation] = []
    file_of: dict[str, Path] = {}  # dialogue number -> the file that has it
    for n, path in enumerate(files):
        file = str(path)
        dnum = _dialogue_number(path.stem)
        if dnum is None:
            problems.append(Problem(
                file, None, "file name must end in the dialogue number (dialogue_NN.txt)"))
            continue
        if path.is_dir():
            problems.append(Problem(file, None, "is a directory, not a dialogue file"))
            continue
        if dnum in file_of:  # both would be built from the same act rows: one conversation
            problems.append(Problem(  # twice, in two folds
                file, None, f"dialogue {dnum} again ({file_of[dnum].name} has that number "
                "too); keep one of the two files"))
            continue
        file_of[dnum] = path
        imported.add(dnum)
        try:
            lines = _read_utf8(path).splitlines()
        except DataError as e:
            # one error for the file: its act rows are not checked against lines never read
            problems.extend(e.problems)
            unreadable.add(dnum)
            continue
        turns: list[Turn] = []
        src_lines: list[int] = []
        for lineno, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            m = _LINE.match(raw)
            if m is None:
                problems.append(Problem(
                    file, lineno, "expected 'NN Speaker->Addressee: utterance @goal$'"))
                continue
            num, spk, adr, utt = m.groups()
            tno = int(num)
            text = _GOAL.sub("", utt).strip()
            if text != utt.strip():
                summary.add("goal tags @...$ stripped from the text")
            key = (dnum, tno)
            row = acts.get(key)
            if row is None:
                problems.append(Problem(
                    file, lineno,
                    f"no dialogue act for turn {num} in {acts_csv} (dialogue {dnum})"))
                continue
            used.add(key)
            csv_line, r_spk, r_adr, act = row
            if (r_spk, r_adr) != (spk, adr):
                problems.append(Problem(
                    file, lineno,
                    f"turn {num} is {spk}->{adr} but {acts_csv}:{csv_line} says {r_spk}->{r_adr}"))
                continue
            turns.append(Turn(tno, _name(spk, robot), _name(adr, robot), act, 0.0, 0.0, text))
            src_lines.append(lineno)
        if not turns and not any(raw.strip() for raw in lines):
            empty.append(path.name)  # an empty file is not a conversation
            empty_files[dnum] = file
        elif turns:
            turns = [replace(t, start=round_time(t.start), end=round_time(t.end))
                     for t in estimate_timings(turns, words_per_second, min_duration)]
            conv = Conversation(path.stem, turns, robot=robot, timing="estimated")
            problems.extend(check_conversation(conv, file, src_lines))
            conversations.append(conv)
        if progress is not None:
            progress("import spring", n + 1, len(files))
    if empty:
        summary.add(f"empty dialogue files (no turns; dropped: {', '.join(empty)})", len(empty))
    for dnum, file in empty_files.items():
        rows = sorted(line for key, (line, *_rest) in acts.items() if key[0] == dnum)
        if rows:
            # the acts are not wrong: the dialogue they annotate has lost its text
            problems.append(Problem(
                file, None,
                f"the dialogue file is empty, but {acts_csv} has {len(rows)} act "
                f"row{'s' if len(rows) > 1 else ''} for dialogue {dnum} (from line {rows[0]}); "
                f"restore the dialogue's text, or delete the file to import the others"))
    for key, (csv_line, *_rest) in acts.items():
        if key[0] in unreadable or key[0] in empty_files:
            continue
        if key[0] not in imported:
            summary.add("dialogue-act rows of dialogues not in the directory (ignored)")
        elif key not in used:
            problems.append(Problem(
                str(acts_csv), csv_line,
                f"row for dialogue {key[0]} turn {key[1]} matches no line of that dialogue"))
    if problems:
        raise DataError(problems)
    if not conversations:
        raise DataError(Problem(str(ddir), None, "no dialogue file has any turn"))
    note = (f"SPRING hospital corpus: untimed. Durations estimated as max({min_duration}, "
            f"words / {words_per_second}) s (words = whitespace-separated tokens of the "
            f"utterance), silence before each turn 0 s. Robot ARI -> {robot!r}, "
            f"Pat+Com -> ALL, goal tags @...$ stripped.")
    return Dataset(conversations, name="spring-hospital", source=str(ddir), notes=[note])
