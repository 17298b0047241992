"""Importer for the AMI Meeting Corpus manual annotations (NXT stand-off XML, ISO-8859-1).

Input: an annotation directory with ``words/<m>.<agent>.words.xml``,
``dialogueActs/<m>.<agent>.dialog-act.xml``, ``dialogueActs/<m>.adjacency-pairs.xml``,
``ontologies/da-types.xml``, ``ontologies/ap-types.xml`` and ``corpusResources/meetings.xml``.
Every meeting with dialogue-act files becomes one conversation (``conversation_id`` = meeting id,
e.g. ``ES2008a``). Choices, all deliberate:

**Participants.** The agent whose role in ``meetings.xml`` is ``robot_role`` (default ``PM``, the
project manager, who moderates like the paper's moderator robot) becomes the robot, as speaker and
as addressee; the three others keep their agent letter (``A``..``D``). A meeting without that role
is an error.

**Acts and times.** An act's words are its ``nite:child`` range in the words file; its start is
the first timed element's ``starttime`` and its end the last timed element's ``endtime`` in that
range (the few untimed words are skipped, and so is an element that ends before it starts: a
cough in IS1001a); an act with no timed element at all is dropped. Text = the range's ``<w>``
tokens (punctuation attached to the previous token).

**Act mapping** (``AMI_ACT_MAP``, overridable): el.inf -> Factual Question; el.ass, el.sug ->
Opinion Question; el.und -> Follow Up; off -> Offer; sug -> Statement; inf -> Statement; ass,
be.pos, be.neg -> Opinion; und, oth, bck -> Comment; stl, fra, unlab and acts without a type ->
dropped (``None``). The answer rule: an act whose type is in ``ANSWER_RULE_TYPES`` (``inf``) that
is the *target* of an adjacency pair whose *source* is an elicit act (``el.*``) is an answer,
typed by the pair (``AMI_ANSWER_MAP``: POS -> Positive Answer, NEG -> Negative Answer, any other
type -> Other Answer). When several such pairs target one act, the first in file order decides.

**Turns.** All acts of a meeting are ordered by (start, end). A turn = consecutive acts of one
speaker; *minor* acts of others in between (``MINOR_ACTS`` = bck, stl, fra, plus every act mapped
to nothing) are ignored, so a speaker's turn is not broken by someone's "mm-hmm" (also when the
speaker's own first act is minor: "Yeah." - "Mm." - a suggestion is one turn). A turn's act is
its last mapped act; a turn with only dropped acts is not a turn (a standalone backchannel, mapped
to Comment, is), and a meeting left without turns is not a conversation (it is named in the
summary of what was dropped). Its addressee is the last labelled addressee among its acts: the
speaker removed from the set, one agent -> that agent (the robot's agent -> the robot), two or three
agents (a subgroup or "all three others") -> ``ALL``, none -> unknown. Its time is its mapped acts':
start = the first one's start, end = their latest end (a dropped act drops its time too: a
laugh or a stall before or after the words is not the turn); turns may overlap (silence is
then 0). Its text is the words of all its acts, a dropped stall's ("Okay.") too: they were
said, and nothing the models read comes from the text. Turn numbers
are 1..n in time order.
"""

from __future__ import annotations

import json
import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from hibridge.data.importers import ImportSummary, round_time
from hibridge.data.schema import DEFAULT_ROBOT, Conversation, Dataset, Turn, check_conversation
from hibridge.errors import ConfigError, DataError, Problem
from hibridge.progress import ProgressCallback
from hibridge.taxonomy import ALL, FINE_ACTS, canonical_act

NITE = "{http://nite.sourceforge.net/}"

#: AMI act type -> HiBRIDGE fine act (None = dropped). See the module docstring.
AMI_ACT_MAP: dict[str, str | None] = {
    "el.inf": "Factual Question",
    "el.ass": "Opinion Question",
    "el.sug": "Opinion Question",
    "el.und": "Follow Up",
    "off": "Offer",
    "sug": "Statement",
    "inf": "Statement",
    "ass": "Opinion",
    "be.pos": "Opinion",
    "be.neg": "Opinion",
    "und": "Comment",
    "oth": "Comment",
    "bck": "Comment",
    "stl": None,
    "fra": None,
    "unlab": None,
}
#: Act types that become answers when they respond to an elicit act (adjacency pair target).
ANSWER_RULE_TYPES: frozenset[str] = frozenset({"inf"})
#: Adjacency-pair type -> answer act; ``"*"`` covers every other type.
AMI_ANSWER_MAP: dict[str, str] = {
    "POS": "Positive Answer",
    "NEG": "Negative Answer",
    "*": "Other Answer",
}
#: Acts that never break another speaker's turn.
MINOR_ACTS: frozenset[str] = frozenset({"bck", "stl", "fra"})

_HREF_ID = re.compile(r"id\(([^)]+)\)")


@dataclass(slots=True)
class _Act:
    id: str
    agent: str
    type: str | None
    fine: str | None
    addressee: frozenset[str] | None
    start: float
    end: float
    text: str
    order: int

    @property
    def minor(self) -> bool:
        return self.fine is None or self.type in MINOR_ACTS


@dataclass(slots=True)
class _Run:
    agent: str
    acts: list[_Act] = field(default_factory=list)

    @property
    def minor_only(self) -> bool:
        return all(a.minor for a in self.acts)


def _parse(path: Path) -> ET.Element:
    if path.is_dir():
        raise DataError(Problem(str(path), None, "is a directory, expected an XML file of "
                                                 "the AMI annotations"))
    if not path.is_file():
        raise DataError(Problem(str(path), None, "file not found"))
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as e:
        line = e.position[0] if e.position else None
        raise DataError(Problem(str(path), line, f"malformed XML: {e}")) from None
    except LookupError as e:  # <?xml ... encoding="..."?> names a codec Python does not know
        raise DataError(Problem(
            str(path), 1, f"the XML declaration names an unknown encoding ({e}); AMI files "
            "are ISO-8859-1: fix or remove the encoding attribute")) from None


def _href(href: str) -> tuple[str, list[str]]:
    """``file.xml#id(a)..id(b)`` -> (``file.xml``, [a, b])."""
    file, _, frag = href.partition("#")
    return file, _HREF_ID.findall(frag)


def _ontology(path: Path) -> dict[str, str]:
    return {el.get(f"{NITE}id", ""): el.get("name", "") for el in _parse(path).iter()
            if el.get(f"{NITE}id")}


def _roles(path: Path) -> dict[str, dict[str, str]]:
    """meeting id -> {agent letter: role}."""
    out: dict[str, dict[str, str]] = {}
    for m in _parse(path).iter("meeting"):
        obs = m.get("observation")
        if obs:
            out[obs] = {s.get("nxt_agent", ""): s.get("role", "") for s in m.iter("speaker")}
    return out


@dataclass(slots=True)
class _Words:
    index: dict[str, int]
    start: list[float | None]
    end: list[float | None]
    token: list[str | None]
    punc: list[bool]


def _time(value: str | None, what: str, wid: str, path: Path,
          problems: list[Problem]) -> float | None:
    if value in (None, ""):
        return None
    try:
        t = float(value)
    except ValueError:
        t = math.nan
    if not math.isfinite(t) or t < 0:
        problems.append(Problem(str(path), None, f"word {wid}: {what}={value!r} is not a "
                                "time in seconds"))
        return None
    return t


def _words(path: Path, problems: list[Problem]) -> _Words:
    w = _Words({}, [], [], [], [])
    for i, el in enumerate(_parse(path)):
        wid = el.get(f"{NITE}id", "")
        if wid and wid in w.index:  # an act's span would point to one of the two
            problems.append(Problem(str(path), None, f"word id {wid} is given twice "
                                    f"(elements {w.index[wid] + 1} and {i + 1}); ids must be "
                                    "unique"))
        w.index[wid] = i
        w.start.append(_time(el.get("starttime"), "starttime", wid, path, problems))
        w.end.append(_time(el.get("endtime"), "endtime", wid, path, problems))
        is_word = el.tag == "w"
        w.token.append((el.text or "").strip() if is_word else None)
        w.punc.append(is_word and el.get("punc") == "true")
    return w


def _text(w: _Words, a: int, b: int) -> str:
    parts: list[str] = []
    for i in range(a, b + 1):
        tok = w.token[i]
        if not tok:
            continue
        if parts and (w.punc[i] or not any(ch.isalnum() for ch in tok)):
            parts[-1] += tok
        else:
            parts.append(tok)
    return " ".join(parts)


def load_act_map(path: str | os.PathLike[str]) -> tuple[dict[str, str | None], dict[str, str]]:
    """Read a JSON act-map override: ``{"inf": "Statement", "stl": null, ...}`` (AMI act ->
    fine act or null to drop), optionally with ``"answers": {"POS": ..., "NEG": ..., "*": ...}``.
    Keys given override ``AMI_ACT_MAP`` / ``AMI_ANSWER_MAP``; labels are checked."""
    p = Path(path)
    try:
        raw = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: act-map file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory; --act-map takes a JSON file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: not a valid JSON file ({e})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{p}: expected a JSON object mapping AMI act names to labels")
    answers_raw = raw.pop("answers", {})
    if not isinstance(answers_raw, dict):
        raise ConfigError(f"{p}: 'answers' must be an object like {{\"POS\": \"Positive Answer\"}}")
    act_map = dict(AMI_ACT_MAP)
    for k, v in raw.items():
        if k not in AMI_ACT_MAP:
            raise ConfigError(f"{p}: unknown AMI act {k!r}; known: {', '.join(AMI_ACT_MAP)}")
        act_map[k] = _label(p, k, v, allow_none=True)
    answer_map = dict(AMI_ANSWER_MAP)
    for k, v in answers_raw.items():
        answer_map[str(k)] = _label(p, k, v, allow_none=False)  # type: ignore[assignment]
    return act_map, answer_map


def _label(p: Path, key: str, value: object, *, allow_none: bool) -> str | None:
    if value is None and allow_none:
        return None
    act = canonical_act(str(value)) if isinstance(value, str) else None
    if act is None:
        raise ConfigError(
            f"{p}: {key!r} maps to {value!r}, not a dialogue act; allowed: {', '.join(FINE_ACTS)}"
            + (" or null (drop)" if allow_none else ""))
    return act


def _addressee(raw: str | None, speaker: str) -> frozenset[str] | None:
    if raw is None:
        return None
    agents = frozenset(a.strip() for a in raw.split(",") if a.strip()) - {speaker}
    return agents or None


def _turns(acts: list[_Act], agent_name: Mapping[str, str],
           summary: ImportSummary | None = None) -> list[Turn]:
    runs: list[_Run] = []
    for act in sorted(acts, key=lambda a: (a.start, a.end, a.order)):
        if runs and runs[-1].agent == act.agent:
            runs[-1].acts.append(act)
            continue
        j = len(runs) - 1  # back over others' minor runs (not the speaker's own: "Yeah."
        while j >= 0 and runs[j].minor_only and runs[j].agent != act.agent:  # opens a turn)
            j -= 1
        if j >= 0 and runs[j].agent == act.agent:
            if summary is not None:
                summary.add("minor acts of others inside a speaker's turn (ignored)",
                            sum(1 for r in runs[j + 1:] for x in r.acts if x.fine is not None))
            del runs[j + 1:]  # minor acts of others inside this speaker's turn: ignored
            runs[j].acts.append(act)
            continue
        runs.append(_Run(act.agent, [act]))
    turns: list[Turn] = []
    for run in runs:
        mapped = [a for a in run.acts if a.fine is not None]
        if not mapped:
            continue
        labelled = [a.addressee for a in run.acts if a.addressee]
        addr: str | None = None
        if labelled:
            last = labelled[-1]
            addr = ALL if len(last) > 1 else agent_name[next(iter(last))]
        text = " ".join(a.text for a in run.acts if a.text)
        # its time is its mapped acts' ("dropped" acts drop their time too: a laugh or a
        # stall labelled fra/stl before or after the words made turns 33 s too long)
        turns.append(Turn(len(turns) + 1, agent_name[run.agent], addr, mapped[-1].fine or "",
                          mapped[0].start, max(a.end for a in mapped), text))
    return turns


def _meeting(root: Path, meeting: str, roles: Mapping[str, str], robot_role: str, robot: str,
             da_types: Mapping[str, str], ap_types: Mapping[str, str],
             act_map: Mapping[str, str | None], answer_map: Mapping[str, str],
             problems: list[Problem], summary: ImportSummary) -> Conversation | None:
    robots = [a for a, r in roles.items() if r == robot_role]
    if len(robots) != 1:
        problems.append(Problem(
            str(root / "corpusResources" / "meetings.xml"), None,
            f"meeting {meeting} has {len(robots)} speakers with role {robot_role!r} "
            f"(roles: {', '.join(f'{a}={r}' for a, r in sorted(roles.items())) or 'none'}); "
            f"choose another --robot-role"))
        return None
    agent_name = {a: (robot if a == robots[0] else a) for a in roles}
    da_dir = root / "dialogueActs"
    acts: dict[str, _Act] = {}
    seen: dict[str, Path] = {}  # every act id of the meeting, kept or not, and its file
    order = 0
    for da_file in sorted(da_dir.glob(f"{meeting}.*.dialog-act.xml")):
        agent = da_file.name.split(".")[1]
        if agent not in agent_name:
            problems.append(Problem(str(da_file), None,
                                    f"agent {agent!r} of {meeting} is not in meetings.xml"))
            continue
        words = _words(root / "words" / f"{meeting}.{agent}.words.xml", problems)
        for dact in _parse(da_file).iter("dact"):
            order += 1
            did = dact.get(f"{NITE}id", "")
            if did and did in seen:  # the second would silently replace the first
                problems.append(Problem(str(da_file), None, f"dialogue act id {did} is given "
                                        f"twice (first in {seen[did].name}); ids must be "
                                        "unique"))
                continue
            seen[did] = da_file
            dtype: str | None = None
            type_id: str | None = None
            span: list[str] = []
            for ch in dact:
                if ch.tag == f"{NITE}pointer" and ch.get("role") == "da-aspect":
                    ids = _href(ch.get("href", ""))[1]
                    type_id = ids[0] if ids else ""
                    dtype = da_types.get(ids[0]) if ids else None
                elif ch.tag == f"{NITE}child":
                    span = _href(ch.get("href", ""))[1]
            if not span or any(s not in words.index for s in span):
                problems.append(Problem(str(da_file), None,
                                        f"dialogue act {did} points to unknown words {span}"))
                continue
            a, b = words.index[span[0]], words.index[span[-1]]
            # an element that ends before it starts (IS1001a's cough after "you" ends 1.1 s
            # before its own start) gives the act neither its start nor its end
            timed = [(s, e) for s, e in zip(words.start[a:b + 1], words.end[a:b + 1],
                                            strict=True)
                     if not (s is not None and e is not None and e < s)]
            starts = [s for s, _ in timed if s is not None]
            ends = [e for _, e in timed if e is not None]
            if not starts or not ends:
                summary.add("untimed acts (cannot be placed in time)")
                continue
            if ends[-1] < starts[0]:  # (its words out of order)
                problems.append(Problem(str(da_file), None, (
                    f"dialogue act {did} ends at {ends[-1]:g} s, before it starts at "
                    f"{starts[0]:g} s: check the times of its words {span[0]}..{span[-1]} "
                    f"in {root / 'words' / f'{meeting}.{agent}.words.xml'}")))
                continue
            addressee = _addressee(dact.get("addressee"), agent)
            unknown = sorted((addressee or frozenset()) - set(agent_name))
            if unknown:
                problems.append(Problem(
                    str(da_file), None,
                    f"dialogue act {did}: addressee {', '.join(unknown)} is not a participant "
                    f"of meeting {meeting} in {root / 'corpusResources' / 'meetings.xml'}"))
                continue
            if type_id is None:
                summary.add("acts without a type (dropped)")
            elif dtype is None:
                summary.add(f"acts with unknown type id {type_id!r} (not in da-types.xml; "
                            "dropped)")
            elif dtype not in act_map:
                summary.add(f"acts of type {dtype!r} not in the act map (dropped)")
            elif act_map[dtype] is None:
                summary.add(f"acts of type {dtype} (mapped to nothing; dropped)")
            fine = act_map.get(dtype) if dtype is not None else None
            acts[did] = _Act(did, agent, dtype, fine, addressee, round_time(starts[0]),
                             round_time(ends[-1]), _text(words, a, b), order)
    if not acts:
        problems.append(Problem(str(da_dir), None, f"meeting {meeting} has no timed dialogue acts"))
        return None
    ap_file = da_dir / f"{meeting}.adjacency-pairs.xml"
    if ap_file.is_file():
        answered: set[str] = set()
        for ap in _parse(ap_file).iter("adjacency-pair"):
            ptr = {ch.get("role"): _href(ch.get("href", ""))[1] for ch in ap
                   if ch.tag == f"{NITE}pointer"}
            src = acts.get((ptr.get("source") or [""])[0])
            tgt = acts.get((ptr.get("target") or [""])[0])
            if (src is None or tgt is None or tgt.id in answered
                    or tgt.type not in ANSWER_RULE_TYPES or not (src.type or "").startswith("el.")):
                continue
            ap_type = ap_types.get((ptr.get("type") or [""])[0], "")
            tgt.fine = answer_map.get(ap_type, answer_map.get("*", "Other Answer"))
            answered.add(tgt.id)
    turns = _turns(list(acts.values()), agent_name, summary)
    if not turns:
        return None  # every act dropped: not a conversation (the caller names it)
    conv = Conversation(meeting, turns, robot=robot, timing="recorded")
    problems.extend(check_conversation(conv, f"{meeting} (constructed turns)"))
    return conv


def import_ami(annotation_dir: str | os.PathLike[str], *, robot_role: str = "PM",
               robot: str = DEFAULT_ROBOT, act_map: Mapping[str, str | None] | None = None,
               answer_map: Mapping[str, str] | None = None,
               progress: ProgressCallback | None = None,
               summary: ImportSummary | None = None) -> Dataset:
    """Import every meeting of an AMI NXT annotation directory (see the module docstring).

    ``act_map``/``answer_map`` replace ``AMI_ACT_MAP``/``AMI_ANSWER_MAP`` (see ``load_act_map``).
    Raises ``DataError`` listing every problem. ``summary`` (if given) receives the count of
    every act left out (untimed, without a type, of an unknown type id, mapped to nothing).
    """
    summary = ImportSummary() if summary is None else summary
    root = Path(annotation_dir)
    if not (root / "dialogueActs").is_dir():
        raise DataError(Problem(
            str(root), None,
            "not an AMI annotation directory: expected dialogueActs/, words/, ontologies/ and "
            "corpusResources/ inside it"))
    act_map = dict(AMI_ACT_MAP if act_map is None else act_map)
    answer_map = dict(AMI_ANSWER_MAP if answer_map is None else answer_map)
    for k, v in [*act_map.items(), *answer_map.items()]:
        if v is not None and v not in FINE_ACTS:
            raise ConfigError(f"act map: {k!r} -> {v!r} is not one of {', '.join(FINE_ACTS)}")
    da_types = _ontology(root / "ontologies" / "da-types.xml")
    ap_path = root / "ontologies" / "ap-types.xml"
    ap_types = _ontology(ap_path) if ap_path.is_file() else {}
    roles = _roles(root / "corpusResources" / "meetings.xml")
    meetings = sorted({f.name.split(".")[0] for f in (root / "dialogueActs").glob(
        "*.dialog-act.xml")})
    if not meetings:
        raise DataError(Problem(str(root / "dialogueActs"), None, "no *.dialog-act.xml files"))
    problems: list[Problem] = []
    conversations: list[Conversation] = []
    no_turns: list[str] = []
    for n, meeting in enumerate(meetings):
        if meeting not in roles:
            problems.append(Problem(str(root / "corpusResources" / "meetings.xml"), None,
                                    f"meeting {meeting} is not listed"))
            continue
        n_problems = len(problems)
        conv = _meeting(root, meeting, roles[meeting], robot_role, robot, da_types, ap_types,
                        act_map, answer_map, problems, summary)
        if conv is not None:
            conversations.append(conv)
        elif len(problems) == n_problems:
            no_turns.append(meeting)
        if progress is not None:
            progress("import ami", n + 1, len(meetings))
    if no_turns:
        summary.add(f"meetings whose acts were all dropped (no turns; left out: "
                    f"{', '.join(no_turns)})", len(no_turns))
    if problems:
        raise DataError(problems)
    if not conversations:
        raise DataError(Problem(str(root / "dialogueActs"), None,
                                f"no meeting has a turn after the act mapping (all acts of "
                                f"{', '.join(no_turns)} were dropped)"))
    note = (f"AMI meetings: the {robot_role} plays the robot ({robot!r}); other speakers keep "
            f"their agent letter; times from the word alignments; turns = consecutive acts of "
            f"one speaker (minor acts of others ignored), act = last mapped act, addressee = "
            f"last labelled addressee (2-3 agents = ALL).")
    return Dataset(conversations, name="ami", source=str(root), notes=[note])
