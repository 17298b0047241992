"""The ``hibridge`` command line (Typer). Each area registers its commands from
``hibridge.commands.<area>``; this module only assembles them and renders errors."""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import typer

from hibridge import __version__
from hibridge.commands._examples import add_examples
from hibridge.errors import HibridgeError

#: Command modules, each exposing ``register(app: typer.Typer) -> None``.
COMMAND_MODULES: tuple[str, ...] = (
    "data",        # validate, import, stats
    "simulate",    # simulate
    "features",    # features
    "models",      # train, predict
    "evaluate",    # evaluate, report
    "explain",     # surrogates, explain
    "demo",        # demo (the main job)
    "runtime",     # serve (live dialogue manager)
    "shell",       # shell (talk to a bundle in the terminal)
    "tune",        # tune (Optuna hyperparameter search)
    "replay",      # replay, train-tagger (live loop measured end to end, trainable perception)
)

app = typer.Typer(
    name="hibridge",
    help="Group-robot dialogue management: whether the robot speaks, whom it addresses and "
    "which dialogue act it performs, with uncertainty and explanations (HiBRIDGE).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"hibridge {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """hibridge command line."""


#: One line per command for `hibridge --help`'s list (each command's own --help has the whole
#: text): the list is read to find a command, and the docstrings' first paragraphs run to 5
#: lines.
SUMMARIES: dict[str, str] = {
    "validate": "Check a conversation table; list every problem as file:line: message.",
    "stats": "Count a table's conversations, turns, robot turns, speak ratio and behaviours.",
    "simulate": "Generate synthetic group-robot conversations from a built-in scenario.",
    "features": "Write the 158 features of every decision point as a table.",
    "train": "Train the speak gate and one behaviour model into a bundle directory.",
    "predict": "Predict p(speak), the behaviour distribution and its uncertainty per point.",
    "evaluate": "Run the paper's offline protocol (grouped k-fold CV, baselines, statistics).",
    "report": "Re-render report.md, table.tex and the plots of a results directory.",
    "surrogates": "Fit decision-tree surrogates to a bundle's decisions, with their fidelity.",
    "explain": "Explain one decision: whom, what and why, in words (or the paper's format).",
    "demo": "Run the whole offline pipeline on simulated data and print Table 1.",
    "serve": "Serve a bundle over HTTP + WebSocket, with a live browser page.",
    "shell": "Talk to a bundle in the terminal: type lines as `name: text`.",
    "tune": "Tune one model's hyperparameters with Optuna, on one machine or many.",
    "replay": "Replay conversations through the live session and compare with the data.",
    "train-tagger": "Train the dialogue-act and addressee tagger that --perception DIR uses.",
    "import": "Import a corpus (SPRING, AMI) into the canonical conversation table.",
}

for _name in COMMAND_MODULES:
    importlib.import_module(f"hibridge.commands.{_name}").register(app)
for _info in [*app.registered_commands, *app.registered_groups]:
    _info.short_help = SUMMARIES[str(_info.name)]  # a new command needs its line (tested)

add_examples(app)


def _error(message: str) -> None:
    from rich.markup import escape

    from hibridge.commands._console import err_console
    # soft_wrap: keep each "file:line: message" on one line (greppable, clickable).
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, markup=True,
                      soft_wrap=True)


def _interrupted(stopped: list[str]) -> int:
    """Say that the command was interrupted (Ctrl-C) or ``stopped`` (the signal noted by
    :func:`_sigterm_as_interrupt`) and return the exit code a shell gives it (130, 143)."""
    what = f"stopped ({stopped[0]})" if stopped else "interrupted"
    _error(f"{what}. Outputs are written whole or not at all; `evaluate` resumes from its "
           "finished folds when run again, and `tune --join` from the finished trials of a "
           "study kept in --storage (one in memory is gone)")
    return 143 if stopped else 130


class _Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, ``timeout``, a batch scheduler) taken as Ctrl-C is: every command's
    clean-up runs (evaluate's and tune's worker processes are stopped; killed outright, the
    parent left them running, re-parented to init)."""


@contextlib.contextmanager
def _sigterm_as_interrupt(stopped: list[str]) -> Iterator[None]:
    """In the main thread: SIGTERM raises :class:`_Terminated` (its name noted in
    ``stopped``); the handler before is back afterwards."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(_signum: int, _frame: object) -> None:
        stopped.append("SIGTERM")
        raise _Terminated

    before = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def _save_traceback(exc: BaseException) -> Path | None:
    """Write the traceback of an unexpected exception to a file in the temp dir."""
    import tempfile
    import traceback

    try:
        fd, name = tempfile.mkstemp(prefix="hibridge-crash-", suffix=".txt")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(f"hibridge {__version__}\nargv: {sys.argv!r}\n\n")
            fh.write("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
        return Path(name)
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning library errors into a message and exit code 1.

    Every failure is ONE line on stderr: a library error (``HibridgeError``) or an OS error
    (``error: <file>: <problem>``) as it is; anything unexpected as a one-line summary plus the
    path of a file holding the traceback (no user ever sees a raw traceback)."""
    from hibridge.errors import error_message
    from hibridge.outputs import os_error_message

    stopped: list[str] = []
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    # the live loop stops on SIGTERM as a service should (uvicorn shuts down cleanly and the
    # process ends of the signal, which systemd counts as a clean stop; the shell ends its
    # session): no "stopped" error, no exit 143
    live = bool(words) and words[0] in ("serve", "shell")
    try:
        with contextlib.nullcontext() if live else _sigterm_as_interrupt(stopped):
            rv = app(args=argv, standalone_mode=False, prog_name="hibridge")
    except HibridgeError as e:
        _error(error_message(e))
        return 1
    except typer.Exit as e:
        return int(e.exit_code or 0)
    except (typer.Abort, KeyboardInterrupt):  # Ctrl-C (standalone_mode=False lets it through)
        return _interrupted(stopped)
    except OSError as e:
        _error(os_error_message(e))
        return 1
    except Exception as e:  # click usage errors, then anything unexpected
        try:  # typer >= 0.20 vendors click (a separately installed click is not the same class)
            from typer._click.exceptions import ClickException
        except ImportError:
            from click import ClickException
        if isinstance(e, ClickException):  # a usage error: one line too, with where to look
            if not e.format_message().strip():  # a bare group: its help was printed
                return e.exit_code
            ctx = getattr(e, "ctx", None)
            hint = f"; see `{ctx.command_path} --help`" if ctx is not None else ""
            _error(f"{e.format_message().rstrip('.')}{hint}")
            return e.exit_code
        saved = _save_traceback(e)
        first = (str(e).strip().splitlines() or [""])[0][:300]
        where = f"; the traceback is in {saved}" if saved else ""
        _error(f"unexpected {type(e).__name__}: {first}{where} (please report it)")
        return 1
    # In non-standalone mode an explicit ``typer.Exit(code)`` comes back as the return value,
    # and so does Ctrl-C (typer turns it into 130 before it reaches the handler above)
    if rv == 130:
        return _interrupted(stopped)
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
