"""``hibridge shell``: talk to a bundle in the terminal (line editing and history through
readline), or script it through stdin; ``/help`` lists the slash commands."""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from hibridge._text import unicode_problem
from hibridge.commands._console import console, err_console
from hibridge.commands.runtime import SCENARIO_CHOICES
from hibridge.errors import ConfigError, HibridgeError, error_message
from hibridge.taxonomy import JOINT_CLASSES

#: The widest built-in class name (Acknowledgement|INDIVIDUAL): the bar chart's name column.
_NAME_WIDTH = max(map(len, JOINT_CLASSES))

HELP = """\
Type one finished turn per line as `name: text`, e.g. `alice: where is the cafeteria?`.
Slash commands:
  /help           this help
  /why            the explanation of the last decision
  /undo           take back the last human turn (and the robot's reply to it)
  /state          the transcript and the last decision as JSON
  /export FILE    write the session as a canonical table FILE (.csv or .jsonl) + decisions
                  (an existing file is replaced only with /export FILE --force)
  /quit, /exit    end the session (Ctrl+D too)
Up/down arrows recall earlier lines; the history is kept in ~/.hibridge_history."""

HISTORY_FILE = Path(os.environ.get("HIBRIDGE_HISTORY", "~/.hibridge_history")).expanduser()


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
    # one column for the names, so every bar starts at the same place (a user hierarchy's
    # classes may be longer than the built-in ones)
    name_width = max(_NAME_WIDTH, *(len(c) for c, _ in d.top))
    for cls, p in d.top:
        width = int(round(p * 30))
        console_.print(f"    {escape(cls):<{name_width}} {'█' * width:<30} {p:6.1%}")
    console_.print(f"    [dim]entropy {d.entropy:.3f} nats, mutual information "
                   f"{d.mutual_information:.3f} nats[/]")
    if d.speak and out.robot is not None:
        r = out.robot
        console_.print(f"  [bold red]{escape(r.turn.speaker)}[/] -> {escape(r.turn.addressee)}"
                       f" [{escape(d.leaf)}]: {escape(r.turn.text)}")
        if d.addressee_class == "INDIVIDUAL" or r.turn.addressee != d.addressee:
            console_.print(f"    [dim]addressee {escape(_addressed(d, r))}[/]")
        if r.fallback_reason:
            note = escape(_once(r.fallback_reason, "generation", announced))
            console_.print(f"    [yellow]{note}[/]")
    if d.explanation:  # for a person; /why adds the paper's format and the paths
        text = d.explanation.get("person") or d.explanation["text"]
        console_.print("  [dim]" + escape(text).replace("\n", "\n  ") + "[/]")


def _addressed(d: Any, r: Any) -> str:
    """Whom the robot addressed and why: the decision's rule, or the generator's choice when
    it re-addressed (LLM generation may pick another listener, paper Step 7)."""
    used = r.turn.addressee
    if used == d.addressee:
        return f"{used}: {d.addressee_reason}"
    return (f"{used}: chosen by the {r.source} generation (the decision's rule gave "
            f"{d.addressee}: {d.addressee_reason})")


def why_text(manager: Any) -> str:
    """The explanation of the last decision: the surrogate explanation when the bundle has
    one, else the decision's own numbers (gate vs threshold, top behaviours, addressee rule)."""
    d = manager.session.last_decision
    if d is None:
        return "No decision yet: type a turn first."
    turns = f"{d.after_turn} turn{'' if d.after_turn == 1 else 's'}"
    lines = [f"After {turns}: p(speak) = {d.p_speak:.3f} "
             f"{'>=' if d.speak else '<'} threshold {d.threshold:.2f}, so the robot "
             f"{'spoke' if d.speak else 'stayed silent'}."]
    lines.append("Most likely behaviours: " + ", ".join(f"{c} {p:.0%}" for c, p in d.top)
                 + f" (entropy {d.entropy:.2f} nats, mutual information "
                 f"{d.mutual_information:.3f}).")
    if d.speak:
        robot = next((o.robot for o in reversed(manager.outcomes) if o.decision is d), None)
        addressed = (f"{d.addressee}: {d.addressee_reason}" if robot is None
                     else _addressed(d, robot))
        lines.append(f"It addressed {addressed}.")
    if d.explanation:  # the person's text was shown with the decision: here the experts'
        lines.append("In the paper's format (Appendix C), from the simplified rules' decision "
                     "paths:")
        lines.append(d.explanation["text"])
        if d.explanation.get("paths"):
            lines.append(d.explanation["paths"])
    elif manager.session.explain_detail:
        lines.append(f"(No surrogate explanation: {manager.session.explain_detail})")
    return "\n".join(lines)


def undo(manager: Any, history: list[Any]) -> Any:
    """The manager exactly as it was before the last human line (``history``: the
    ``Checkpoint`` taken before each line still in the session; the last one is popped):
    its turns, outcomes, turn taker, generator rotation and conversation clock."""
    from hibridge.runtime.checkpoint import rollback

    if not history:
        raise HibridgeError("nothing to undo: no human turn yet")
    return rollback(manager, history.pop())


def _setup_readline() -> Any:
    """Line editing + persistent history on a terminal (None when readline is missing)."""
    try:
        import readline
    except ImportError:  # e.g. Windows without pyreadline
        return None
    try:
        readline.read_history_file(HISTORY_FILE)
    except (FileNotFoundError, OSError):
        pass
    readline.set_history_length(1000)
    return readline


def _lines(interactive: bool) -> Iterator[str]:
    """Typed lines (readline-edited, with a prompt) on a terminal, else stdin as it comes."""
    if not interactive:
        # bytes that are not text in the input's encoding must not end the session: each line
        # is decoded on its own, keeping such bytes as surrogates for the line to be refused
        stream = getattr(sys.stdin, "buffer", None)
        if stream is None:  # a text stream (tests, an embedding program)
            yield from sys.stdin
            return
        encoding = getattr(sys.stdin, "encoding", None) or "utf-8"
        for raw in stream:
            yield raw.decode(encoding, "surrogateescape")
        return
    rl = _setup_readline()
    try:
        while True:
            try:
                yield input("> ")
            except UnicodeDecodeError as e:  # the terminal sent bytes of another encoding
                yield bytes(e.object).decode(e.encoding, "surrogateescape")
            except (EOFError, KeyboardInterrupt):
                console.print()
                return
    finally:
        if rl is not None:
            try:
                rl.write_history_file(HISTORY_FILE)
            except OSError:
                pass




def recorded_turns(table: Path) -> int | None:
    """The turns of ``table`` if it is a session recorded by ``shell --record`` (or
    ``/export``): its decisions file is beside it and every row belongs to the live session;
    else None."""
    import csv

    from hibridge.runtime.export import SESSION_ID, decisions_path

    if not (table.is_file() and decisions_path(table).is_file()):
        return None
    try:
        with table.open(encoding="utf-8", newline="") as fh:
            if table.suffix.lower() == ".csv":
                ids = [row.get("conversation_id") for row in csv.DictReader(fh)]
            else:
                ids = [json.loads(ln).get("conversation_id") for ln in fh if ln.strip()]
    except (OSError, UnicodeDecodeError, ValueError, AttributeError, csv.Error):
        return None
    return len(ids) if set(ids) == {SESSION_ID} else None


def check_record_out(record: Path, force: bool) -> None:
    """``--record FILE``: writable, a table type, and not replacing an existing file -- an
    earlier recording included -- unless ``--force``; all checked before the first turn."""
    from hibridge.outputs import check_distinct, check_output_file
    from hibridge.runtime.export import decisions_path

    if record.suffix.lower() not in (".csv", ".jsonl"):
        raise ConfigError(f"--record {record}: use a .csv or .jsonl file name")
    check_output_file(record, "session record")
    check_output_file(decisions_path(record), "decisions file")
    check_distinct([("--record", record), ("--record's decisions", decisions_path(record))])
    if force:
        return
    turns = recorded_turns(record)
    if turns is not None:  # a new session starts empty: recording would drop these turns
        raise ConfigError(f"{record}: already holds a session recorded by hibridge shell "
                          f"({turns} turn{'' if turns == 1 else 's'}); add --force to "
                          "replace it, or record to another file")
    for p in (record, decisions_path(record)):
        if p.exists():
            raise ConfigError(f"{p}: already exists and is not a session recorded by "
                              "`hibridge shell`; recording would replace it: add --force, "
                              "or choose another --record")


def export_target(arg: str) -> tuple[Path, bool]:
    """``/export FILE [--force]`` (``--force`` before or after the file name) as (file,
    force)."""
    import re

    m = re.fullmatch(r"\s*(--force(?:\s+|$))?(.*?)((?:^|\s+)--force)?\s*", arg)
    force, arg = (bool(m.group(1) or m.group(3)), m.group(2)) if m else (False, arg.strip())
    if not arg:
        raise ConfigError("/export needs a file name, e.g. /export session.csv")
    if arg.startswith("-"):
        raise ConfigError(f"/export: unknown option {arg.split()[0]!r}; the only one is "
                          "--force (/export FILE --force)")
    return Path(arg), force


def check_export_out(path: Path, force: bool, record: Path | None,
                     llm_config: Path | None = None) -> None:
    """``/export FILE``: never the --record pair or an input of the shell, and no existing
    file replaced unless the command says ``--force``; checked before anything is written."""
    from hibridge.outputs import check_output_file, same_path
    from hibridge.runtime.export import decisions_path

    ours = [path, decisions_path(path)]
    check_output_file(path, "session table")
    check_output_file(ours[1], "decisions file")
    if record is not None:
        kept = [record, decisions_path(record)]
        if any(same_path(a, b) for a in ours for b in kept):
            raise ConfigError(f"{path}: /export would write over the --record files "
                              f"({record} and {decisions_path(record)}), which already hold "
                              f"this session; export to another file")
    if llm_config is not None and any(same_path(a, llm_config) for a in ours):
        raise ConfigError(f"{path}: is the --llm-config file; writing it would destroy it: "
                          f"export to another file")
    if force:
        return
    for p in ours:
        if p.exists():
            raise ConfigError(f"{p}: already exists; /export would replace it: add --force "
                              f"(/export {path} --force) or choose another file")


def shell_cmd(
    bundle: Path | None = typer.Argument(None, metavar="BUNDLE", show_default=False,
                                         help="Trained bundle directory (hibridge train; "
                                         "default: the latest under models/)."),
    names: str | None = typer.Option(None, "--names", help="Participants in order, e.g. "
                                     "left,right (others join as they speak, up to 3)."),
    perception: str = typer.Option("rules", "--perception", help="How dialogue act and "
                                   "addressee of a typed line are inferred: rules | llm | "
                                   "TAGGER_DIR (hibridge train-tagger) | MODULE:CLASS (your "
                                   "own)."),
    generation: str = typer.Option("templates", "--generation", help="How the robot's "
                                   "utterance is written: templates | llm | MODULE:CLASS (your "
                                   "own, made with the scenario name)."),
    robot: str | None = typer.Option(None, "--robot-adapter", help="Drive a robot adapter "
                                     "of your own, MODULE:CLASS, made with the participants "
                                     "(default: the robot's commands are only shown)."),
    scenario: str = typer.Option("generic", "--scenario", help="Template / prompt context: "
                                 f"{SCENARIO_CHOICES}."),
    llm_config: Path | None = typer.Option(None, "--llm-config", help="YAML/JSON LLM endpoint "
                                           "file (else HIBRIDGE_LLM_* variables)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per decision "
                                 "(for scripts)."),
    explain: bool = typer.Option(True, "--explain/--no-explain", help="Show explanations when "
                                 "the bundle has surrogate trees."),
    record: Path | None = typer.Option(None, "--record", help="Keep the session in this "
                                       "canonical table (.csv or .jsonl, rewritten after every "
                                       "turn) + FILE-stem.decisions.jsonl, for training."),
    force: bool = typer.Option(False, "--force", help="Let --record replace an existing "
                               "file, an earlier recording included (a new session starts "
                               "empty)."),
) -> None:
    """Talk to a bundle: type lines as `name: text`, e.g. `left: where is the pharmacy?`.

    Each line is one finished turn of that participant: its dialogue act and addressee are
    inferred, the speak gate decides whether the robot talks, and if so the behaviour model
    picks act and addressee and the robot answers. Reads stdin, so it also works in scripts
    (`printf 'left: hello\\n' | hibridge shell BUNDLE --json`). On a terminal the line can
    be edited and earlier lines recalled with the arrow keys. Slash commands: /help, /why
    (explain the last decision), /undo (take back the last turn), /state (JSON),
    /export FILE [--force] (the session as a canonical table + decisions), /quit.
    """
    from hibridge.commands._bundles import resolve_bundle
    from hibridge.commands.runtime import _adapters, _names, _robot_factory, _robot_name
    from hibridge.models.bundle import load_bundle
    from hibridge.outputs import os_error_message
    from hibridge.runtime.checkpoint import Checkpoint, checkpoint
    from hibridge.runtime.export import decisions_path, export_session
    from hibridge.runtime.manager import DialogueManager
    from hibridge.runtime.robots import RecordingRobot
    from hibridge.runtime.session import Session

    if record is not None:  # before the session starts, not after its first line
        check_record_out(record, force)
    b = load_bundle(resolve_bundle(bundle))
    announced: set[str] = set()
    make_perception, make_generator = _adapters(perception, generation, scenario, llm_config)
    clock = time.perf_counter  # the session's clock; its origin survives /undo
    session = Session(b, _names(names), robot=_robot_name(b), explain="auto" if explain
                      else False, clock=clock, started_at=clock())
    make_robot = _robot_factory(robot)
    manager = DialogueManager(session, perception=make_perception(),
                              generator=make_generator(scenario),
                              robot=make_robot(session.humans) if make_robot
                              else RecordingRobot(), scenario=scenario)
    #: the manager's state before each human line still in the session (for /undo)
    history: list[Checkpoint] = []
    interactive = sys.stdin.isatty() and not as_json
    if interactive:
        people = ", ".join(session.humans) or "anyone (up to 3 people)"
        console.print(f"[bold]hibridge shell[/] — {escape(str(b.config.get('model_name')))}; "
                      f"participants: {escape(people)}. Type `name: text`; /help for "
                      f"commands, /quit to end.")
        if session.explain_detail and explain:
            console.print(f"[dim]{escape(session.explain_detail)}[/]")
    error_lines: list[int] = []

    def say(text: str) -> None:
        if as_json:
            sys.stdout.write(json.dumps({"message": text}) + "\n")
            sys.stdout.flush()
        else:
            # never broken at the console's width: messages carry file paths
            console.print(escape(text), highlight=False, soft_wrap=True)

    def fail(lineno: int, message: str) -> None:
        err_console.print(f"[red]line {lineno}:[/] {escape(message)}", highlight=False,
                          soft_wrap=True)
        if lineno not in error_lines:
            error_lines.append(lineno)

    def keep_record(lineno: int) -> None:
        """Rewrite the --record pair to equal the session (removed when it has no turns)."""
        if record is None:
            return
        try:
            if manager.session.n_turns:
                export_session(manager, record, checked=True)  # check_record_out
            else:
                for p in (record, decisions_path(record)):
                    p.unlink(missing_ok=True)
        except HibridgeError as e:
            fail(lineno, f"--record not updated: {error_message(e)}")
        except OSError as e:
            fail(lineno, f"--record not updated: {os_error_message(e)}")

    def export(arg: str) -> None:
        path, force_it = export_target(arg)
        check_export_out(path, force_it, record, llm_config)
        exp = export_session(manager, path, checked=True)  # check_export_out
        say(f"wrote {path} ({len(exp.dataset.conversations[0].turns)} turns) and "
            f"{decisions_path(path)} ({len(exp.decisions)} decisions)")

    for lineno, raw in enumerate(_lines(interactive), start=1):
        line = raw.strip()
        problem = unicode_problem(line)
        if problem is not None:  # echoing it would fail too: say where, not what
            fail(lineno, f"{problem}; the line was ignored (type it again as UTF-8 text)")
            continue
        if not line or line.startswith("#"):
            continue
        if line.startswith("/"):
            cmd, _, arg = line.partition(" ")
            arg = arg.strip()
            if cmd in ("/quit", "/exit"):
                break
            if cmd == "/help":
                say(HELP)
            elif cmd == "/state":
                if as_json:  # one object per line, like every other --json output
                    sys.stdout.write(json.dumps(manager.to_dict()) + "\n")
                    sys.stdout.flush()
                else:
                    console.print_json(json.dumps(manager.to_dict()))
            elif cmd == "/why":
                say(why_text(manager))
            elif cmd == "/undo":
                try:
                    manager = undo(manager, history)
                except HibridgeError as e:
                    fail(lineno, error_message(e))
                    continue
                say(f"undone; {manager.session.n_turns} turns remain")
                keep_record(lineno)
            elif cmd == "/export":
                try:
                    export(arg)
                except HibridgeError as e:
                    fail(lineno, error_message(e))
                except OSError as e:  # a refused export never ends the session
                    fail(lineno, os_error_message(e))
            else:
                fail(lineno, f"unknown command {cmd!r}; /help lists the commands")
            continue
        speaker, sep, text = line.partition(":")
        if not sep or not speaker.strip():  # a blank text: the manager's check (all ways in)
            fail(lineno, f"expected `name: text`, got {line!r} (/help lists the commands)")
            continue
        before = checkpoint(manager)
        try:  # a refused line leaves the session as it was (DialogueManager's promise)
            out = manager.handle_utterance(speaker.strip(), text.strip())
        except HibridgeError as e:
            fail(lineno, error_message(e))
            continue
        history.append(before)
        if as_json:
            sys.stdout.write(json.dumps(out.to_dict()) + "\n")
            sys.stdout.flush()
        else:
            _render(out, console, announced)
        keep_record(lineno)
    if error_lines and not interactive:  # a script's caller learns it from the status too
        n = len(error_lines)
        err_console.print(f"{n} line{'s' if n > 1 else ''} of the script failed (line"
                          f"{'s' if n > 1 else ''} {', '.join(map(str, error_lines))}); the "
                          f"session went on without {'them' if n > 1 else 'it'}, so the exit "
                          f"status is 1", highlight=False, soft_wrap=True)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    from hibridge.commands._console import help_text

    app.command("shell", help=help_text(shell_cmd))(shell_cmd)
