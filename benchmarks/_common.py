"""What every benchmark script shares: the thread bound, the --help text, argument types, progress
on stderr and one ``error: ...`` line instead of a traceback.

Import it before numpy / torch (``import _common`` sorts first among the third-party imports):
it sets the BLAS / OpenMP thread variables at import, so that the libraries and every worker
process they start read one thread. A benchmark's figures go to stdout; everything that says
what it is doing goes to stderr, as plain lines (``hibridge.commands._progress.ProgressLines``)
whether or not stderr is a terminal.
"""

from __future__ import annotations

import os
import sys

#: A benchmark writes nothing into the repository: no bytecode caches of the modules it
#: imports after this one (``hibridge``'s, ``defaults.py``); outputs go where its options say.
sys.dont_write_bytecode = True

#: Every benchmark runs its torch / BLAS / OpenMP work on this many threads per process (the
#: networks are tiny: more threads only contend on the shared 2-core machine).
THREADS = 1
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, str(THREADS))

import argparse  # noqa: E402
import contextlib  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, TextIO  # noqa: E402

from hibridge.commands._progress import INTERVAL, ProgressLines  # noqa: E402
from hibridge.errors import HibridgeError, error_message  # noqa: E402
from hibridge.outputs import os_error_message  # noqa: E402

#: The shared data sets beside the repository (SPRING, AMI).
ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "datasets"
SPRING = SHARED / "spring-hospital"
AMI = SHARED / "ami"


def spring_dataset() -> Any:
    """SPRING dev as the README imports it (the dialogues and the act table)."""
    from hibridge.data.importers.spring import import_spring

    return import_spring(SPRING / "dialogues", SPRING / "dialogue_acts.csv")


def require_real(names: Any) -> None:
    """Stop with one error line when a real data set among ``names`` is not beside the
    repository (``spring`` or ``ami``; other names are the simulator's)."""
    for name in names:
        where = {"spring": SPRING, "ami": AMI}.get(name)
        if where is not None and not where.is_dir():
            fail(f"{name}: data not found under {SHARED}")


class BenchError(Exception):
    """A data problem a benchmark found itself (missing data set, nothing to measure)."""


def fail(message: str) -> None:
    """Stop with ``error: message`` and exit status 1."""
    raise BenchError(message)


# -- threads -----------------------------------------------------------------------------------


def limit_threads(n: int = THREADS) -> None:
    """Bound the libraries already loaded to ``n`` threads (BLAS / OpenMP via threadpoolctl,
    and torch when it is imported); the environment set at import covers the later ones."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(n)


# -- --help --------------------------------------------------------------------------------------


def _paragraphs(doc: str) -> list[str]:
    import inspect

    return [p for p in inspect.cleandoc(doc or "").split("\n\n") if p.strip()]


class _Formatter(argparse.HelpFormatter):
    """Reflows prose paragraphs of the description and epilog; keeps indented blocks (commands)
    and lists as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        out = []
        for par in text.split("\n\n"):
            lines = par.splitlines()
            if any(ln.startswith((" ", "* ", "- ")) or ln[:2].rstrip(".").isdigit()
                   for ln in lines if ln):
                out.append("\n".join(indent + ln for ln in lines))
            else:
                out.append(textwrap.fill(" ".join(par.split()), width, initial_indent=indent,
                                         subsequent_indent=indent))
        return "\n\n".join(out)


def parser(doc: str | None, **kwargs: Any) -> argparse.ArgumentParser:
    """An ArgumentParser whose description is the module docstring's first paragraph and whose
    epilog is the rest (without the usage lines, which argparse prints itself)."""
    pars = _paragraphs(doc or "")
    rest = [p for p in pars[1:] if not p.lstrip().startswith((".venv/", "python ", "Run:"))]
    return argparse.ArgumentParser(description=pars[0] if pars else None,
                                   epilog="\n\n".join(rest) or None,
                                   formatter_class=_Formatter, **kwargs)


# -- argument types ------------------------------------------------------------------------------


def _at_least(kind: Callable[[str], Any], lo: Any, what: str) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` (a ``what``), at least ``lo`` (NaN is not)."""

    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        if not v >= lo:
            raise argparse.ArgumentTypeError(f"must be at least {lo:g}, got {text}")
        return v

    parse.__name__ = f"{what.split()[-1]} >= {lo:g}"
    return parse


def int_at_least(lo: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``lo``."""
    return _at_least(int, lo, "an integer")


def float_at_least(lo: float) -> Callable[[str], float]:
    """An argparse type: a number >= ``lo``."""
    return _at_least(float, lo, "a number")


def csv_of(choices: Sequence[str] | None = None, item: Callable[[str], Any] = str,
           what: str = "value") -> Callable[[str], list[Any]]:
    """An argparse type: a comma-separated, non-empty list, each item one of ``choices`` (when
    given) and converted by ``item``."""

    def parse(text: str) -> list[Any]:
        parts = [p.strip() for p in text.split(",")]
        if not text.strip() or any(not p for p in parts):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        out = []
        for p in parts:
            if choices is not None and p not in choices:
                raise argparse.ArgumentTypeError(
                    f"unknown {what} {p!r}; choose from {', '.join(choices)}")
            try:
                out.append(item(p))
            except ValueError as e:
                raise argparse.ArgumentTypeError(f"bad {what} {p!r}: {e}") from None
        return out

    parse.__name__ = f"list of {what}s"
    return parse


#: ``on``, ``off`` or both (``off,on``) as a list of booleans; anything else is refused.
onoff = csv_of(("on", "off"), item=lambda v: v == "on", what="switch")


def existing_dir(text: str) -> Path:
    """An argparse type: a directory that exists."""
    p = Path(text)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"no such directory: {text}")
    return p


def existing_file(text: str) -> Path:
    """An argparse type: a file that exists."""
    p = Path(text)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    return p


# -- progress on stderr --------------------------------------------------------------------------


class _Stamped:
    """A text stream that remembers when it was last written to."""

    def __init__(self, stream: TextIO):
        self.stream = stream
        self.last = 0.0
        self.lock = threading.Lock()

    def write(self, text: str) -> int:
        with self.lock:
            self.last = time.monotonic()
            n = self.stream.write(text)
            self.stream.flush()
            return n

    def flush(self) -> None:
        self.stream.flush()


class Progress(ProgressLines):
    """Progress on stderr, terminal or not: a ``ProgressCallback`` for the library's long calls
    (one line every few seconds per task, as ``hibridge``'s commands print to a log), ``note``
    for one line, and ``step`` for a step without callbacks (a line every few seconds while it
    runs, when nothing else was printed meanwhile)."""

    def __init__(self, stream: TextIO | None = None, interval: float = INTERVAL):
        self._out = _Stamped(stream or sys.stderr)
        super().__init__(self._out, interval)  # type: ignore[arg-type]
        self.t0 = time.monotonic()

    def note(self, text: str) -> None:
        """One line, stamped with the seconds since the start."""
        self._out.write(f"[{time.monotonic() - self.t0:6.1f} s] {text}\n")

    def say(self, text: str) -> None:
        """One line as it is."""
        self._out.write(text + "\n")

    @contextlib.contextmanager
    def step(self, task: str, detail: Callable[[], str] | None = None) -> Iterator[None]:
        """Lines ``task: 12 s [detail]`` every few seconds while the block runs (skipped when
        another line was printed in the meantime), and ``task: done in N s`` after one."""
        start = time.monotonic()
        stop = threading.Event()
        said = False

        def beat() -> None:
            nonlocal said
            while not stop.wait(self.interval / 5):
                now = time.monotonic()
                if now - start >= self.interval and now - self._out.last >= self.interval:
                    extra = detail() if detail else ""
                    self._out.write(f"{task}: {now - start:.0f} s"
                                    + (f", {extra}" if extra else "") + "\n")
                    said = True

        th = threading.Thread(target=beat, daemon=True)
        th.start()
        try:
            yield
        finally:
            stop.set()
            th.join()
            if said:
                self._out.write(f"{task}: done in {time.monotonic() - start:.0f} s\n")


# -- the entry point -----------------------------------------------------------------------------


def _one_line(e: BaseException) -> str:
    """The CLI's wording (no ``<input>:`` placeholder, ``file: problem`` for an OS error), on
    one line."""
    text = os_error_message(e) if isinstance(e, OSError) else error_message(e)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()] or [type(e).__name__]
    more = f" (and {len(lines) - 1} more lines)" if len(lines) > 1 else ""
    return lines[0] + more


def run(main: Callable[[], int | None]) -> None:
    """Run a benchmark's ``main``: its figures on stdout, and on a data problem (hibridge's
    ``HibridgeError``, a missing file, ``fail``) one ``error: ...`` line on stderr and exit
    status 1. Bad arguments are argparse's (exit status 2)."""
    try:
        code = main()
    except (HibridgeError, BenchError, OSError) as e:
        sys.stdout.flush()
        print(f"error: {_one_line(e)}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code or 0)
