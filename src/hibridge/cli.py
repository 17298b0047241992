"""The ``hibridge`` command line (Typer). Each area registers its commands from
``hibridge.commands.<area>``; this module only assembles them and renders errors."""

from __future__ import annotations

import importlib
import sys

import typer

from hibridge import __version__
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


for _name in COMMAND_MODULES:
    importlib.import_module(f"hibridge.commands.{_name}").register(app)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning library errors into a message and exit code 1."""
    try:
        rv = app(args=argv, standalone_mode=False)
    except HibridgeError as e:
        from rich.markup import escape

        from hibridge.commands._console import err_console
        # soft_wrap: keep each "file:line: message" on one line (greppable, clickable).
        err_console.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, markup=True,
                          soft_wrap=True)
        return 1
    except typer.Exit as e:
        return int(e.exit_code or 0)
    except typer.Abort:
        return 130
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # click usage errors
        try:  # typer >= 0.20 vendors click (a separately installed click is not the same class)
            from typer._click.exceptions import ClickException
        except ImportError:
            from click import ClickException
        if isinstance(e, ClickException):
            e.show()
            return e.exit_code
        raise
    # In non-standalone mode an explicit ``typer.Exit(code)`` comes back as the return value.
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
