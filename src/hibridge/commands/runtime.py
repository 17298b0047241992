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


def _once(reason: str, what: str, announced: set[str] | None) -> str:
    """The full fallback reason the first time ``what`` falls back, then a short tag (the
    LLM client's circuit breaker makes every later turn fall back at once)."""
    if announced is None:
        return reason
    if what in announced:
        return f"{what}: LLM unavailable, fallback used"
    announced.add(what)
    return reason


def _render(out: Any, console_: Any, announced: set[str] | None = None) -> None:
    d = out.decision
    if out.human is not None:
        h = out.human
        why = out.perceived.fallback_reason if out.perceived else None
        note = escape(_once(why, "perception", announced)) if why else ""
        console_.print(f"  [dim]perceived:[/] {escape(h.dialogue_act)} -> "
                       f"{escape(h.addressee or '?')}"
                       + (f" [yellow]({note})[/]" if note else ""))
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
            note = escape(_once(r.fallback_reason, "generation", announced))
            console_.print(f"    [yellow]{note}[/]")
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
    bundle: Path | None = typer.Argument(None, metavar="BUNDLE", show_default=False,
                                         help="Trained bundle directory (hibridge train; "
                                         "default: the latest under models/)."),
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
    from hibridge.commands._bundles import resolve_bundle
    from hibridge.models.bundle import load_bundle
    from hibridge.runtime.manager import DialogueManager
    from hibridge.runtime.robots import RecordingRobot
    from hibridge.runtime.session import Session

    bundle = resolve_bundle(bundle)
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
    announced: set[str] = set()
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
            _render(out, console, announced)
    if n_errors and not interactive:
        raise typer.Exit(1)


def serve_cmd(
    bundle: Path | None = typer.Argument(None, metavar="BUNDLE", show_default=False,
                                         help="Trained bundle directory (hibridge train; "
                                         "default: the latest under models/)."),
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
) -> None:
    """Serve a bundle over HTTP + WebSocket, with a live browser page at /.

    Endpoints: GET / (page), GET /version, GET /health, POST /sessions, GET /sessions/{id},
    POST /sessions/{id}/utterances (a complete turn), POST /sessions/{id}/events (live
    speech-to-text with timestamps: the 2 s end-of-turn and 3 s robot-floor windows decide
    when the robot decides), WS /sessions/{id}/ws. Without --robot-url the robot's
    commands (gaze, gesture, light, speech) are returned in each response instead of sent.
    """
    from hibridge.commands._bundles import resolve_bundle
    from hibridge.models.bundle import load_bundle
    from hibridge.runtime.robots import HTTPRobot
    from hibridge.runtime.server import create_app, serve

    bundle = resolve_bundle(bundle)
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

    app = create_app(b, names=_names(names), scenario=scenario, perception=make_perception,
                     generator=make_generator, robot=robot_factory)
    _check_bind(host, port)
    err_console.print(f"hibridge serving {escape(str(b.config.get('model_name')))} on "
                      f"http://{host}:{port}/ (Ctrl+C to stop)")
    serve(app, host=host, port=port)


def _check_bind(host: str, port: int) -> None:
    """Bind (and release) host:port first, so "serving on ..." is printed only when the
    server can listen there; a taken port or unknown host is one clear error."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ConfigError(f"--host {host}: cannot resolve it ({e.strerror})") from None
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(addr)
        except OSError as e:
            raise ConfigError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None


def register(app: typer.Typer) -> None:
    from hibridge.commands._console import help_text

    app.command("shell", help=help_text(shell_cmd))(shell_cmd)
    app.command("serve", help=help_text(serve_cmd))(serve_cmd)
