"""Typed errors. Library code raises these; the CLI renders them without a traceback."""

from __future__ import annotations

from dataclasses import dataclass


class HibridgeError(Exception):
    """Base class of every error hibridge raises for a user mistake or bad input."""


@dataclass(frozen=True)
class Problem:
    """One problem in an input file, reported as ``file:line: message``."""

    file: str
    line: int | None
    message: str

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.message}"


def error_message(e: BaseException) -> str:
    """The ONE line a user sees for ``e``: a problem that names no file (``<input>``, a
    ``DataError`` made from a string) is shown without that placeholder, and a ``DataError``
    with several problems as its first one and how many more, with the command that lists
    them all when there is one (``listed_by``: ``hibridge validate`` for a conversation
    table), else the next problem (no command checks a dialogue-act table or a folds file)."""
    if isinstance(e, DataError) and len(e.problems) > 1:
        first = e.problems[0]
        more = len(e.problems) - 1
        s = "s" if more > 1 else ""
        if e.listed_by is not None:
            text = f"{first} (and {more} more problem{s}; `{e.listed_by}` lists them all)"
        else:
            text = f"{first} (and {more} more problem{s}; the next: {e.problems[1]})"
    else:
        text = str(e)
    return text[len("<input>: "):] if text.startswith("<input>: ") else text


class DataError(HibridgeError, ValueError):
    """Invalid input data; carries every problem found, not just the first.

    Also a ``ValueError``: bad input to an estimator raises ``ValueError`` by scikit-learn's
    conventions (what its ``check_estimator`` and callers that catch ``ValueError`` expect).
    ``HibridgeError`` comes first in the MRO, so handlers looked up by class (the CLI's, the
    server's) still treat it as a hibridge error.

    ``listed_by``: the command that lists every problem of the file (``hibridge validate
    data.csv``), given only by readers whose problems that command reports."""

    def __init__(self, problems: list[Problem] | Problem | str, *,
                 listed_by: str | None = None):
        if isinstance(problems, str):
            problems = [Problem("<input>", None, problems)]
        elif isinstance(problems, Problem):
            problems = [problems]
        self.problems: list[Problem] = list(problems)
        self.listed_by = listed_by
        shown = "\n".join(str(p) for p in self.problems[:50])
        more = len(self.problems) - 50
        if more > 0:
            shown += f"\n... and {more} more problems"
        super().__init__(shown)


class ConfigError(HibridgeError):
    """A bad hyperparameter file, option or setting."""


class HyperparameterError(ConfigError, ValueError):
    """A hyperparameter with a bad value (``max_epochs=-3``, ``lr=nan``, ``seed="x"``). Also a
    ``ValueError``, as scikit-learn's convention has it for a bad parameter at ``fit``; other
    settings (options, files) stay plain ConfigErrors."""


class RunMismatchError(ConfigError):
    """A results directory holds a run made with other settings (or other hyperparameters):
    resuming would mix two protocols."""


class BundleError(HibridgeError):
    """A model bundle that is missing, tampered with, truncated or foreign."""


class BundleDamagedError(BundleError):
    """A file of a saved model that is missing or no longer matches its recorded checksum
    (edited or truncated). ``load_bundle`` adds what to do about it to the message."""


class ServiceError(HibridgeError):
    """An external service (LLM endpoint, robot) failed or is not configured."""


class RobotError(ServiceError):
    """The robot (its REST API) failed or could not be reached: not the caller's fault."""


class PluginError(ServiceError):
    """A perception, generator or robot adapter of the user's own (not hibridge's) raised, or
    one of any origin returned what it may not (a wrong type, an unknown act, an addressee not
    in the conversation, an empty robot text): not the caller's fault. ``who`` names it
    ("the perception my_pkg.MyPerception"); the step it was part of is not applied."""

    def __init__(self, who: str, problem: str):
        super().__init__(f"{who} {problem}")
        self.who = who
