"""Live commands (Rasa-style): ``shell`` (talk to a bundle in the terminal, or script it through
stdin) and ``serve`` (HTTP + WebSocket service with a browser page)."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from hibridge.commands._console import console, err_console
from hibridge.errors import ConfigError, HibridgeError

_PERCEPTIONS = ("rules", "llm")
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
    from hibridge.llm import LLMClient, LLMConfig

    cfg = LLMConfig.resolve(config)
    if cfg is None:
        raise ConfigError(f"--{what} llm needs an LLM endpoint: set HIBRIDGE_LLM_BASE_URL and "
                          f"HIBRIDGE_LLM_MODEL or pass --llm-config FILE")
    return LLMClient(cfg)


def _adapters(perception: str, generation: str, scenario: str,
              llm_config: Path | None) -> tuple[Any, Any]:
    """(perception factory, generator factory) for the options."""
    from hibridge.runtime.generation import SCENARIOS, LLMGenerator, TemplateGenerator
    from hibridge.runtime.perception import LLMPerception, RuleBasedPerception

    if perception not in _PERCEPTIONS:
        raise ConfigError(f"--perception {perception!r}: choose one of {', '.join(_PERCEPTIONS)}")
    if generation not in _GENERATIONS:
        raise ConfigError(f"--generation {generation!r}: choose one of "
                          f"{', '.join(_GENERATIONS)}")
    if scenario not in SCENARIOS:
        raise ConfigError(f"--scenario {scenario!r}: choose one of {', '.join(SCENARIOS)}")
    client = None
    if "llm" in (perception, generation):
        client = _llm_client(llm_config, "perception" if perception == "llm" else "generation")

    def make_perception() -> Any:
        return LLMPerception(client) if perception == "llm" else RuleBasedPerception()

    def make_generator(s: str) -> Any:
        return LLMGenerator(client, TemplateGenerator(s)) if generation == "llm" \
            else TemplateGenerator(s)

    return make_perception, make_generator


def _robot_name(bundle: Any) -> str:
    return str((bundle.config.get("training_data") or {}).get("robot") or "robot")


def _render(out: Any, console_: Any) -> None:
    d = out.decision
    if out.human is not None:
        h = out.human
        console_.print(f"  [dim]perceived:[/] {escape(h.dialogue_act)} -> "
                       f"{escape(h.addressee or '?')}"
                       + (f" [yellow]({escape(out.perceived.fallback_reason)})[/]"
                          if out.perceived and out.perceived.fallback_reason else ""))
    if d is None:
        return
    verdict = "[bold green]speak[/]" if d.speak else "[dim]stay silent[/]"
    console_.print(f"  p(speak) = {d.p_speak:.3f} (threshold {d.threshold:.2f}) -> {verdict}"
                   f"   [dim]{d.latency_ms:.1f} ms[/]")
    for cls, p in d.top:
        width = int(round(p * 30))
        console_.print(f"    {escape(cls):<24} {'█' * width:<30} {p:6.1%}")
    console_.print(f"    [dim]entropy {d.entropy:.3f} nats, mutual information "
                   f"{d.mutual_information:.3f} nats[/]")
    if d.speak and out.robot is not None:
        r = out.robot
        console_.print(f"  [bold red]{escape(r.turn.speaker)}[/] -> {escape(r.turn.addressee)}"
                       f" [{escape(d.leaf)}]: {escape(r.turn.text)}")
        if d.addressee_class == "INDIVIDUAL":
            console_.print(f"    [dim]addressee {escape(d.addressee)}: "
                           f"{escape(d.addressee_reason)}[/]")
        if r.fallback_reason:
            console_.print(f"    [yellow]{escape(r.fallback_reason)}[/]")
    if d.explanation:
        console_.print("  [dim]" + escape(d.explanation["text"]).replace("\n", "\n  ") + "[/]")


def _lines(interactive: bool) -> Iterator[str]:
    """Typed lines with a prompt on a terminal, else stdin as it comes."""
    if not interactive:
        yield from sys.stdin
        return
    while True:
        try:
            yield console.input("[bold]> [/]")
        except (EOFError, KeyboardInterrupt):
            return


def shell_cmd(
    bundle: Path = typer.Argument(..., help="Trained bundle directory (hibridge train)."),
    names: str | None = typer.Option(None, "--names", help="Participants in order, e.g. "
                                     "left,right (others join as they speak, up to 3)."),
    perception: str = typer.Option("rules", "--perception", help="How dialogue act and "
                                   "addressee of a typed line are inferred: rules | llm."),
    generation: str = typer.Option("templates", "--generation", help="How the robot's "
                                   "utterance is written: templates | llm."),
    scenario: str = typer.Option("generic", "--scenario", help="Template / prompt context: "
                                 "mall | clinic | moderator | generic."),
    llm_config: Path | None = typer.Option(None, "--llm-config", help="YAML/JSON LLM endpoint "
                                           "file (else HIBRIDGE_LLM_* variables)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per decision "
                                 "(for scripts)."),
    explain: bool = typer.Option(True, "--explain/--no-explain", help="Show explanations when "
                                 "the bundle has surrogate trees."),
) -> None:
    """Talk to a bundle: type lines as `name: text`, e.g. `left: where is the pharmacy?`.

    Each line is one finished turn of that participant: its dialogue act and addressee are
    inferred, the speak gate decides whether the robot talks, and if so the behaviour model
    picks act and addressee and the robot answers. Reads stdin, so it also works in scripts
    (`printf 'left: hello\\n' | hibridge shell BUNDLE --json`). `/quit` ends; `/state` prints
    the transcript as JSON.
    """
    from hibridge.models.bundle import load_bundle
    from hibridge.runtime.manager import DialogueManager
    from hibridge.runtime.robots import RecordingRobot
    from hibridge.runtime.session import Session

    b = load_bundle(bundle)
    make_perception, make_generator = _adapters(perception, generation, scenario, llm_config)
    session = Session(b, _names(names), robot=_robot_name(b), explain="auto" if explain
                      else False)
    manager = DialogueManager(session, perception=make_perception(),
                              generator=make_generator(scenario), robot=RecordingRobot(),
                              scenario=scenario)
    interactive = sys.stdin.isatty() and not as_json
    if interactive:
        people = ", ".join(session.humans) or "anyone (up to 3 people)"
        console.print(f"[bold]hibridge shell[/] — {escape(str(b.config.get('model_name')))}; "
                      f"participants: {escape(people)}. Type `name: text`, /quit to end.")
        if session.explain_reason and explain:
            console.print(f"[dim]{escape(session.explain_reason)}[/]")
    n_errors = 0
    for lineno, raw in enumerate(_lines(interactive), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line in ("/quit", "/exit"):
            break
        if line == "/state":
            console.print_json(json.dumps(manager.to_dict()))
            continue
        speaker, sep, text = line.partition(":")
        if not sep or not speaker.strip() or not text.strip():
            err_console.print(f"[red]line {lineno}:[/] expected `name: text`, got "
                              f"{escape(line)!r}", highlight=False)
            n_errors += 1
            continue
        try:
            out = manager.handle_utterance(speaker.strip(), text.strip())
        except HibridgeError as e:
            err_console.print(f"[red]line {lineno}:[/] {escape(str(e))}", highlight=False)
            n_errors += 1
            continue
        if as_json:
            sys.stdout.write(json.dumps(out.to_dict()) + "\n")
            sys.stdout.flush()
        else:
            _render(out, console)
    if n_errors and not interactive:
        raise typer.Exit(1)


def serve_cmd(
    bundle: Path = typer.Argument(..., help="Trained bundle directory (hibridge train)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on."),
    port: int = typer.Option(5005, "--port", min=1, max=65535, help="TCP port."),
    names: str | None = typer.Option(None, "--names", help="Default participants of new "
                                     "sessions, e.g. left,right."),
    perception: str = typer.Option("rules", "--perception", help="rules | llm."),
    generation: str = typer.Option("templates", "--generation", help="templates | llm."),
    scenario: str = typer.Option("generic", "--scenario",
                                 help="mall | clinic | moderator | generic."),
    llm_config: Path | None = typer.Option(None, "--llm-config", help="LLM endpoint file."),
    robot_url: str | None = typer.Option(None, "--robot-url", help="Drive a real robot: its "
                                         "REST base URL (e.g. http://192.168.1.20 for Misty)."),
    robot_dialect: str = typer.Option("misty", "--robot-dialect",
                                      help="Robot payload format: misty | hibridge."),
    positions: str | None = typer.Option(None, "--positions", help="Head yaw per participant "
                                         "for gaze, e.g. left=30,right=-30 (degrees)."),
    db: str | None = typer.Option(None, "--db", help="Session database: a SQLite file (default "
                                  "hibridge-sessions.sqlite beside the bundle, else in the "
                                  "working directory) or postgresql://user:pass@host/db, which "
                                  "several replicas can share."),
    db_sync: str = typer.Option("normal", "--db-sync", help="SQLite only: normal (a commit "
                                "survives a killed process) or full (also a power cut: an "
                                "fsync per turn)."),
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
    from hibridge.models.bundle import load_bundle
    from hibridge.runtime.robots import HTTPRobot
    from hibridge.runtime.server import bind, check_exposure, create_app, serve
    from hibridge.runtime.store import SessionDB, database_url

    b = load_bundle(bundle)
    make_perception, make_generator = _adapters(perception, generation, scenario, llm_config)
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
    robot_factory = None
    if robot_url:
        HTTPRobot(robot_url, dialect=robot_dialect).close()  # validate the options now

        def robot_factory(participants: Any) -> Any:
            return HTTPRobot(robot_url, dialect=robot_dialect, positions=yaw,
                             participants=participants)

    check_exposure(host, token)
    session_db = SessionDB(database_url(db, bundle), sqlite_sync=db_sync)
    app = create_app(b, names=_names(names), scenario=scenario, perception=make_perception,
                     generator=make_generator, robot=robot_factory, db=session_db,
                     token=token or None,
                     allow_origins=[o.strip() for o in (allow_origin or "").split(",")
                                    if o.strip()],
                     max_sessions=max_sessions, max_sessions_per_client=max_sessions_per_client,
                     session_ttl=session_ttl,
                     # the steps run on one FIFO thread unless LLM / robot calls block on I/O
                     workers=1 if (perception, generation, robot_url) == ("rules", "templates",
                                                                         None) else 8)
    sock = bind(host, port)  # fails here, before anything claims to be serving
    shown = f"[{host}]" if ":" in host else host
    err_console.print(f"hibridge serving {escape(str(b.config.get('model_name')))} on "
                      f"http://{shown}:{port}/{'?token=…' if token else ''} (Ctrl+C to stop); "
                      f"sessions in {escape(session_db.describe())}", highlight=False)
    try:
        serve(app, host=host, port=port, sock=sock)
    finally:
        sock.close()
        session_db.close()


def register(app: typer.Typer) -> None:
    from hibridge.commands._console import help_text

    app.command("shell", help=help_text(shell_cmd))(shell_cmd)
    app.command("serve", help=help_text(serve_cmd))(serve_cmd)
