"""HTTP + WebSocket service for live dialogue management (``hibridge serve``), Rasa-style.

Endpoints (JSON unless noted; errors are ``{"error": "..."}`` with 400 / 404 / 503):

==========================================  =====================================================
``GET  /``                                  the browser page (HTML; everything served locally)
``GET  /app.js``                            the page's script
``GET  /version``                           hibridge version + the bundle's model description
``GET  /health``                            ``{"status": "ok", "sessions": n}``
``POST /sessions``                          new session; body ``{"participants": ["left",
                                            "right"], "scenario": "mall"}`` (both optional)
``GET  /sessions/{id}``                     transcript + last decision
``POST /sessions/{id}/utterances``          a human turn ``{"speaker", "text", "start"?,
                                            "end"?}`` -> the decision and, if the robot speaks,
                                            its utterance and robot commands
``POST /sessions/{id}/events``              live speech-to-text stream, with timestamps (s):
                                            ``{"event": "utterance", "speaker", "text",
                                            "start", "end"}``, ``{"event": "onset",
                                            "speaker", "t"}`` or ``{"event": "tick", "now"}``
                                            -> ``{"outcomes": [...], "next_deadline": t}``;
                                            the 2 s / 3 s silence windows decide when the
                                            robot decides
``WS   /sessions/{id}/ws``                  streams ``{"type": "snapshot"|"outcome", ...}``;
                                            accepts ``{"type": "utterance", "speaker", "text"}``
==========================================  =====================================================

Every session has its own ``DialogueManager`` over the one loaded bundle. Model calls run in a
worker thread so the event loop keeps serving; sessions are thread-safe.
"""

from __future__ import annotations

import asyncio
import threading
import uuid
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from hibridge import __version__
from hibridge.errors import HibridgeError
from hibridge.runtime.generation import SCENARIOS, Generator, TemplateGenerator
from hibridge.runtime.manager import DialogueManager, Outcome
from hibridge.runtime.perception import Perception, RuleBasedPerception
from hibridge.runtime.robots import RecordingRobot, Robot
from hibridge.runtime.session import Session

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5005
MAX_SESSIONS = 100

PerceptionFactory = Callable[[], Perception]
GeneratorFactory = Callable[[str], Generator]
RobotFactory = Callable[[Sequence[str]], Robot]


class ApiError(Exception):
    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass
class _Entry:
    manager: DialogueManager
    sockets: set[WebSocket] = field(default_factory=set)


def _web_file(name: str) -> str:
    return resources.files("hibridge.runtime").joinpath("web", name).read_text("utf-8")


class SessionStore:
    """Live sessions by id (oldest idle session evicted past ``max_sessions``)."""

    def __init__(self, make: Callable[[list[str], str], DialogueManager],
                 max_sessions: int = MAX_SESSIONS):
        self._make = make
        self.max_sessions = max_sessions
        self._entries: OrderedDict[str, _Entry] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def create(self, participants: list[str], scenario: str) -> tuple[str, _Entry]:
        manager = self._make(participants, scenario)
        sid = uuid.uuid4().hex[:12]
        with self._lock:
            while len(self._entries) >= self.max_sessions:
                idle = next((k for k, e in self._entries.items() if not e.sockets), None)
                if idle is None:
                    raise ApiError(503, f"too many live sessions ({self.max_sessions}); "
                                        f"close some and try again")
                del self._entries[idle]
            entry = _Entry(manager)
            self._entries[sid] = entry
        return sid, entry

    def get(self, sid: str) -> _Entry:
        with self._lock:
            entry = self._entries.get(sid)
        if entry is None:
            raise ApiError(404, f"no session {sid!r}; create one with POST /sessions")
        return entry


def _participants(body: Any) -> tuple[list[str], str | None]:
    if body is None:
        return [], None
    if not isinstance(body, dict):
        raise ApiError(400, "the body must be a JSON object")
    raw = body.get("participants", [])
    if not isinstance(raw, list) or not all(isinstance(p, str) for p in raw):
        raise ApiError(400, "participants must be a list of names, e.g. [\"left\", \"right\"]")
    scenario = body.get("scenario")
    if scenario is not None and scenario not in SCENARIOS:
        raise ApiError(400, f"unknown scenario {scenario!r}; choose one of "
                            f"{', '.join(SCENARIOS)}")
    return [p.strip() for p in raw], scenario


def _utterance(body: Any) -> tuple[str, str, float | None, float | None]:
    if not isinstance(body, dict):
        raise ApiError(400, "the body must be a JSON object like "
                            "{\"speaker\": \"left\", \"text\": \"hello\"}")
    speaker, text = body.get("speaker"), body.get("text")
    if not isinstance(speaker, str) or not speaker.strip():
        raise ApiError(400, "'speaker' must be a non-empty string (who is talking)")
    if not isinstance(text, str) or not text.strip():
        raise ApiError(400, "'text' must be a non-empty string (what they said)")
    times: list[float | None] = []
    for key in ("start", "end"):
        v = body.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise ApiError(400, f"'{key}' must be a number of seconds")
        times.append(None if v is None else float(v))
    return speaker.strip(), text.strip(), times[0], times[1]


def outcome_message(out: Outcome, commands: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The JSON of one outcome as sent to HTTP and WebSocket clients."""
    msg = {"type": "outcome", **out.to_dict()}
    if commands is not None:
        msg["commands"] = commands
    return msg


def create_app(bundle: Any, *, names: Sequence[str] = (), scenario: str = "generic",
               perception: PerceptionFactory | None = None,
               generator: GeneratorFactory | None = None,
               robot: RobotFactory | None = None, max_sessions: int = MAX_SESSIONS,
               explain: bool | str = "auto") -> FastAPI:
    """The FastAPI app serving ``bundle``. Factories build per-session adapters (defaults:
    rule-based perception, templates, a RecordingRobot whose commands are returned)."""
    if scenario not in SCENARIOS:
        raise HibridgeError(f"unknown scenario {scenario!r}; choose one of "
                            f"{', '.join(SCENARIOS)}")
    default_names = list(names)

    def make(participants: list[str], scn: str | None) -> DialogueManager:
        session = Session(bundle, participants or default_names,
                          robot=str(bundle.config.get("training_data", {}).get("robot")
                                    or "robot"),
                          explain=explain)
        s = scn or scenario
        return DialogueManager(
            session,
            perception=perception() if perception else RuleBasedPerception(),
            generator=generator(s) if generator else TemplateGenerator(s),
            robot=robot(session.humans) if robot else RecordingRobot(),
            scenario=s)

    store = SessionStore(make, max_sessions)
    app = FastAPI(title="hibridge", version=__version__,
                  description="Live group-robot dialogue management (HiBRIDGE).")
    app.state.store = store
    app.state.bundle = bundle

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"error": exc.message}, status_code=exc.status)

    @app.exception_handler(HibridgeError)
    async def _lib_error(request: Request, exc: HibridgeError) -> JSONResponse:
        return JSONResponse({"error": str(exc)}, status_code=400)

    @app.get("/", response_class=HTMLResponse)
    async def index() -> HTMLResponse:
        return HTMLResponse(_web_file("index.html"))

    @app.get("/app.js")
    async def app_js() -> Response:
        return Response(_web_file("app.js"), media_type="text/javascript")

    @app.get("/version")
    async def version() -> dict[str, Any]:
        cfg = bundle.config
        return {"version": __version__, "model": {
            k: cfg.get(k) for k in ("model_name", "structure", "inference", "created",
                                    "hibridge_version", "classes")},
            "threshold": float(bundle.gate.threshold)}

    @app.get("/health")
    async def health() -> dict[str, Any]:
        return {"status": "ok", "sessions": len(store)}

    async def _json(request: Request) -> Any:
        raw = await request.body()
        if not raw.strip():
            return None
        try:
            return await request.json()
        except ValueError as e:
            raise ApiError(400, f"the body is not valid JSON ({e})") from e

    @app.post("/sessions", status_code=201)
    async def new_session(request: Request) -> dict[str, Any]:
        participants, scn = _participants(await _json(request))
        sid, entry = await run_in_threadpool(store.create, participants, scn)
        return {"id": sid, **entry.manager.to_dict()}

    @app.get("/sessions/{sid}")
    async def get_session(sid: str) -> dict[str, Any]:
        entry = store.get(sid)
        return {"id": sid, **await run_in_threadpool(entry.manager.to_dict)}

    def _handle(entry: _Entry, speaker: str, text: str, start: float | None,
                end: float | None) -> dict[str, Any]:
        m = entry.manager
        with m._lock:  # the outcome and its robot commands belong together
            out = m.handle_utterance(speaker, text, start, end)
            take = getattr(m.robot, "take", None)
            commands = [c.to_dict() for c in take()] if callable(take) else None
        return outcome_message(out, commands)

    async def _broadcast(entry: _Entry, msg: dict[str, Any]) -> None:
        dead = []
        for ws in list(entry.sockets):
            try:
                await ws.send_json(msg)
            except (RuntimeError, WebSocketDisconnect):
                dead.append(ws)
        for ws in dead:
            entry.sockets.discard(ws)

    @app.post("/sessions/{sid}/utterances")
    async def utterance(sid: str, request: Request) -> dict[str, Any]:
        entry = store.get(sid)
        speaker, text, start, end = _utterance(await _json(request))
        msg = await run_in_threadpool(_handle, entry, speaker, text, start, end)
        await _broadcast(entry, msg)
        return msg

    def _events(entry: _Entry, body: Any) -> dict[str, Any]:
        if not isinstance(body, dict):
            raise ApiError(400, "the body must be a JSON object with an 'event'")
        kind = body.get("event")

        def num(key: str) -> float:
            v = body.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ApiError(400, f"'{key}' must be a number of seconds")
            return float(v)

        m = entry.manager
        with m._lock:
            if kind == "utterance":
                speaker, text, _, _ = _utterance(body)
                outs = m.hear(speaker, text, num("start"), num("end"))
            elif kind == "onset":
                speaker = body.get("speaker")
                if not isinstance(speaker, str) or not speaker.strip():
                    raise ApiError(400, "'speaker' must be a non-empty string")
                outs = m.speech_started(speaker.strip(), num("t"))
            elif kind == "tick":
                outs = m.tick(num("now"))
            else:
                raise ApiError(400, f"unknown event {kind!r}; expected utterance, onset or "
                                    f"tick")
            take = getattr(m.robot, "take", None)
            commands = [c.to_dict() for c in take()] if callable(take) else None
            return {"outcomes": [outcome_message(o) for o in outs], "commands": commands,
                    "next_deadline": m.turn_taking.next_deadline(),
                    "state": m.turn_taking.state}

    @app.post("/sessions/{sid}/events")
    async def events(sid: str, request: Request) -> dict[str, Any]:
        entry = store.get(sid)
        result = await run_in_threadpool(_events, entry, await _json(request))
        for msg in result["outcomes"]:
            await _broadcast(entry, msg)
        return result

    @app.websocket("/sessions/{sid}/ws")
    async def stream(websocket: WebSocket, sid: str) -> None:
        try:
            entry = store.get(sid)
        except ApiError:
            await websocket.close(code=4404)
            return
        await websocket.accept()
        entry.sockets.add(websocket)
        try:
            snapshot = await run_in_threadpool(entry.manager.to_dict)
            await websocket.send_json({"type": "snapshot", "id": sid, **snapshot})
            while True:
                data = await websocket.receive_json()
                try:
                    if not isinstance(data, dict) or data.get("type") != "utterance":
                        raise ApiError(400, "send {\"type\": \"utterance\", \"speaker\": ..., "
                                            "\"text\": ...}")
                    speaker, text, start, end = _utterance(data)
                    msg = await run_in_threadpool(_handle, entry, speaker, text, start, end)
                except (ApiError, HibridgeError) as e:
                    await websocket.send_json({"type": "error",
                                               "error": getattr(e, "message", str(e))})
                    continue
                await _broadcast(entry, msg)
        except (WebSocketDisconnect, RuntimeError):
            pass
        except asyncio.CancelledError:  # server shutting down
            raise
        finally:
            entry.sockets.discard(websocket)

    return app


def serve(app: FastAPI, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
          log_level: str = "warning") -> None:
    """Run the app with uvicorn until interrupted."""
    import uvicorn

    uvicorn.run(app, host=host, port=port, log_level=log_level, ws=ws_protocol())


def ws_protocol() -> str:
    """uvicorn's WebSocket implementation: the sans-I/O one when available (the legacy
    ``websockets`` one is deprecated)."""
    from uvicorn.config import WS_PROTOCOLS

    return "websockets-sansio" if "websockets-sansio" in WS_PROTOCOLS else "websockets"
