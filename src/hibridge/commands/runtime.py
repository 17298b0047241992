"""Live commands (Rasa-style): ``serve`` (HTTP + WebSocket service with a browser page) and the
helpers ``serve`` and ``shell`` (``hibridge.commands.shell``) share."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from hibridge.commands._console import err_console
from hibridge.errors import ConfigError
from hibridge.simulation.scenarios import SCENARIOS as SIMULATED_SCENARIOS

#: ``--scenario`` choices as the help shows them (``hibridge.runtime.generation.SCENARIOS``,
#: built the same way without importing the runtime at start-up).
SCENARIO_CHOICES = " | ".join((*SIMULATED_SCENARIOS, "generic"))

_GENERATIONS = ("templates", "llm")


def _names(names: str | None) -> list[str]:
    if not names:
        return []
    out = [n.strip() for n in names.split(",")]
    if any(not n for n in out):
        raise ConfigError(f"--names {names!r}: give comma-separated non-empty names, "
                          f"e.g. left,right")
    return out


def _llm_client(config: Path | None, what: str) -> Any:
    from hibridge.llm import LIVE_DEADLINE, LLMClient, LLMConfig

    cfg = LLMConfig.resolve(config)
    if cfg is None:
        raise ConfigError(f"--{what} llm needs an LLM endpoint: set HIBRIDGE_LLM_BASE_URL and "
                          f"HIBRIDGE_LLM_MODEL or pass --llm-config FILE")
    return LLMClient(cfg, deadline=LIVE_DEADLINE)  # the live robot cannot wait longer


def _adapters(perception: str, generation: str, scenario: str,
              llm_config: Path | None) -> tuple[Any, Any]:
    """(perception factory, generator factory) for the options."""
    from hibridge.runtime.generation import SCENARIOS, LLMGenerator, TemplateGenerator
    from hibridge.runtime.plugins import adapter_factory, is_adapter_spec

    own = is_adapter_spec(generation)
    if generation not in _GENERATIONS and not own:
        raise ConfigError(f"--generation {generation!r}: choose one of "
                          f"{', '.join(_GENERATIONS)} or a generator of your own as "
                          "module:Class")
    if scenario not in SCENARIOS:
        raise ConfigError(f"--scenario {scenario!r}: choose one of {', '.join(SCENARIOS)}")
    if own:  # imported and made once now: a typo fails at start-up, not at the first turn
        own_generator = adapter_factory(generation, "--generation", "generate", (scenario,))
    from hibridge.runtime.perception import perception_factory

    client = None
    if "llm" in (perception, generation):
        client = _llm_client(llm_config, "perception" if perception == "llm" else "generation")
    # rules | llm | a tagger directory (hibridge train-tagger)
    make_perception = perception_factory(perception, lambda: client)

    def make_generator(s: str) -> Any:
        if own:
            return own_generator(s)
        return LLMGenerator(client, TemplateGenerator(s)) if generation == "llm" \
            else TemplateGenerator(s)

    return make_perception, make_generator


def _robot_factory(spec: str | None) -> Any:
    """``--robot-adapter module:Class``: a factory of the user's robot adapter, called with
    each session's participants (None without the option)."""
    if spec is None:
        return None
    from hibridge.runtime.plugins import adapter_factory

    return adapter_factory(spec, "--robot-adapter", ("say", "look_at", "gesture", "set_light"),
                           probe=None)


def _positions(positions: str | None) -> dict[str, float]:
    """``--positions left=30,right=-30`` as name -> finite yaw in degrees."""
    import math

    yaw: dict[str, float] = {}
    for item in (positions or "").split(","):
        if not item.strip():
            continue
        name, sep, value = item.partition("=")
        try:
            yaw[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise ConfigError(f"--positions {positions!r}: expected name=degrees pairs, "
                              f"e.g. left=30,right=-30")
        if not math.isfinite(yaw[name.strip()]):
            raise ConfigError(f"--positions {positions!r}: {item.strip()!r} is not a finite "
                              f"number of degrees, e.g. left=30,right=-30")
    return yaw


def _robot_name(bundle: Any) -> str:
    return str((bundle.config.get("training_data") or {}).get("robot") or "robot")


def serve_cmd(
    bundle: Path | None = typer.Argument(None, metavar="BUNDLE", show_default=False,
                                         help="Trained bundle directory (hibridge train; "
                                         "default: the latest under models/)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on."),
    port: int = typer.Option(5005, "--port", min=1, max=65535, help="TCP port."),
    names: str | None = typer.Option(None, "--names", help="Default participants of new "
                                     "sessions, e.g. left,right."),
    perception: str = typer.Option("rules", "--perception", help="rules | llm | TAGGER_DIR "
                                   "(hibridge train-tagger) | MODULE:CLASS (your own)."),
    generation: str = typer.Option("templates", "--generation", help="templates | llm | "
                                   "MODULE:CLASS (your own, made with the scenario name)."),
    scenario: str = typer.Option("generic", "--scenario",
                                 help=f"{SCENARIO_CHOICES}."),
    llm_config: Path | None = typer.Option(None, "--llm-config", help="LLM endpoint file."),
    robot_url: str | None = typer.Option(None, "--robot-url", help="Drive a real robot: its "
                                         "REST base URL (e.g. http://192.168.1.20 for Misty)."),
    robot_dialect: str = typer.Option("misty", "--robot-dialect",
                                      help="Robot payload format: misty | hibridge."),
    robot: str | None = typer.Option(None, "--robot-adapter", help="A robot adapter of "
                                     "your own, MODULE:CLASS, made per session with its "
                                     "participants."),
    positions: str | None = typer.Option(None, "--positions", help="Head yaw per participant "
                                         "for gaze, e.g. left=30,right=-30 (degrees)."),
    db: str | None = typer.Option(None, "--db", help="Session database: a SQLite file (default "
                                  "hibridge-sessions.sqlite beside the bundle, else in the "
                                  "working directory) or postgresql://user:pass@host/db, which "
                                  "several replicas can share."),
    db_sync: str = typer.Option("normal", "--db-sync", help="SQLite only: normal (a commit "
                                "survives a killed process) or full (also a power cut: one "
                                "fsync per batch of turns)."),
    token: str | None = typer.Option(None, "--token", envvar="HIBRIDGE_TOKEN",
                                     show_envvar=True, help="Require 'Authorization: Bearer "
                                     "TOKEN' on every request (needed beyond loopback). The "
                                     "page takes it as /?token=TOKEN."),
    allow_origin: str | None = typer.Option(None, "--allow-origin", help="Comma-separated "
                                            "browser origins allowed besides the server's own, "
                                            "e.g. https://lab.example."),
    max_sessions: int = typer.Option(256, "--max-sessions", min=1, help="Live sessions kept; "
                                     "past it the least recently used one is evicted."),
    max_sessions_per_client: int = typer.Option(64, "--max-sessions-per-client", min=1,
                                                help="Sessions one client address may hold."),
    session_ttl: float = typer.Option(3600.0, "--session-ttl", min=1.0, help="Seconds after "
                                      "which an idle session expires."),
) -> None:
    """Serve a bundle over HTTP + WebSocket, with a live browser page at /.

    Sessions are durable: every acknowledged turn is in the --db database before the reply,
    and a restart (or another replica on the same PostgreSQL database) continues them. Loopback
    only unless a --token is given.

    Endpoints: GET / (page), GET /version, GET /health, POST /sessions, GET /sessions/{id},
    POST /sessions/{id}/utterances (a complete turn), POST /sessions/{id}/events (live
    speech-to-text with timestamps: the 2 s end-of-turn and 3 s robot-floor windows decide
    when the robot decides), WS /sessions/{id}/ws. Without --robot-url the robot's
    commands (gaze, gesture, light, speech) are returned in each response instead of sent.
    """
    from hibridge.commands._bundles import resolve_bundle
    from hibridge.models.bundle import load_bundle
    from hibridge.runtime.robots import HTTPRobot
    from hibridge.runtime.server import bind, check_exposure, create_app, loopback_hosts, serve
    from hibridge.runtime.store import SessionDB, database_url

    bundle = resolve_bundle(bundle)
    b = load_bundle(bundle)
    make_perception, make_generator = _adapters(perception, generation, scenario, llm_config)
    yaw = _positions(positions)
    if robot and robot_url:
        raise ConfigError("--robot-adapter and --robot-url both say which robot to drive; "
                          "give one")
    robot_factory = _robot_factory(robot)
    if robot_url:
        # validate the options now, not at the first robot turn
        HTTPRobot(robot_url, dialect=robot_dialect, positions=yaw).close()

        def robot_factory(participants: Any) -> Any:
            return HTTPRobot(robot_url, dialect=robot_dialect, positions=yaw,
                             participants=participants)

    check_exposure(host, token)
    origins = [o.strip() for o in (allow_origin or "").split(",") if o.strip()]
    session_db = SessionDB(database_url(db, bundle), sqlite_sync=db_sync)
    app = create_app(b, names=_names(names), scenario=scenario, perception=make_perception,
                     generator=make_generator, robot=robot_factory, db=session_db,
                     token=token or None, allow_origins=origins,
                     # without a token, only this machine's names reach it (DNS rebinding)
                     hosts=None if token else loopback_hosts(host, origins),
                     max_sessions=max_sessions, max_sessions_per_client=max_sessions_per_client,
                     session_ttl=session_ttl,
                     # the steps run on one FIFO thread unless LLM / robot calls block on I/O
                     workers=1 if (perception, generation, robot_url, robot) == (
                         "rules", "templates", None, None) else 8)
    sock = bind(host, port)  # fails here, before anything claims to be serving
    shown = f"[{host}]" if ":" in host else host
    err_console.print(f"hibridge serving {escape(str(b.config.get('model_name')))} on "
                      f"http://{shown}:{port}/{'?token=…' if token else ''} (Ctrl+C to stop); "
                      f"sessions in {escape(session_db.describe())}", highlight=False)
    if app.state.explain_detail:
        err_console.print(f"[dim]no explanations: {escape(app.state.explain_detail)}[/]",
                          highlight=False)
    try:
        serve(app, host=host, port=port, sock=sock)
    finally:
        sock.close()
        session_db.close()


def register(app: typer.Typer) -> None:
    from hibridge.commands._console import help_text

    app.command("serve", help=help_text(serve_cmd))(serve_cmd)
