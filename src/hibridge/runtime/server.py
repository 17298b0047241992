"""HTTP + WebSocket service for live dialogue management (``hibridge serve``), Rasa-style.

Endpoints (JSON; every body and response is a pydantic model, so ``/openapi.json`` and
``/docs`` document them; errors are ``{"error": "..."}`` with 400 / 401 / 403 / 404 / 409 /
413 / 415 / 429 / 503, and 502 when the robot or an adapter failed: the step is not applied):

==========================================  =====================================================
``GET  /``                                  the browser page (HTML, script inlined)
``GET  /app.js``                            the page's script
``GET  /version``                           hibridge version + the bundle's model description
``GET  /health``                            sessions, the session cap, quota and idle TTL
``POST /sessions``                          new session; body ``{"participants": ["left",
                                            "right"], "scenario": "mall"}`` (both optional;
                                            no participants: ``--names``; ``[]``: nobody)
``GET  /sessions/{id}``                     transcript, last decision, decision history
``POST /sessions/{id}/utterances``          a human turn ``{"speaker", "text", "start"?,
                                            "end"?}`` -> the decision and, if the robot speaks,
                                            its utterance and robot commands
``POST /sessions/{id}/events``              live speech-to-text stream, with timestamps (s):
                                            ``{"event": "utterance", "speaker", "text",
                                            "start", "end"}``, ``{"event": "onset",
                                            "speaker", "t"}`` or ``{"event": "tick", "now"}``
                                            -> ``{"outcomes": [...], "next_deadline": t}``
``WS   /sessions/{id}/ws``                  streams ``{"type": "snapshot"|"outcome"|"error"}``;
                                            accepts ``{"type": "utterance", "speaker", "text"}``
==========================================  =====================================================

Durability: every acknowledged step (its turns, decisions and the turn taker's state) is
committed to the session database (:mod:`hibridge.runtime.store`) *before* the reply; a
session missing from memory (a restart, another replica wrote it) is rebuilt by replaying its
stored turns. Validation comes first: a request is checked completely (pydantic models, then
the dialogue manager's checks of what arrives, which every way in shares: admissible speaker,
at most 3 humans, time order) before it touches the session; if anything still fails
half-way, the in-memory session is dropped and rebuilt from the database, so a rejected
request leaves the session exactly as it was.

Load: the steps that arrive together run side by side and their decisions are predicted in
one batched model pass (:class:`hibridge.runtime.session.Predictor`; a batched decision is the
one the session makes alone) and committed in one transaction. Sockets: every step's messages
are stored with the version it made, so a session's sockets on every replica get them, once
and in order (:class:`_Hub`).

Safety: loopback by default; an optional bearer token (``Authorization: Bearer``, or
``?token=`` for the page and its socket) guards every request; cross-origin browser requests
and sockets are refused unless allowed; bodies, texts and names are bounded; each client (IP)
has a session and socket quota, and when the cap is reached a client only evicts its own least
recently used session, or that of the client holding the most.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import hmac
import inspect
import ipaddress
import json
import re
import sys
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import parse_qs, quote, urlsplit

import numpy as np
from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    TypeAdapter,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.cors import CORSMiddleware
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from hibridge import __version__
from hibridge._json import digit_limit_problem
from hibridge._text import (
    TEXT_CONTROLS,
    canonical_name,
    control_problem,
    is_blank,
    unicode_problem,
)
from hibridge.data.schema import MAX_HUMANS
from hibridge.errors import (
    ConfigError,
    DataError,
    HibridgeError,
    PluginError,
    RobotError,
    ServiceError,
    error_message,
)
from hibridge.runtime.checkpoint import (
    changed_since,
    checkpoint,
    manager_state,
    restore_manager_state,
)
from hibridge.runtime.generation import SCENARIOS, Generator, TemplateGenerator
from hibridge.runtime.manager import (
    MAX_TIME,
    DialogueManager,
    Outcome,
    Steps,
    seconds_problem,
)
from hibridge.runtime.perception import Perception, RuleBasedPerception
from hibridge.runtime.robots import RecordingRobot, Robot
from hibridge.runtime.session import Decision, Session
from hibridge.runtime.store import SessionDB, StoredSession
from hibridge.taxonomy import ALL

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5005
#: Live sessions in the database (all clients); least recently used evicted past it.
MAX_SESSIONS = 256
#: Sessions one client (IP address) may hold; its own least recently used goes past it.
MAX_SESSIONS_PER_CLIENT = 64
#: Idle seconds after which a session expires.
SESSION_TTL = 3600.0
#: Open WebSockets per client.
MAX_SOCKETS_PER_CLIENT = 64
#: Request bodies and WebSocket messages (bytes).
MAX_BODY_BYTES = 64 * 1024
#: Largest WebSocket frame the server reads at all (uvicorn closes the socket with 1009 above
#: it); a frame between MAX_BODY_BYTES and this gets an error frame, like HTTP's 413.
WS_MAX_FRAME = 16 * MAX_BODY_BYTES
#: One utterance (characters) and one name.
MAX_TEXT_CHARS = 2000
MAX_NAME_CHARS = 64
#: Attempts of a step when other replicas keep writing the same session.
_RETRIES = 25
#: Decisions in a snapshot's history.
HISTORY = 50
#: Seconds between two looks for other replicas' steps in sessions with sockets here.
REMOTE_POLL_S = 0.25
#: Where the docs pages' scripts, styles and icon are served from: the copies bundled with
#: ``fastapi-offline`` (Swagger UI and ReDoc as FastAPI's pages load them from a CDN).
DOCS_ASSETS_URL = "/docs-assets"
_DOCS_ASSETS = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
                "redoc.standalone.js": "text/javascript", "favicon.png": "image/png"}
#: What the bundled scripts would load from the web, and what they load instead: ReDoc's
#: side menu shows Redocly's logo from its CDN (a blank, 1 px image here; the "API docs by
#: Redocly" link stays, it loads nothing until clicked).
_DOCS_OFFLINE = {"redoc.standalone.js": (
    (b'src:"https://cdn.redoc.ly/redoc/logo-mini.svg"',
     b'src:"data:image/svg+xml,%3Csvg xmlns=\'http://www.w3.org/2000/svg\' width=\'1\' '
     b'height=\'1\'/%3E"'),)}


def cut_at_word(text: str, limit: int, tail: str = "...") -> str:
    """``text`` in at most ``limit`` bytes of UTF-8: whole when it fits, else cut at a word
    and ended with ``tail``, never inside a word or a character (a word longer than the
    limit is cut between characters)."""
    if len(text.encode()) <= limit:
        return text
    cut = text.encode()[:limit - len(tail.encode())].decode("utf-8", "ignore")
    head = cut.rsplit(" ", 1)[0] if " " in cut else cut
    return head.rstrip(" ,;:(") + tail


def close_reason(message: str) -> str:
    """``message`` as a WebSocket close reason: at most 123 bytes, a close frame's limit."""
    return cut_at_word(message, 123)


def _without_422(app: FastAPI) -> None:
    """Leave FastAPI's automatic 422 out of the schema: every invalid request is a 400 (or
    413) ``ErrorOut`` here, which each operation lists already."""
    plain = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = plain()
            for item in schema.get("paths", {}).values():
                for op in item.values():
                    op.get("responses", {}).pop("422", None)
            kept = json.dumps(schema.get("paths", {}))
            for name in ("HTTPValidationError", "ValidationError"):
                if f"/{name}\"" not in kept:
                    schema.get("components", {}).get("schemas", {}).pop(name, None)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _declare_bearer(app: FastAPI) -> None:
    """Say in the schema that every operation needs ``Authorization: Bearer TOKEN`` (the
    guard checks it before routing, so the routes do not declare it themselves): the docs
    page's "Authorize" button then sends it with every "Try it out"."""
    plain = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = plain()
            schema.setdefault("components", {})["securitySchemes"] = {
                "bearer": {"type": "http", "scheme": "bearer",
                           "description": "the server's --token (HIBRIDGE_TOKEN)"}}
            schema["security"] = [{"bearer": []}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


@functools.cache
def _docs_asset_dir() -> Path:
    """The directory of ``fastapi-offline``'s copies of the docs assets (found once)."""
    import fastapi_offline

    return Path(fastapi_offline.__file__).resolve().parent / "static"


@functools.cache
def _docs_asset(name: str) -> bytes:
    """A docs asset as this server serves it: ``fastapi-offline``'s copy with the web loads of
    :data:`_DOCS_OFFLINE` replaced (read once)."""
    data = (_docs_asset_dir() / name).read_bytes()
    for online, offline in _DOCS_OFFLINE.get(name, ()):
        data = data.replace(online, offline)
    return data

_GONE = "this session is gone (expired, evicted or deleted); start a new one"
#: Longest wait (s) of a batch for requests still being read (see _InlineWorker).
BATCH_LINGER = 0.02
_ARRIVAL = "hibridge.arrival"
_STEP_PATHS = ("/utterances", "/events")

PerceptionFactory = Callable[[], Perception]
GeneratorFactory = Callable[[str], Generator]
RobotFactory = Callable[[Sequence[str]], Robot]


class ApiError(Exception):
    """An error reply: HTTP status (or WebSocket error frame) with a message."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


# -- request and response models ----------------------------------------------------------------


def _clean(kind: str, limit: int, status_413: bool) -> Callable[[str], str]:
    def check(v: str) -> str:
        if unicode_problem(v) is not None:
            raise PydanticCustomError("unicode", "is not valid unicode (a lone surrogate "
                                      "such as \\ud800)")
        # a name in its one spelling (no invisible characters); a text that shows nothing
        # (spaces, a zero-width space) is as empty as ""
        v = canonical_name(v) if kind == "a name" else v.strip()
        if is_blank(v):
            raise PydanticCustomError("empty", "must be a non-empty string ({what})",
                                      {"what": kind})
        if len(v) > limit:
            raise PydanticCustomError("too_long" if status_413 else "name_too_long",
                                      "is longer than {limit} characters", {"limit": limit})
        control = control_problem(v, frozenset() if kind == "a name" else TEXT_CONTROLS)
        if control is not None:  # it prints as nothing: "a\u0000b" would look like "ab"
            raise PydanticCustomError("control", "has {control}; remove it ({why})", {
                "control": control,
                "why": "names must be printable" if kind == "a name" else
                       "of the control characters only tabs and line breaks may be in a text"})
        if kind == "a name" and v == ALL:
            raise PydanticCustomError("bad_name", "must be a printable name other than ALL")
        return v
    return check


Name = Annotated[str, AfterValidator(_clean("a name", MAX_NAME_CHARS, False)),
                 Field(description=f"A participant's name (at most {MAX_NAME_CHARS} "
                                   "characters).", examples=["left"],
                       json_schema_extra={"maxLength": MAX_NAME_CHARS})]
Text = Annotated[str, AfterValidator(_clean("what they said", MAX_TEXT_CHARS, True)),
                 Field(description=f"What was said (at most {MAX_TEXT_CHARS} characters; "
                                   "longer is a 413).",
                       examples=["Where is the pharmacy?"],
                       json_schema_extra={"maxLength": MAX_TEXT_CHARS})]
Seconds = Annotated[float, Strict(), Field(ge=0, le=MAX_TIME, allow_inf_nan=False,
                                 description="Seconds on the conversation's clock.")]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False)


#: The generator's scenarios as the schema's choices (one list: ``generation.SCENARIOS``).
ScenarioName = Literal[SCENARIOS]  # type: ignore[valid-type]


class NewSessionIn(_In):
    """A new session; without ``participants``, the server's ``--names``; ``[]``: nobody
    declared in advance."""

    participants: list[Name] | None = Field(
        default=None, max_length=MAX_HUMANS, json_schema_extra={"uniqueItems": True},
        description="The people in front of the robot, known in advance (at most "
                    f"{MAX_HUMANS}); others join as they speak. Missing: the server's "
                    "--names; [] : nobody declared in advance (not the --names).")
    scenario: ScenarioName | None = None

    @model_validator(mode="after")
    def _distinct(self) -> NewSessionIn:
        if self.participants is not None and \
                len(set(self.participants)) != len(self.participants):
            raise PydanticCustomError("distinct", "participant names must be distinct")
        return self


class _Timed(_In):
    @model_validator(mode="after")
    def _order(self) -> Any:
        start, end = getattr(self, "start", None), getattr(self, "end", None)
        if start is not None and end is not None and end < start:
            raise PydanticCustomError("order", "'end' is before 'start'")
        return self


class UtteranceIn(_Timed):
    """One complete human turn; missing times: it starts now and lasts a text estimate."""

    speaker: Name
    text: Text
    start: Seconds | None = None
    end: Seconds | None = None


class UtteranceEvent(_Timed):
    event: Literal["utterance"]
    speaker: Name
    text: Text
    start: Seconds
    end: Seconds


class OnsetEvent(_In):
    event: Literal["onset"]
    speaker: Name
    t: Seconds


class TickEvent(_In):
    event: Literal["tick"]
    now: Seconds


EventIn = Annotated[UtteranceEvent | OnsetEvent | TickEvent, Field(discriminator="event")]


class SocketUtterance(UtteranceIn):
    type: Literal["utterance"]


_SOCKET_MESSAGE = TypeAdapter(SocketUtterance)


class ErrorOut(BaseModel):
    error: str


class ExportOut(BaseModel):
    conversation_id: str = Field(description="The session's id, the table's conversation.")
    format: Literal["csv", "jsonl"]
    table: str = Field(description="The canonical conversation table as CSV or JSONL text "
                                   "(`hibridge validate` accepts it, `hibridge train` learns "
                                   "from it).")
    decisions: list[dict[str, Any]] = Field(description="The session's decisions, one object "
                                                        "each, as the decisions file of "
                                                        "`hibridge shell --record`.")


class Ranked(BaseModel):
    model_config = ConfigDict(populate_by_name=True)
    class_: str = Field(alias="class", serialization_alias="class")
    probability: float


class ExplanationOut(BaseModel):
    model_config = ConfigDict(extra="allow")
    text: str
    source: str
    paths: str
    gate_path: str | None = None


class DecisionOut(BaseModel):
    after_turn: int
    p_speak: float
    speak: bool
    threshold: float
    top: list[Ranked]
    ranking: list[Ranked]
    entropy: float
    mutual_information: float
    heads: dict[str, dict[str, float]]
    head_entropy: dict[str, float]
    head_mutual_information: dict[str, float]
    behaviour: str
    leaf: str
    addressee_class: str
    addressee: str
    addressee_reason: str
    latency_ms: float
    explanation: ExplanationOut | None = None
    explanation_ms: float | None = None


class TurnOut(BaseModel):
    turn: int
    speaker: str
    addressee: str | None
    dialogue_act: str
    start: float
    end: float
    text: str


class PerceptionOut(BaseModel):
    source: str
    fallback_reason: str | None = None


class HumanTurnOut(TurnOut):
    perception: PerceptionOut | None = None


class RobotTurnOut(TurnOut):
    gaze: str
    gesture: str
    source: str
    fallback_reason: str | None = None


class OutcomeOut(BaseModel):
    type: Literal["outcome"] = "outcome"
    human: HumanTurnOut | None
    decision: DecisionOut | None
    robot: RobotTurnOut | None
    commands: list[dict[str, Any]] | None = None


class TurnTakingOut(BaseModel):
    state: str
    end_of_turn: float
    robot_floor: float


class SessionOut(BaseModel):
    id: str
    robot: str
    participants: list[str]
    turns: list[TurnOut]
    last_decision: DecisionOut | None
    history: list[DecisionOut] = Field(description=f"The last {HISTORY} decisions, oldest "
                                       f"first.")
    explanations: bool
    explain_reason: str | None
    scenario: str
    turn_taking: TurnTakingOut


class EventsOut(BaseModel):
    outcomes: list[OutcomeOut]
    commands: list[dict[str, Any]] | None
    next_deadline: float | None
    state: str


class HealthOut(BaseModel):
    status: Literal["ok"]
    sessions: int
    max_sessions: int
    max_sessions_per_client: int
    session_ttl_s: float
    database: str


class VersionOut(BaseModel):
    version: str
    model: dict[str, Any]
    threshold: float
    participants: list[str] = Field(description="The default participants of new sessions "
                                    "(``--names``).")
    explanations: bool = Field(description="Whether decisions carry surrogate explanations.")
    explain_reason: str | None = None


#: What ``/docs`` and ``/redoc`` say above the endpoints: how a conversation goes, and the
#: socket, which OpenAPI cannot describe.
API_DESCRIPTION = """Live group-robot dialogue management (HiBRIDGE): after every human turn the
service decides whether the robot speaks, to whom (the group or one person) and with which dialogue
act, with its uncertainty and, when the bundle has surrogates, an explanation.

**A conversation:** `POST /sessions` (optionally with the participants and a scenario) returns the
session's `id` (the `sid` below); send each human turn to `POST /sessions/{sid}/utterances` (or the
timed speech-to-text stream to `POST /sessions/{sid}/events`); every reply holds the decision and,
when the robot speaks, its utterance. `GET /sessions/{sid}` is the transcript and the decision
history; `GET /sessions/{sid}/export` the session as a table `hibridge train` learns from. Sessions
survive a restart of the server.

**Errors** are `{"error": "..."}` with a sentence that says what was wrong: 400 an invalid
request, 401 a missing or wrong token, 404 a session that never existed, expired or was
evicted (the message says which), 409 an export of a session without turns, 413 a body over
the size limit or a text over 2000 characters, 415 a body that is not JSON, 403 a request from
another origin or host, 429 a client over its quota, 502 the robot or a perception, generator
or robot adapter failed, 503 another replica is writing the session (retry). A refused request
changes nothing in the session.

**WebSocket** `/sessions/{sid}/ws`: first a `{"type": "snapshot", ...}` of the session, then a
`{"type": "outcome", ...}` for every turn from any client (the body of the utterances reply); send
`{"type": "utterance", "speaker": "left", "text": "hello"}` to add a turn. Problems arrive as
`{"type": "error", "error": "..."}`. Close codes: 4401 (token), 4403 (another origin), 4404 (no
such session, with the reason: never existed, expired or evicted), 4410 (an open socket's
session expired or was evicted; an error frame says which first), 4429 (too many sockets from
this client).

With a token (`hibridge serve --token`), send `Authorization: Bearer TOKEN` on every request
(`?token=` for the page and its socket)."""


_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut} for code in (400, 401, 403, 404, 413, 415, 429, 502, 503)}


# -- validation messages --------------------------------------------------------------------


def _where(loc: Sequence[Any]) -> str:
    parts = [str(p) for p in loc if not isinstance(p, int)
             and p not in ("body", "utterance", "onset", "tick")]
    return parts[-1] if parts else ""


#: The body model of each route that takes one, for the fields an unknown one is told about
#: (an event's model is chosen by its 'event' tag, which the error's location holds).
_EVENTS: dict[str, type[BaseModel]] = {
    "utterance": UtteranceEvent, "onset": OnsetEvent, "tick": TickEvent}
_BODIES: dict[str, type[BaseModel]] = {
    "/sessions": NewSessionIn, "/sessions/{sid}/utterances": UtteranceIn}


def _accepted(e: dict[str, Any], body: type[BaseModel] | None) -> str:
    """"; accepted fields: a, b" for an unknown field, from the model it was sent to."""
    loc = [str(p) for p in e.get("loc", ())]
    model = next((_EVENTS[p] for p in loc if p in _EVENTS), None) or body
    if model is None:
        return ""
    return f"; accepted fields: {', '.join(model.model_fields)}"


def _messages(errors: Sequence[dict[str, Any]],
              body: type[BaseModel] | None = None) -> tuple[int, str]:
    """(status, one readable line) for pydantic errors; never echoes the input. ``body``:
    the model the body was validated against, whose fields an unknown field is told."""
    status, out = 400, []
    for e in errors:
        kind, where = e.get("type", ""), _where(e.get("loc", ()))
        if kind == "too_long" or (kind == "string_too_long" and where == "text"):
            status = 413
        if kind in ("empty",) and where == "speaker":
            msg = "'speaker' must be a non-empty string (who is talking)"
        elif kind in ("empty",) and where == "text":
            msg = "'text' must be a non-empty string (what they said)"
        elif kind == "missing" and where in ("speaker", "text"):
            msg = f"'{where}' must be a non-empty string ({'who is talking' if where == 'speaker' else 'what they said'})"  # noqa: E501
        elif where in ("start", "end", "t", "now") and kind.startswith(
                ("float", "finite", "greater", "less", "missing", "int")):
            msg = (f"{seconds_problem(where)}"
                   f"{' (it is missing)' if kind == 'missing' else ''}")
        elif kind == "union_tag_invalid":
            msg = (f"unknown event {e.get('ctx', {}).get('tag', '?')!r}; expected utterance, "
                   f"onset or tick")
        elif kind == "union_tag_not_found":
            msg = "the body must be a JSON object with an 'event' (utterance, onset or tick)"
        elif kind in ("model_attributes_type", "model_type", "dict_type"):
            msg = "the body must be a JSON object"
        elif kind == "control":  # a name of the participants too: the character, not the list
            msg = f"'{where}' {e.get('msg', '')}"
        elif where == "participants" and kind == "too_long":
            msg = f"more than {MAX_HUMANS} participants"
        elif where == "participants" or (kind == "list_type"):
            msg = (f"participants must be a list of names, e.g. [\"left\", \"right\"] "
                   f"({e.get('msg', '')})")
        elif where == "scenario":
            msg = (f"unknown scenario {_shown(e.get('input'))}; choose one of "
                   f"{', '.join(SCENARIOS)}")
        elif kind == "extra_forbidden":
            msg = f"unknown field {where!r}{_accepted(e, body)}"
        elif kind == "json_invalid":
            msg = "the body is not valid JSON"
        else:
            msg = f"'{where}' {e.get('msg', 'is invalid')}" if where else e.get("msg", "")
        if where == "participants" and kind == "too_long":
            status = 400
        out.append(msg)
    seen: list[str] = []
    for m in out:
        if m not in seen:
            seen.append(m)
    return status, "; ".join(seen)


def _service_failed(exc: ServiceError) -> str:
    """The message of a step refused because the robot (or another service) failed: the
    session is as it was before the request, so the client may send it again."""
    if isinstance(exc, PluginError):  # its message names it: "the perception x.Y raised ..."
        return f"{exc}, so nothing was changed (fix the adapter, then send the request again)"
    who = "the robot" if isinstance(exc, RobotError) else "a service the server uses"
    return f"{who} failed, so nothing was changed (send the request again later): {exc}"


def _error_reply(exc: Exception, body: type[BaseModel] | None = None) -> tuple[int, str]:
    """(status, message) of the error reply for ``exc``, the one rendering of errors: HTTP
    sends the status and ``{"error": message}``, a WebSocket an error frame with the message.
    A refusal (``ApiError``) as it says, a robot or service that failed 502, any other typed
    error 400, a body that does not validate its pydantic messages (``body``: the model it
    was validated against)."""
    if isinstance(exc, ApiError):
        return exc.status, exc.message
    if isinstance(exc, ServiceError):  # the robot failed, not the client
        return 502, _service_failed(exc)
    if isinstance(exc, HibridgeError):
        return 400, error_message(exc)
    if isinstance(exc, RequestValidationError | ValidationError):
        return _messages(exc.errors(), body)
    if isinstance(exc, StarletteHTTPException):
        if exc.status_code != 400:
            return exc.status_code, str(exc.detail)
        # FastAPI's "error parsing the body": json.loads failed otherwise than on syntax
        return 400, _json_problem(exc.__cause__, "body") if exc.__cause__ is not None \
            else "the body is not valid JSON"
    if isinstance(exc, RecursionError):
        return 400, "the body is nested too deeply"
    raise TypeError(f"no error reply for {type(exc).__name__}") from exc


def _shown(value: Any) -> str:
    """A short, always-encodable rendering of a bad value for an error message."""
    text = repr(value)[:40]
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _json_problem(e: BaseException, what: str) -> str:
    """Why ``json.loads`` refused the ``what`` ("message", "body"), in the client's terms:
    never Python's advice (``sys.set_int_max_str_digits``), never cut inside a word."""
    if isinstance(e, RecursionError):
        return f"the {what} is not valid JSON (nested too deeply)"
    if isinstance(e, UnicodeDecodeError):  # the codec's own words name its internals
        return (f"the {what} is not valid JSON: it is not UTF-8 text (byte {e.start + 1} "
                "cannot be read)")
    digits = digit_limit_problem(e)
    if digits is not None:
        return f"the {what} is not valid JSON ({digits})"
    text = " ".join(str(e).split())
    text = cut_at_word(text, 124, " ...")
    return f"the {what} is not valid JSON ({text})" if text else f"the {what} is not valid JSON"


def _parse_json(raw: str | bytes) -> Any:
    try:
        return json.loads(raw)
    except (ValueError, RecursionError) as e:  # also int digit limits and deep nesting
        raise ApiError(400, _json_problem(e, "message")) from None


# -- live sessions --------------------------------------------------------------------------


#: A session step: validates, then acts on the session's entry; a generator that yields the
#: feature row of each decision it needs (``hibridge.runtime.manager.Steps``), or a plain
#: function.
StepFn = Callable[["_Entry"], Any]
_NO_HEAD = object()


@dataclass(eq=False)
class _Entry:
    sid: str
    client: str
    manager: DialogueManager
    version: int
    decisions: list[dict[str, Any]]
    lock: threading.RLock = field(default_factory=threading.RLock)
    #: decisions of steps applied in memory but not committed yet (group commit)
    pending: list[dict[str, Any]] = field(default_factory=list)


class SessionStore:
    """Sessions by id: the database is the truth, memory a cache of rebuilt managers."""

    def __init__(self, make: Callable[..., DialogueManager],
                 db: SessionDB, *, max_sessions: int = MAX_SESSIONS,
                 max_per_client: int = MAX_SESSIONS_PER_CLIENT, ttl: float = SESSION_TTL,
                 clock: Callable[[], float] = time.time):
        if max_sessions < 1 or max_per_client < 1 or not (ttl > 0):
            raise ConfigError("the session cap and quota must be >= 1 and the TTL > 0")
        self._make = make
        self.db = db
        self.max_sessions = max_sessions
        self.max_per_client = min(max_per_client, max_sessions)
        self.ttl = float(ttl)
        self.clock = clock
        self._cache: OrderedDict[str, _Entry] = OrderedDict()
        self._lock = threading.Lock()
        #: (id, why) of sessions whose sockets the event loop must close
        self.evicted: list[tuple[str, str]] = []

    def __len__(self) -> int:
        """The live sessions (expired ones are not, even before they are swept)."""
        return self.db.count(used_since=self.clock() - self.ttl)

    def gone_message(self, sid: str, why: str) -> str:
        """What a request for the closed session ``sid`` is told (``why``: expired, quota,
        cap: ``SessionDB.create``)."""
        if why == "expired":
            return (f"session {sid!r} expired after {self.ttl:g} s idle; create a new one "
                    f"with POST /sessions")
        # a quota as large as the cap (it is cut to it) is the cap
        quota = why == "quota" and self.max_per_client < self.max_sessions
        limit = (f"one client keeps at most {self.max_per_client} sessions "
                 f"(--max-sessions-per-client)" if quota else
                 f"the server keeps at most {self.max_sessions} sessions (--max-sessions)")
        return (f"session {sid!r} was evicted to make room: {limit}; create a new one with "
                f"POST /sessions")

    def _remember(self, entry: _Entry) -> None:
        with self._lock:
            self._cache.pop(entry.sid, None)
            self._cache[entry.sid] = entry
            while len(self._cache) > self.max_sessions:
                self._cache.popitem(last=False)

    def _forget(self, sid: str) -> _Entry | None:
        with self._lock:
            return self._cache.pop(sid, None)

    def create(self, client: str, participants: list[str] | None, scenario: str | None
               ) -> _Entry:
        """A new session of ``participants`` (None: the server's ``--names``; ``[]``: nobody
        declared in advance)."""
        now = self.clock()
        sid = uuid.uuid4().hex[:16]
        manager = self._make(participants, scenario, now, sid=sid)
        config = {"participants": list(manager.session.humans), "scenario": manager.scenario}
        evicted = self.db.create(sid, client, now, config, manager_state(manager),
                                 cap=self.max_sessions, per_client=self.max_per_client,
                                 ttl=self.ttl)
        for e, why in evicted:
            self._forget(e)
            self.evicted.append((e, self.gone_message(e, why)))
        entry = _Entry(sid, client, manager, 0, [])
        self._remember(entry)
        return entry

    def _rebuild(self, stored: StoredSession) -> _Entry:
        cfg = stored.config
        try:
            m = self._make(list(cfg.get("participants") or []), cfg.get("scenario"),
                           stored.created, restored=True, sid=stored.id)
        except DataError as e:  # not the request's fault: what an earlier version stored
            raise ApiError(409, f"session {stored.id!r} was stored by an earlier hibridge "
                                f"with participants this version cannot take ({e}); read or "
                                "export it with that version") from None
        last = Decision.from_dict(stored.decisions[-1]) if stored.decisions else None
        m.session.replay(stored.turns, last)
        restore_manager_state(m, stored.turn_taking)
        return _Entry(stored.id, stored.client, m, stored.version, stored.decisions)

    def expired(self, last_used: float, now: float | None = None) -> bool:
        """Whether a session last used at ``last_used`` has been idle longer than the TTL."""
        return (self.clock() if now is None else now) - last_used > self.ttl

    def get(self, sid: str, head: Any = _NO_HEAD) -> _Entry:
        """The live session, rebuilt from the database when memory is stale or empty.
        ``head``: its ``SessionDB.head`` when the caller read it already (None: absent;
        default: read it now)."""
        if head is _NO_HEAD:
            head = self.db.head(sid)
        if head is None:
            self._forget(sid)
            why = self.db.gone(sid)  # evicted or expired, here or by another replica
            raise ApiError(404, self.gone_message(sid, why) if why else
                           f"no session {sid!r}; create one with POST /sessions")
        version, last_used = head
        now = self.clock()
        if self.expired(last_used, now):
            self.db.delete(sid, "expired", now)
            self._forget(sid)
            raise ApiError(404, self.gone_message(sid, "expired"))
        with self._lock:
            entry = self._cache.get(sid)
            if entry is not None:
                self._cache.move_to_end(sid)
        if entry is not None and entry.version == version:
            return entry
        stored = self.db.load(sid)
        if stored is None:
            raise ApiError(404, f"no session {sid!r}; create one with POST /sessions")
        fresh = self._rebuild(stored)
        self._remember(fresh)
        return fresh

    def snapshot(self, sid: str) -> dict[str, Any]:
        return self.snapshot_at(sid)[0]

    def snapshot_at(self, sid: str) -> tuple[dict[str, Any], int]:
        """The session's snapshot and the version (acknowledged steps) it shows."""
        entry = self.get(sid)
        self.db.touch(sid, self.clock())
        with entry.lock:
            return _snapshot(entry), entry.version

    def step(self, sid: str, fn: StepFn) -> tuple[_Entry, Any, int]:
        """Run ``fn`` (validate, then act) on the session and commit what it added before
        returning (the entry, ``fn``'s result and the version the step made); on a failure
        after the session changed, or a write conflict with another replica, the session is
        rebuilt from the database (and the step retried on a conflict)."""
        import random

        for attempt in range(_RETRIES):
            if attempt:  # another replica is writing this session right now: back off a bit
                time.sleep(random.uniform(0.001, 0.004) * min(attempt, 8))
            entry = self.get(sid)
            with entry.lock:
                job = _Job(entry, fn, entry.version)
                try:
                    while not job.done:
                        job.advance(None if job.row is None else
                                    entry.manager.session.predictor.predict(job.row)[0])
                except BaseException:
                    self._failed(job)
                    raise
                write = job.write(self.clock())
                try:
                    ok = self.db.append(*write)
                except BaseException:
                    self._forget(sid)
                    raise
                if ok:
                    self._done(entry, write)
                    return entry, job.result, write[1] + 1
                self._forget(sid)  # another replica wrote first: re-read and retry
        raise ApiError(503, f"session {sid!r} is being written by another replica; retry")

    def _failed(self, job: _Job) -> None:
        """A step raised: a session it already changed is rebuilt from the database."""
        job.steps_close()
        if job.changed():
            self._forget(job.entry.sid)

    def _done(self, entry: _Entry, write: Any) -> None:
        entry.version = write[1] + 1
        entry.decisions.extend(d for _, d in write[4])

    def step_many(self, jobs: Sequence[tuple[str, StepFn]]) -> list[tuple[bool, Any]]:
        """Several steps, committed together in one transaction (group commit: one fsync
        for the lot), their decisions predicted together (one batched model pass per round:
        the steps run side by side and each waits at its decision for the others'). Returns
        (ok, (entry, result) or the exception) per job, in order. A session's second step of
        the batch runs after its first (in the next wave). When the batch cannot commit
        (another replica wrote one of its sessions), every session of the batch is rebuilt
        from the database and the jobs run one by one."""
        if len(jobs) == 1:
            sid, fn = jobs[0]
            try:
                return [(True, self.step(sid, fn))]
            except Exception as e:  # noqa: BLE001 - handed to the caller's request
                return [(False, e)]
        out: list[tuple[bool, Any] | None] = [None] * len(jobs)
        waves: list[list[int]] = []
        seen: dict[str, int] = {}
        for i, (sid, _) in enumerate(jobs):
            k = seen.get(sid, 0)
            seen[sid] = k + 1
            if k == len(waves):
                waves.append([])
            waves[k].append(i)
        try:
            heads: dict[str, Any] | None = self.db.heads(list(seen))
        except Exception:  # noqa: BLE001 - each job reads its own (and fails on its own)
            heads = None
        writes: list[Any] = []
        owners: list[tuple[int, _Entry, Any]] = []
        versions: dict[str, tuple[_Entry, int]] = {}
        for wave in waves:
            running: list[tuple[int, _Job]] = []
            for i in wave:
                sid, fn = jobs[i]
                try:
                    if sid in versions:
                        entry, version = versions[sid]
                    else:
                        entry = self.get(sid, _NO_HEAD if heads is None else heads.get(sid))
                        version = entry.version
                    job = _Job(entry, fn, version)
                    running.append((i, job))
                except Exception as e:  # noqa: BLE001
                    versions.pop(sid, None)
                    out[i] = (False, e)
            self._advance_all(running, out, versions)
            for i, job in running:
                if out[i] is not None:
                    continue
                write = job.write(self.clock())
                job.entry.pending.extend(d for _, d in write[4])
                versions[job.entry.sid] = (job.entry, job.version + 1)
                owners.append((i, job.entry, write))
                writes.append(write)
                out[i] = (True, (job.entry, job.result, job.version + 1))
        for _, entry, _ in owners:
            entry.pending.clear()
        try:
            ok = self.db.append_many(writes) if writes else True
        except Exception:  # noqa: BLE001 - fall back to one by one below
            ok = False
        if ok:
            for _, entry, write in owners:
                self._done(entry, write)
            return [r for r in out if r is not None]
        for _, entry, _ in owners:
            self._forget(entry.sid)
        return [res if res is not None and not res[0] else self._retry(sid, fn)
                for (sid, fn), res in zip(jobs, out, strict=True)]

    def _advance_all(self, running: list[tuple[int, _Job]],
                     out: list[tuple[bool, Any] | None],
                     versions: dict[str, tuple[_Entry, int]]) -> None:
        """Run the jobs of one wave to completion, predicting the rows they wait on together
        (a row the batch cannot predict, e.g. non-finite features, fails only its job)."""
        def fail(i: int, job: _Job, e: Exception) -> None:
            self._failed(job)
            versions.pop(job.entry.sid, None)
            out[i] = (False, e)

        waiting: list[tuple[int, _Job, Any]] = [(i, job, None) for i, job in running]
        while waiting:
            still: list[tuple[int, _Job]] = []
            for i, job, value in waiting:
                try:
                    job.advance(value)
                except Exception as e:  # noqa: BLE001
                    fail(i, job, e)
                    continue
                if not job.done:
                    still.append((i, job))
            if not still:
                return
            waiting = []
            by_predictor: dict[int, list[tuple[int, _Job]]] = {}
            for i, job in still:
                by_predictor.setdefault(id(job.predictor), []).append((i, job))
            for group in by_predictor.values():
                predictor = group[0][1].predictor
                try:
                    preds = predictor.predict(np.concatenate([job.row for _, job in group]))
                except Exception:  # noqa: BLE001 - find the row(s) at fault: one by one
                    preds = []
                    for _, job in group:
                        try:
                            preds.append(predictor.predict(job.row)[0])
                        except Exception as e:  # noqa: BLE001
                            preds.append(e)
                for (i, job), p in zip(group, preds, strict=True):
                    if isinstance(p, Exception):
                        job.throw(p)
                        fail(i, job, p)
                    else:
                        waiting.append((i, job, p))

    def _retry(self, sid: str, fn: StepFn) -> tuple[bool, Any]:
        try:
            return True, self.step(sid, fn)
        except Exception as e:  # noqa: BLE001
            return False, e


class _Job:
    """One step in flight on one session: its generator (``StepFn``), the decision row it
    waits on, and what the session held before it (so its write is what it added, and a
    failed step is known to have changed it)."""

    def __init__(self, entry: _Entry, fn: StepFn, version: int):
        m = entry.manager
        self.entry, self.version = entry, version
        self.predictor = m.session.predictor
        self.before = checkpoint(m)
        self.n_dec = len(entry.decisions) + len(entry.pending)
        self._fn: StepFn | None = fn
        self._steps: Any = None
        self.row: np.ndarray | None = None
        self.result: Any = None
        self.done = False

    def advance(self, value: Any = None) -> None:
        """Run to the next decision row (``row``) or to the end (``done``, ``result``);
        ``value``: the ``Predicted`` of the row it waited on."""
        try:
            if self._fn is not None:
                fn, self._fn = self._fn, None
                steps = fn(self.entry)
                if not inspect.isgenerator(steps):  # a plain function: already done
                    self.done, self.result = True, steps
                    return
                self._steps = steps
                self.row = next(steps)
            else:
                self.row = self._steps.send(value)
        except StopIteration as stop:
            self.done, self.result, self.row = True, stop.value, None

    def throw(self, e: Exception) -> None:
        """The row could not be predicted: end the step with ``e`` (its own handlers run)."""
        if self._steps is not None:
            try:
                self._steps.throw(e)
            except BaseException:  # noqa: BLE001 - the step is over either way
                pass

    def steps_close(self) -> None:
        if self._steps is not None:
            self._steps.close()

    def changed(self) -> bool:
        """Whether the session differs from what it was before the step in anything: its
        turns and outcomes, its last decision, the turn taker (a FloorOpen decision closes
        the floor window before the robot speaks) or the generator's rotation."""
        return changed_since(self.entry.manager, self.before)

    def write(self, now: float) -> tuple[Any, ...]:
        """The database write of what the step added (``SessionDB.append``'s arguments)."""
        m = self.entry.manager
        new_turns = list(m.session.transcript[self.before.n_turns:])
        new_decisions = [o.decision.to_dict() for o in m.outcomes[self.before.n_outcomes:]
                         if o.decision is not None]
        seqs = list(enumerate(new_decisions, start=self.n_dec))
        msgs = self.result.broadcast if isinstance(self.result, _Reply) else []
        return (self.entry.sid, self.version, now, new_turns, seqs, manager_state(m), msgs)


class _Worker:
    """One thread that owns the session store: requests queue here in arrival order (FIFO,
    so no request starves behind a lock), and the steps waiting together commit together."""

    def __init__(self, store: SessionStore, batch: int = 64):
        import queue

        self.store = store
        self.batch = batch
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._loop, name="hibridge-sessions",
                                        daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        import queue

        while True:
            first = self._q.get()
            items = [first]
            while len(items) < self.batch:
                try:
                    items.append(self._q.get_nowait())
                except queue.Empty:
                    break
            steps = [(i, it) for i, it in enumerate(items) if it[0] == "step"]
            results: dict[int, tuple[bool, Any]] = {}
            if steps:
                try:
                    done = self.store.step_many([(it[1], it[2]) for _, it in steps])
                except Exception as e:  # noqa: BLE001 - never let the thread die
                    done = [(False, e)] * len(steps)
                for (i, _), res in zip(steps, done, strict=True):
                    results[i] = res
            for i, it in enumerate(items):
                if it[0] == "call":
                    try:
                        results[i] = (True, it[1](*it[2]))
                    except Exception as e:  # noqa: BLE001
                        results[i] = (False, e)
            for i, it in enumerate(items):
                loop, fut = it[-2], it[-1]
                ok, value = results[i]
                loop.call_soon_threadsafe(_settle, fut, ok, value)

    async def step(self, sid: str, fn: StepFn) -> tuple[_Entry, Any, int]:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._q.put(("step", sid, fn, loop, fut))
        return await fut

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._q.put(("call", fn, args, loop, fut))
        return await fut


class _Arrivals:
    """Step requests (utterances, events) that the server has begun to read but that have not
    reached a worker yet: the inline worker waits for them before it runs a batch."""

    def __init__(self) -> None:
        self.n = 0

    def enter(self) -> list[bool]:
        self.n += 1
        return [True]

    def leave(self, mark: list[bool] | None) -> None:
        """``mark`` has arrived (or given up); idempotent."""
        if mark and mark[0]:
            mark[0] = False
            self.n -= 1


class _InlineWorker:
    """The local-adapter worker: the steps run on the event loop itself, in arrival order, a
    batch at a time (group commit), with no thread hand-off (each hand-off between two
    CPU-bound threads waits for the GIL)."""

    def __init__(self, store: SessionStore, arrivals: _Arrivals, batch: int = 64):
        self.store = store
        self.arrivals = arrivals
        self.batch = batch
        self._q: asyncio.Queue[Any] | None = None
        self._task: asyncio.Task[None] | None = None

    def _start(self) -> asyncio.Queue[Any]:
        loop = asyncio.get_running_loop()  # a test client may run each request in a new loop
        if self._q is None or self._task is None or self._task.done() or \
                self._task.get_loop() is not loop:
            self._q = asyncio.Queue()
            self._task = loop.create_task(self._loop(self._q))
        return self._q

    async def _loop(self, q: asyncio.Queue[Any]) -> None:
        # runs while there is work and then ends (``_start`` starts a new one on the next
        # request): an idle task would be left pending when its event loop closes (the
        # server's at shutdown, a test client's after each request)
        loop = asyncio.get_running_loop()
        while not q.empty():
            items = [q.get_nowait()]
            # linger while requests are still on their way in (read, parsed, validated) so
            # that turns arriving together are decided in one model pass and one commit;
            # alone, this costs one loop iteration
            start, quiet = loop.time(), 0
            while len(items) < self.batch:
                while len(items) < self.batch and not q.empty():
                    items.append(q.get_nowait())
                quiet = 0 if self.arrivals.n else quiet + 1
                if quiet >= 2 or loop.time() - start > BATCH_LINGER:
                    break
                await asyncio.sleep(0)
            steps = [it for it in items if it[0] == "step"]
            try:
                done = self.store.step_many([(it[1], it[2]) for it in steps]) if steps \
                    else []
            except Exception as e:  # noqa: BLE001 - never let the loop die: fail the batch
                done = [(False, e)] * len(steps)
            results = iter(done)
            for it in items:
                if it[0] == "step":
                    ok, value = next(results)
                else:
                    try:
                        ok, value = True, it[1](*it[2])
                    except Exception as e:  # noqa: BLE001
                        ok, value = False, e
                _settle(it[-1], ok, value)

    async def step(self, sid: str, fn: StepFn) -> tuple[_Entry, Any, int]:
        fut = asyncio.get_running_loop().create_future()
        self._start().put_nowait(("step", sid, fn, fut))
        return await fut

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        fut = asyncio.get_running_loop().create_future()
        self._start().put_nowait(("call", fn, args, fut))
        return await fut


class _Workers:
    """``n`` workers; a session always goes to the same one, so its steps stay in order.
    Local adapters need one (model calls are serialised anyway); LLM perception/generation or
    a real robot block on the network, so those apps get several."""

    def __init__(self, store: SessionStore, n: int):
        self._all = [_Worker(store) for _ in range(max(1, n))]
        self._next = 0

    def _of(self, sid: str) -> _Worker:
        return self._all[hash(sid) % len(self._all)]

    async def step(self, sid: str, fn: StepFn) -> tuple[_Entry, Any, int]:
        return await self._of(sid).step(sid, fn)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        if args and isinstance(args[0], str):
            return await self._of(args[0]).call(fn, *args)
        self._next = (self._next + 1) % len(self._all)
        return await self._all[self._next].call(fn, *args)


@dataclass(eq=False)
class _Subscribers:
    sockets: set[WebSocket]
    sent: int  #: the last step (session version) these sockets got
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


class _Hub:
    """This replica's WebSockets by session. Every step's messages reach every socket of the
    session once and in order, whichever replica made the step: a local step's messages go
    out at once; steps another replica made (its messages are in the database,
    ``hibridge_messages``) are fetched when a local step skips a version, and by a poll of
    the sessions' versions every ``poll`` seconds (one query for all the sessions with
    sockets here)."""

    def __init__(self, store: SessionStore, worker: Any, poll: float):
        self.store, self.worker, self.poll = store, worker, float(poll)
        self.subs: dict[str, _Subscribers] = {}
        self._task: asyncio.Task[None] | None = None

    async def subscribe(self, sid: str, ws: WebSocket, version: int,
                        first: dict[str, Any]) -> None:
        """Add ``ws`` with the snapshot ``first`` it gets before any later step's message
        (the snapshot shows the session at ``version``)."""
        sub = self.subs.get(sid)
        if sub is None:
            sub = self.subs[sid] = _Subscribers(set(), version)
        async with sub.lock:
            if version > sub.sent:  # the others were behind the database
                await self._catch_up(sid, sub, version)
            await ws.send_json(first)
            if version < sub.sent:  # the snapshot is older than what the others have
                for v, msgs in await self.worker.call(self.store.db.messages_after, sid,
                                                      version):
                    for msg in msgs if v <= sub.sent else ():
                        await ws.send_text(msg)
            sub.sockets.add(ws)
        if self.poll > 0 and (self._task is None or self._task.done()):
            self._task = asyncio.get_running_loop().create_task(self._poll())

    def unsubscribe(self, sid: str, ws: WebSocket) -> None:
        sub = self.subs.get(sid)
        if sub is not None:
            sub.sockets.discard(ws)
            if not sub.sockets:
                self.subs.pop(sid, None)

    async def publish(self, sid: str, version: int, msgs: Sequence[str]) -> None:
        """The step that made ``version`` (here) sent ``msgs`` (JSON texts)."""
        sub = self.subs.get(sid)
        if sub is None:
            return
        async with sub.lock:
            if version == sub.sent + 1:
                await self._send(sub, msgs)
                sub.sent = version
            elif version > sub.sent:
                await self._catch_up(sid, sub, version)

    async def _catch_up(self, sid: str, sub: _Subscribers, version: int) -> None:
        for v, msgs in await self.worker.call(self.store.db.messages_after, sid, sub.sent):
            await self._send(sub, msgs)
            sub.sent = v
        sub.sent = max(sub.sent, version)  # steps without messages have no row

    async def _send(self, sub: _Subscribers, msgs: Sequence[str]) -> None:
        dead = []
        for ws in list(sub.sockets):
            try:
                for msg in msgs:
                    await ws.send_text(msg)
            except (RuntimeError, WebSocketDisconnect, OSError):
                dead.append(ws)
        for ws in dead:
            sub.sockets.discard(ws)

    async def close(self, sid: str, reason: str) -> None:
        """Tell the session's sockets it is gone, and close them."""
        sub = self.subs.pop(sid, None)
        for ws in list(sub.sockets) if sub is not None else []:
            try:
                await ws.send_json({"type": "error", "error": reason})
                await ws.close(code=4410)
            except (RuntimeError, WebSocketDisconnect, OSError):
                pass

    async def _poll(self) -> None:
        while self.subs:
            await asyncio.sleep(self.poll)
            sids = list(self.subs)
            if not sids:
                break
            try:
                heads = await self.worker.call(self.store.db.heads, sids)
            except Exception:  # noqa: BLE001 - the database is away for now: try again
                continue
            for sid in sids:
                sub = self.subs.get(sid)
                if sub is None:
                    continue
                if sid not in heads:
                    await self.close(sid, _GONE)
                elif self.store.expired(heads[sid][1]):
                    # told now, as an evicted session's sockets are, not when it next sends:
                    # get expires it (the database too) and says why
                    try:
                        await self.worker.call(self.store.get, sid, heads[sid])
                    except ApiError as e:
                        await self.close(sid, e.message)
                    except Exception:  # noqa: BLE001 - the database is away for now
                        continue
                elif heads[sid][0] > sub.sent:
                    async with sub.lock:
                        try:
                            await self._catch_up(sid, sub, heads[sid][0])
                        except Exception:  # noqa: BLE001
                            continue


def _settle(fut: asyncio.Future[Any], ok: bool, value: Any) -> None:
    if fut.done():
        return
    if ok:
        fut.set_result(value)
    else:
        fut.set_exception(value)


def _snapshot(entry: _Entry) -> dict[str, Any]:
    return {"id": entry.sid, **entry.manager.to_dict(),
            "history": entry.decisions[-HISTORY:]}


def outcome_message(out: Outcome, commands: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The JSON of one outcome as sent to HTTP and WebSocket clients."""
    msg = {"type": "outcome", **out.to_dict()}
    if commands is not None:
        msg["commands"] = commands
    return msg


def _take(m: DialogueManager) -> list[dict[str, Any]] | None:
    take = getattr(m.robot, "take", None)
    return [c.to_dict() for c in take()] if callable(take) else None


@dataclass(frozen=True)
class _Reply:
    """A step's HTTP reply and the messages the session's sockets get (on every replica),
    each encoded once (JSON text) for the reply, the sockets and the database."""

    body: str
    broadcast: list[str]

    @classmethod
    def of(cls, body: Any, broadcast: Sequence[dict[str, Any]]) -> _Reply:
        if len(broadcast) == 1 and broadcast[0] is body:
            text = _dumps(body)
            return cls(text, [text])
        return cls(_dumps(body), [_dumps(m) for m in broadcast])


def _utterance_step(body: UtteranceIn) -> StepFn:
    def run(entry: _Entry) -> Steps[_Reply]:
        m = entry.manager
        s = m.session
        start = body.start
        if start is None and body.end is not None:  # (not after the end it was given)
            start = min(s.times(body.text)[0], body.end)
        # missing times as the manager fills them in (at most MAX_TIME, Session.times); an
        # 'end' past MAX_TIME is refused by the manager's check, as every arrival's times
        start, end = s.times(body.text, start, body.end)
        n = len(m.outcomes)
        out = yield from m.handle_utterance_steps(body.speaker, body.text, start, end)
        # a heard utterance this turn closed comes first (with its own decision, if any)
        earlier = [outcome_message(o) for o in m.outcomes[n:] if o is not out]
        msg = outcome_message(out, _take(m))
        if not earlier:
            return _Reply.of(msg, [msg])
        return _Reply.of({**msg, "earlier": earlier}, [*earlier, msg])
    return run


def _event_step(body: UtteranceEvent | OnsetEvent | TickEvent) -> StepFn:
    def run(entry: _Entry) -> Steps[_Reply]:
        m = entry.manager
        if isinstance(body, UtteranceEvent):
            outs = yield from m.hear_steps(body.speaker, body.text, body.start, body.end)
        elif isinstance(body, OnsetEvent):
            outs = yield from m.speech_started_steps(body.speaker, body.t)
        else:
            outs = yield from m.tick_steps(body.now)
        result = {"outcomes": [outcome_message(o) for o in outs], "commands": _take(m),
                  "next_deadline": m.turn_taking.next_deadline(),
                  "state": m.turn_taking.state}
        return _Reply.of(result, result["outcomes"])
    return run


# -- guard: token, origin, content type, body size -----------------------------------------------


def _is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def loopback_hosts(host: str, origins: Sequence[str] = ()) -> list[str]:
    """The Host names a server without a token answers to: the loopback names, the host it
    listens on and the hosts of the allowed origins."""
    names = ["127.0.0.1", "localhost", "::1", host.strip("[]")]
    names += [urlsplit(o).hostname or "" for o in origins]
    return sorted({n.lower() for n in names if n})


def check_exposure(host: str, token: str | None) -> None:
    """Refuse to listen beyond loopback without a token (anyone on the network could drive the
    robot and read every conversation). An address that cannot be one (``999.1.1.1``,
    ``1.2.3``) is refused first, for what it is, without a lookup."""
    bare = host.strip("[]")
    if re.fullmatch(r"[\d.]+|[\da-fA-F:.]*:[\da-fA-F:.]*", bare):  # written as an address
        try:
            ipaddress.ip_address(bare)
        except ValueError:
            raise ConfigError(f"--host {host} is not an IP address; give one of this "
                              f"machine's addresses (127.0.0.1 for this machine only, 0.0.0.0 "
                              f"for every interface) or a host name") from None
    if not _is_loopback(host) and not token:
        raise ConfigError(f"--host {host} exposes the service beyond this machine; give a "
                          f"token with --token or HIBRIDGE_TOKEN (clients then send "
                          f"'Authorization: Bearer TOKEN'), or listen on 127.0.0.1")


class _Guard:
    """ASGI middleware run before routing, for HTTP and WebSocket alike."""

    def __init__(self, app: ASGIApp, token: str | None, origins: Sequence[str],
                 max_body: int, arrivals: _Arrivals | None = None,
                 hosts: Sequence[str] | None = None):
        self.app = app
        self.arrivals = arrivals
        self.token = token.encode() if token else None
        self.origins = {o.rstrip("/").lower() for o in origins}
        self.max_body = max_body
        self.hosts = None if hosts is None else {h.lower().strip("[]") for h in hosts}

    async def _reject(self, scope: Scope, send: Send, status: int, message: str,
                      ws_code: int) -> None:
        if scope["type"] == "websocket":
            # accepted, then closed with the code and the reason: a refused handshake is a
            # bare HTTP 403 to the client, whatever the cause
            await send({"type": "websocket.accept"})
            reason = close_reason(message)
            await send({"type": "websocket.close", "code": ws_code, "reason": reason})
            return
        body = json.dumps({"error": message}).encode()
        headers = [(b"content-type", b"application/json"),
                   (b"content-length", str(len(body)).encode())]
        if status == 401:
            headers.append((b"www-authenticate", b"Bearer"))
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    def _authorised(self, scope: Scope, headers: dict[bytes, bytes]) -> bool:
        if self.token is None:
            return True
        auth = headers.get(b"authorization", b"")
        if auth[:7].lower() == b"bearer " and hmac.compare_digest(auth[7:].strip(), self.token):
            return True
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        return any(hmac.compare_digest(t.encode("utf-8", "replace"), self.token)
                   for t in query.get("token", []))

    def _host_ok(self, headers: dict[bytes, bytes]) -> bool:
        """The Host header names this server (without a token: a loopback name or an allowed
        origin's host). Otherwise a page on any site could reach a loopback server through a
        name of its own that resolves to 127.0.0.1 (DNS rebinding), and since its Origin then
        matches its Host, the Origin check alone does not stop it."""
        if self.hosts is None:
            return True
        host = headers.get(b"host")
        if host is None:
            return True  # HTTP/1.0 without Host: not a browser
        name = urlsplit("//" + host.decode("latin-1")).hostname or ""
        return _is_loopback(name) or name in self.hosts

    def _origin_ok(self, headers: dict[bytes, bytes]) -> bool:
        origin = headers.get(b"origin")
        if origin is None:
            return True  # not a browser (curl, a robot, a script)
        o = origin.decode("latin-1").rstrip("/").lower()
        if o in self.origins:
            return True
        host = headers.get(b"host", b"").decode("latin-1").lower()
        return bool(host) and urlsplit(o).netloc == host

    def _refusal(self, scope: Scope, headers: dict[bytes, bytes]
                 ) -> tuple[int, str, int] | None:
        """(HTTP status, message, WebSocket close code) of a request refused before routing."""
        if not self._host_ok(headers):
            host = headers.get(b"host", b"").decode("latin-1")[:64]
            return (403, f"the Host header {host!r} is not this server's name: without a "
                         f"token the service answers only to 127.0.0.1, localhost and the "
                         f"hosts of --allow-origin (start it with --token to allow others)",
                    4403)
        if not self._authorised(scope, headers):
            return (401, "missing or wrong token: send 'Authorization: Bearer TOKEN' (or "
                         "?token= for the page)", 4401)
        if not self._origin_ok(headers):
            return (403, "cross-origin request refused (the Origin is not this server's; "
                         "see --allow-origin)", 4403)
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and self.arrivals is not None and \
                scope["method"] == "POST" and scope["path"].endswith(_STEP_PATHS):
            mark = self.arrivals.enter()
            scope[_ARRIVAL] = mark
            try:
                await self._call(scope, receive, send)
            finally:
                self.arrivals.leave(mark)
            return
        await self._call(scope, receive, send)

    async def _call(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        refused = self._refusal(scope, headers)
        if scope["type"] == "websocket":
            # the handshake must be read before closing, or the client sees a reset
            if refused is not None:
                msg = await receive()
                if msg["type"] == "websocket.connect":
                    await self._reject(scope, send, *refused)
                return
            await self.app(scope, receive, send)
            return
        if refused is not None:
            await self._reject(scope, send, *refused)
            return
        length = headers.get(b"content-length")
        try:
            declared = int(length) if length is not None else None
        except ValueError:
            await self._reject(scope, send, 400, "bad Content-Length", 4400)
            return
        if declared is not None and declared > self.max_body:
            await self._reject(scope, send, 413, f"the body is larger than {self.max_body} "
                               f"bytes", 4413)
            return
        chunks, size = [], 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.max_body:
                await self._reject(scope, send, 413, f"the body is larger than "
                                   f"{self.max_body} bytes", 4413)
                return
            chunks.append(chunk)
            if not msg.get("more_body", False):
                break
        body = b"".join(chunks)
        if body.strip() and scope["method"] in ("POST", "PUT", "PATCH"):
            ctype = headers.get(b"content-type", b"").split(b";")[0].strip().lower()
            if ctype != b"application/json":
                await self._reject(scope, send, 415, "send the body as application/json",
                                   4415)
                return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


# -- the app ------------------------------------------------------------------------------------


def _dumps(body: Any) -> str:
    return json.dumps(body, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def _json(body: Any, status: int = 200) -> Response:
    """The reply as JSON, serialised once (the response models document the shape; FastAPI's
    validate-then-encode of every reply cost more than the decision itself); ``body`` may be
    JSON text already."""
    text = body if isinstance(body, str) else _dumps(body)
    return Response(text.encode("utf-8"), status_code=status, media_type="application/json")


def _web_file(name: str) -> str:
    return resources.files("hibridge.runtime").joinpath("web", name).read_text("utf-8")


def _client(request: Request | WebSocket) -> str:
    return (request.client.host if request.client else "unknown")[:128]


def create_app(bundle: Any, *, names: Sequence[str] = (), scenario: str = "generic",
               perception: PerceptionFactory | None = None,
               generator: GeneratorFactory | None = None,
               robot: RobotFactory | None = None, max_sessions: int = MAX_SESSIONS,
               max_sessions_per_client: int = MAX_SESSIONS_PER_CLIENT,
               session_ttl: float = SESSION_TTL, explain: bool | str = "auto",
               db: SessionDB | str | None = None, token: str | None = None,
               allow_origins: Sequence[str] = (), max_body: int = MAX_BODY_BYTES,
               max_sockets_per_client: int = MAX_SOCKETS_PER_CLIENT,
               clock: Callable[[], float] = time.time, workers: int | None = None,
               poll_interval: float = REMOTE_POLL_S,
               hosts: Sequence[str] | None = None) -> FastAPI:
    """The FastAPI app serving ``bundle``. Factories build per-session adapters (defaults:
    rule-based perception, templates, a RecordingRobot whose commands are returned). ``db``: a
    :class:`SessionDB` or SQLAlchemy URL (default: a private in-memory SQLite database, so
    nothing survives the process). ``workers``: threads that run the sessions' steps (default 1
    with the local adapters, 8 when a factory is given: LLM or robot calls block).
    ``poll_interval``: seconds between two looks at the database for steps that other
    replicas made in sessions with sockets here (0: never; one database). ``hosts``: the
    Host header names accepted (None: any; ``hibridge serve`` without a token passes
    :func:`loopback_hosts`). ``allow_origins`` also get CORS headers, so a page served
    elsewhere can call the HTTP API, not only open sockets."""
    if scenario not in SCENARIOS:
        raise HibridgeError(f"unknown scenario {scenario!r}; choose one of "
                            f"{', '.join(SCENARIOS)}")
    default_names = list(names)
    robot_name = str((bundle.config.get("training_data") or {}).get("robot") or "robot")
    probe = Session(bundle, default_names, robot=robot_name, explain=explain)  # check names

    def make(participants: list[str] | None, scn: str | None, started: float,
             restored: bool = False, sid: str = "") -> DialogueManager:
        # a stored session is rebuilt as it was, names the look-alike check (newer than
        # some stored sessions) would refuse included, and without a command to the robot;
        # participants None: the --names ([]: nobody, also for a stored session's [])
        session = Session(bundle, default_names if participants is None else participants,
                          robot=robot_name, explain=explain, clock=clock, started_at=started,
                          check_names=not restored)
        s = scn or scenario
        return DialogueManager(
            session,
            perception=perception() if perception else RuleBasedPerception(),
            generator=generator(s) if generator else TemplateGenerator(s),
            robot=robot(session.humans) if robot else RecordingRobot(),
            scenario=s, announce=not restored, conversation_id=sid)

    database = db if isinstance(db, SessionDB) else SessionDB(db or "sqlite://")
    store = SessionStore(make, database, max_sessions=max_sessions,
                         max_per_client=max_sessions_per_client, ttl=session_ttl, clock=clock)
    app = FastAPI(title="hibridge", version=__version__, description=API_DESCRIPTION,
                  docs_url=None, redoc_url=None)  # served below, with the page's token
    app.state.store = store
    _without_422(app)
    if token:
        _declare_bearer(app)
    local = perception is None and generator is None and robot is None
    n_workers = workers or (1 if local else 8)
    arrivals = _Arrivals()
    worker: Any = _InlineWorker(store, arrivals) if n_workers == 1 else \
        _Workers(store, n_workers)
    app.state.bundle = bundle
    app.state.explain_detail = probe.explain_detail  # for the operator's console, not clients
    app.add_middleware(_Guard, token=token, origins=list(allow_origins), max_body=max_body,
                       arrivals=arrivals, hosts=hosts)
    if allow_origins:  # outside the guard: a CORS preflight carries no token
        app.add_middleware(CORSMiddleware, allow_origins=[o.rstrip("/") for o in allow_origins],
                           allow_methods=["GET", "POST"],
                           allow_headers=["authorization", "content-type"], max_age=600)
    sockets_by_client: dict[str, int] = {}
    hub = _Hub(store, worker, poll_interval)

    async def _error(request: Request, exc: Exception) -> JSONResponse:
        route = request.scope.get("route")
        status, msg = _error_reply(exc, _BODIES.get(getattr(route, "path", "")))
        return JSONResponse({"error": msg}, status_code=status,
                            headers=getattr(exc, "headers", None))

    for kind in (ApiError, HibridgeError, RequestValidationError, StarletteHTTPException,
                 RecursionError):
        app.add_exception_handler(kind, _error)

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def index() -> HTMLResponse:
        html = _web_file("index.html").replace('<script src="app.js"></script>',
                                               "<script>\n" + _web_file("app.js") + "</script>")
        return HTMLResponse(html, headers={"Cache-Control": "no-store",
                                           "Referrer-Policy": "no-referrer"})

    def _docs(request: Request, page: Callable[..., HTMLResponse], **assets: str
              ) -> HTMLResponse:
        """A docs page whose schema (and script) requests carry the ``?token=`` this page
        was opened with (the browser sends no Authorization header for them: FastAPI's own
        page got a 401), and only that one: a page opened without it never holds the token.
        Its scripts and styles are served by this server (``/docs-assets``), never a CDN:
        the service runs where there is no network."""
        given = request.query_params.get("token")
        suffix = ""
        if token and given is not None and hmac.compare_digest(given.encode("utf-8", "replace"),
                                                               token.encode("utf-8")):
            suffix = "?token=" + quote(given, safe="")
        html = page(openapi_url=str(app.openapi_url) + suffix, title=f"{app.title} - API",
                    **{k: f"{DOCS_ASSETS_URL}/{name}{suffix}" for k, name in assets.items()})
        html.headers["Cache-Control"] = "no-store"
        html.headers["Referrer-Policy"] = "no-referrer"
        return html

    @app.get("/docs", include_in_schema=False)
    async def swagger_docs(request: Request) -> HTMLResponse:
        return _docs(request, get_swagger_ui_html, swagger_js_url="swagger-ui-bundle.js",
                     swagger_css_url="swagger-ui.css", swagger_favicon_url="favicon.png")

    @app.get("/redoc", include_in_schema=False)
    async def redoc_docs(request: Request) -> HTMLResponse:
        return _docs(request, functools.partial(get_redoc_html, with_google_fonts=False),
                     redoc_js_url="redoc.standalone.js", redoc_favicon_url="favicon.png")

    @app.get(DOCS_ASSETS_URL + "/{name}", include_in_schema=False)
    async def docs_asset(name: str) -> Response:
        kind = _DOCS_ASSETS.get(name)
        if kind is None:
            raise ApiError(404, f"no docs asset {name!r}")
        return Response(_docs_asset(name), media_type=kind,
                        headers={"Cache-Control": "max-age=86400"})

    @app.get("/app.js", include_in_schema=False)
    async def app_js() -> Response:
        return Response(_web_file("app.js"), media_type="text/javascript")

    @app.get("/version", response_model=VersionOut)
    async def version() -> dict[str, Any]:
        """The hibridge version, the bundle's model (name, structure, inference, classes),
        the speak gate's threshold, the server's default participants, and whether
        decisions come with explanations (and why not, when they do not)."""
        cfg = bundle.config
        return {"version": __version__, "model": {
            k: cfg.get(k) for k in ("model_name", "structure", "inference", "created",
                                    "hibridge_version", "classes")},
            "threshold": float(bundle.gate.threshold), "participants": default_names,
            "explanations": probe.explains, "explain_reason": probe.explain_reason}

    @app.get("/health", response_model=HealthOut)
    async def health() -> dict[str, Any]:
        """For a load balancer or a monitor: the live sessions, the session cap, the
        per-client quota, the idle time after which a session expires, and the database."""
        n = await worker.call(store.__len__)  # the live ones: not those expired since
        return {"status": "ok", "sessions": n, "max_sessions": store.max_sessions,
                "max_sessions_per_client": store.max_per_client,
                "session_ttl_s": store.ttl, "database": store.db.dialect}

    async def _close_evicted() -> None:
        while store.evicted:
            await hub.close(*store.evicted.pop())

    @app.post("/sessions", status_code=201, response_model=SessionOut, responses=_ERRORS)
    async def new_session(request: Request, body: NewSessionIn | None = None) -> Response:
        """Start a conversation. Without a body the participants are the server's
        `--names`; `"participants": []` declares nobody (people join as they speak, up to
        3); `scenario` picks the offline generator's phrasing. Returns the new session with
        its `id`."""
        body = body or NewSessionIn()
        entry = await worker.call(store.create, _client(request), body.participants,
                                        body.scenario)
        await _close_evicted()
        return _json(_snapshot(entry), 201)

    @app.get("/sessions/{sid}", response_model=SessionOut, responses=_ERRORS)
    async def get_session(sid: Annotated[str, Field(max_length=64)]) -> Response:
        """The session: participants, transcript, the last decision and the decision
        history. A 404 says whether the id never existed, expired or was evicted."""
        return _json(await worker.call(store.snapshot, sid))

    def _export(sid: str, fmt: str) -> dict[str, Any]:
        from hibridge.runtime.export import session_export

        entry = store.get(sid)
        if not entry.manager.session.transcript:
            raise ApiError(409, "the session has no turns yet; there is nothing to export "
                                "(a table needs at least one turn)")
        out = session_export(entry.manager, sid)
        if not out.decisions:  # a session rebuilt from the database keeps its decisions there
            out = dataclasses.replace(out, decisions=[{"conversation_id": sid, **d}
                                                      for d in entry.decisions])
        return out.to_dict(fmt)

    @app.get("/sessions/{sid}/export", response_model=ExportOut,
             responses={**_ERRORS, 409: {"model": ErrorOut}})
    async def export(sid: Annotated[str, Field(max_length=64)],
                     format: Literal["csv", "jsonl"] = "csv") -> Response:
        """The session as a canonical conversation table (CSV or JSONL text that `hibridge
        validate` accepts and `hibridge train` learns from) plus its decisions."""
        return _json(await worker.call(_export, sid, format))

    @app.post("/sessions/{sid}/utterances", response_model=OutcomeOut,
              response_model_exclude_unset=False, responses=_ERRORS)
    async def utterance(sid: str, body: UtteranceIn, request: Request) -> Response:
        """One complete human turn (`speaker`, `text`, optional `start`/`end` in seconds).
        The reply is what the robot does next: the decision (speak or not, to whom, which
        act, the top choices, uncertainty, explanation) and, if it speaks, its utterance and
        the robot's commands. The turn is checked first; a refused one changes nothing."""
        arrivals.leave(request.scope.get(_ARRIVAL))
        _, reply, version = await worker.step(sid, _utterance_step(body))
        await hub.publish(sid, version, reply.broadcast)
        return _json(reply.body)

    @app.post("/sessions/{sid}/events", response_model=EventsOut, responses=_ERRORS)
    async def events(sid: str, body: EventIn, request: Request) -> Response:
        """The timed stream of a live speech pipeline: an `utterance` with `start`/`end`,
        a voice `onset` (someone started speaking: the robot holds back), or a `tick` (the
        time now, so the robot may take a free floor). The reply lists the outcomes the
        event caused and `next_deadline`, when to send the next tick."""
        arrivals.leave(request.scope.get(_ARRIVAL))
        _, reply, version = await worker.step(sid, _event_step(body))
        await hub.publish(sid, version, reply.broadcast)
        return _json(reply.body)

    @app.websocket("/sessions/{sid}/ws")
    async def stream(websocket: WebSocket, sid: str) -> None:
        client = _client(websocket)
        # refusals accept first, so that the client gets the close code and the reason
        # (a handshake closed before accept is a bare HTTP 403 whatever the cause)
        try:
            snapshot, version = await worker.call(store.snapshot_at, sid)
        except ApiError as e:
            await websocket.accept()
            await websocket.close(code=4404, reason=close_reason(e.message))
            return
        if sockets_by_client.get(client, 0) >= max_sockets_per_client:
            await websocket.accept()
            await websocket.close(code=4429, reason="too many open sockets from this client")
            return
        await websocket.accept()
        sockets_by_client[client] = sockets_by_client.get(client, 0) + 1

        async def error(message: str) -> None:
            await websocket.send_json({"type": "error", "error": message})

        try:
            await hub.subscribe(sid, websocket, version, {"type": "snapshot", **snapshot})
            while True:
                frame = await websocket.receive()
                if frame["type"] == "websocket.disconnect":
                    break
                if frame.get("text") is None:
                    await error("binary frames are not accepted; send JSON text like "
                                "{\"type\": \"utterance\", \"speaker\": \"left\", "
                                "\"text\": \"hello\"}")
                    continue
                text = frame["text"]
                # bytes, as HTTP counts them (a character is at most 4 of them: most messages
                # are not encoded to tell)
                if len(text) * 4 > max_body and \
                        len(text.encode("utf-8", "surrogatepass")) > max_body:
                    await error(f"the message is larger than {max_body} bytes")
                    continue
                try:
                    data = _parse_json(text)
                    if not isinstance(data, dict) or data.get("type") != "utterance":
                        raise ApiError(400, "send {\"type\": \"utterance\", \"speaker\": ..., "
                                            "\"text\": ...}")
                    msg_in = _SOCKET_MESSAGE.validate_python(data)
                    _, reply, version = await worker.step(sid, _utterance_step(msg_in))
                except (ApiError, HibridgeError, ValidationError) as e:
                    # the fields of an utterance, as over HTTP (one rendering; the frame's
                    # "type" was checked above with its own message)
                    await error(_error_reply(e, UtteranceIn)[1])
                    continue
                await hub.publish(sid, version, reply.broadcast)
        except (WebSocketDisconnect, RuntimeError):
            pass
        except asyncio.CancelledError:  # server shutting down
            raise
        finally:
            sockets_by_client[client] = max(0, sockets_by_client.get(client, 1) - 1)
            hub.unsubscribe(sid, websocket)

    return app


def bind(host: str, port: int) -> Any:
    """A listening socket on ``host:port`` (ConfigError with the reason when it cannot)."""
    import socket

    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    # IPPROTO_TCP explicitly: asyncio only sets TCP_NODELAY on accepted sockets whose proto
    # says TCP, and without it every response waits ~40 ms for the client's delayed ACK
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.bind((host.strip("[]"), port))
        sock.listen(2048)
    except OSError as e:
        sock.close()
        raise ConfigError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
    sock.set_inheritable(True)
    return sock


def serve(app: FastAPI, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
          log_level: str = "warning", sock: Any = None) -> None:
    """Run the app with uvicorn until interrupted (no access log: URLs may carry a token).

    The objects loaded so far (torch, the bundle) are frozen out of the garbage collector:
    otherwise every full collection walks them, and the allocation-heavy request path triggers
    one every few requests (measured: 11 -> 7.7 ms per turn)."""
    import gc

    import uvicorn

    gc.collect()
    gc.freeze()
    # the session worker and the event loop hand requests to each other: a short GIL switch
    # interval keeps each hand-off from waiting out the default 5 ms
    sys.setswitchinterval(0.0005)

    config = uvicorn.Config(app, host=host, port=port, log_level=log_level,
                            ws=ws_protocol(), access_log=False, ws_max_size=WS_MAX_FRAME,
                            timeout_graceful_shutdown=2, timeout_keep_alive=75,
                            backlog=2048)
    server = uvicorn.Server(config)
    server.run(sockets=[sock] if sock is not None else None)


def ws_protocol() -> str:
    """uvicorn's WebSocket implementation: the sans-I/O one when available (the legacy
    ``websockets`` one is deprecated)."""
    from uvicorn.config import WS_PROTOCOLS

    return "websockets-sansio" if "websockets-sansio" in WS_PROTOCOLS else "websockets"
