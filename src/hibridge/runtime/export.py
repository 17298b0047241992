"""Export a live session as training data: its transcript as a canonical table (one
conversation; ``hibridge validate`` accepts it and ``hibridge train`` learns from it) plus a
decisions file (one JSON object per decision the robot took: what the model decided, with
probabilities and uncertainty, and what the robot said), so what the robot meets in the
field comes back into training.

``session_export(source, conversation_id)`` builds both in memory (for an HTTP endpoint);
``export_session(source, path, conversation_id)`` writes ``path`` (``.csv`` or ``.jsonl``)
and ``<path stem>.decisions.jsonl`` beside it, atomically. ``source`` is a
``DialogueManager`` (decisions from its outcomes) or a bare ``Session`` (its last decision).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hibridge.data.schema import Conversation, Dataset
from hibridge.errors import DataError

#: The conversation id of an exported session (the shell knows its own --record files by it).
SESSION_ID = "live-session"


@dataclass(frozen=True)
class SessionExport:
    """A session as a canonical ``dataset`` (one conversation) and its ``decisions``."""

    dataset: Dataset
    decisions: list[dict[str, Any]]

    def table(self, fmt: str = "csv") -> str:
        """The canonical table as CSV or JSONL text (the bytes ``write_dataset`` writes)."""
        from hibridge.data.io import dataset_text

        return dataset_text(self.dataset, fmt)

    def decisions_jsonl(self) -> str:
        buf = io.StringIO()
        for d in self.decisions:
            buf.write(json.dumps(d, ensure_ascii=False) + "\n")
        return buf.getvalue()

    def to_dict(self, fmt: str = "csv") -> dict[str, Any]:
        """JSON-safe: ``{"conversation_id", "format", "table", "decisions"}``."""
        return {"conversation_id": self.dataset.conversations[0].conversation_id,
                "format": fmt, "table": self.table(fmt), "decisions": self.decisions}


def _parts(source: Any) -> tuple[Any, list[Any]]:
    """(session, outcomes) of a DialogueManager or a Session."""
    if hasattr(source, "session") and hasattr(source, "outcomes"):
        return source.session, list(source.outcomes)
    if hasattr(source, "transcript") and hasattr(source, "state"):
        return source, []
    raise DataError(f"cannot export {type(source).__name__}: expected a DialogueManager or a "
                    f"Session")


def session_export(source: Any, conversation_id: str = SESSION_ID) -> SessionExport:
    """The session's transcript as a one-conversation canonical dataset, and its decisions
    (module docstring). Turn numbers are the transcript's; times are the session clock's."""
    cid = str(conversation_id).strip()
    if not cid:
        raise DataError("the conversation id of an export cannot be empty")
    session, outcomes = _parts(source)
    with session._lock:
        turns = list(session.transcript)
        last = session.last_decision
    decisions: list[dict[str, Any]] = []
    if outcomes:
        for o in outcomes:
            if o.decision is None:
                continue
            d = o.decision.to_dict()
            d.pop("explanation", None)
            decisions.append({
                "conversation_id": cid, "after_turn": o.decision.after_turn,
                "human_turn": None if o.human is None else o.human.turn,
                "perception": None if o.perceived is None else o.perceived.source,
                "robot_turn": None if o.robot is None else o.robot.turn.turn,
                "robot_text": None if o.robot is None else o.robot.turn.text,
                "robot_act": None if o.robot is None else o.robot.turn.dialogue_act,
                "decision": d,
                "explanation": None if o.decision.explanation is None
                else o.decision.explanation.get("text")})
    elif last is not None:
        d = last.to_dict()
        d.pop("explanation", None)
        decisions.append({"conversation_id": cid, "after_turn": last.after_turn,
                          "human_turn": None, "perception": None, "robot_turn": None,
                          "robot_text": None, "robot_act": None, "decision": d,
                          "explanation": None if last.explanation is None
                          else last.explanation.get("text")})
    conv = Conversation(cid, turns, robot=session.robot, timing="recorded")
    return SessionExport(Dataset([conv], name=cid, source="hibridge live session"), decisions)


def decisions_path(path: str | Path) -> Path:
    """Where ``export_session`` writes the decisions of a table at ``path``."""
    p = Path(path)
    return p.with_name(p.stem + ".decisions.jsonl")


def export_session(source: Any, path: str | Path, conversation_id: str = SESSION_ID,
                   *, checked: bool = False) -> SessionExport:
    """Write the session as a canonical table at ``path`` (.csv or .jsonl) and its decisions
    at ``decisions_path(path)``, all-or-nothing: both files are written, or neither changes
    (a table without its decisions would be a different export). The paths are checked
    first; an OS error while writing is an ``OutputError`` naming the file. Returns what was
    written. Whether an existing file may be replaced is the caller's decision. ``checked``:
    the caller checked both paths already (the shell, once for ``--record``, whose file it
    rewrites after every turn), so they are not probed again."""
    from hibridge._atomic import atomic_write_texts
    from hibridge.data.io import _format_of, meta_path
    from hibridge.outputs import OutputError, check_distinct, check_output_file, os_error_message

    table, decisions = Path(path), decisions_path(path)
    exp = session_export(source, conversation_id)
    if not exp.dataset.conversations[0].turns:
        raise DataError("the session has no turns yet; nothing to export")
    fmt = _format_of(table)
    if not checked:
        check_output_file(table, "session table")
        check_output_file(decisions, "decisions file")
        check_distinct([("the table", table), ("its decisions", decisions)])
    text, lines = exp.table(fmt), exp.decisions_jsonl()  # both valid before either is written
    try:
        atomic_write_texts([(table, text), (decisions, lines)])
    except OSError as e:
        reason = os_error_message(OSError(e.errno, e.strerror)) if e.errno else str(e)
        raise OutputError(f"{table}: cannot write the export ({reason}); nothing was "
                          f"written") from None
    stale = meta_path(table)  # the notes of an older table there do not describe this one
    try:
        stale.unlink(missing_ok=True)
    except OSError as e:
        raise OutputError(f"{stale}: wrote {table} and {decisions} but cannot remove this "
                          f"stale sidecar of an older table ({e.strerror}); remove it") from None
    return exp
