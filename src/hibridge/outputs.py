"""Output checks made BEFORE long work, so a command that cannot write its result says so at
once (``error: <file>: <problem>``) instead of failing after minutes of training.

Every command that writes calls ``check_output_file`` or ``check_output_dir`` on each output
path first. The check is a real probe: a temporary file is created (and removed) in the
nearest existing ancestor directory, so read-only mounts, ``/sys`` and permission problems are
found the way the write itself would find them (``os.access`` lies for root).
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from hibridge.errors import DataError, HibridgeError, Problem

#: Pseudo file systems no output may go to.
SYSTEM_DIRS: tuple[str, ...] = ("/sys", "/proc", "/dev")


class OutputError(HibridgeError):
    """An output path that cannot be written; the message is ``<path>: <problem>``."""


def _under_system_dir(p: Path) -> str | None:
    s = str(p)
    for d in SYSTEM_DIRS:
        if s == d or s.startswith(d + "/"):
            return d
    return None


def _probe(directory: Path, target: Path) -> None:
    """Create and delete a temporary file in ``directory`` (a real write test)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".hibridge-probe.", dir=directory)
    except OSError as e:
        raise OutputError(f"{target}: cannot write in {directory}: "
                          f"{os.strerror(e.errno) if e.errno else e}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def _nearest_existing(p: Path, target: Path) -> Path:
    """The nearest ancestor of ``p`` that exists; it must be a directory."""
    cur = p
    while not cur.exists():
        if cur.parent == cur:
            break
        cur = cur.parent
    if not cur.is_dir():
        raise OutputError(f"{target}: {cur} is a file, not a directory, so nothing can be "
                          "created under it")
    return cur


def _outside_system_dirs(path: str | os.PathLike[str], what: str) -> tuple[Path, Path]:
    """(absolute path, path as given); an OutputError when it lies under /sys, /proc, ..."""
    p = Path(os.path.abspath(os.fspath(path)))
    shown = Path(path)
    sysdir = _under_system_dir(p)
    if sysdir is not None:
        raise OutputError(f"{shown}: {sysdir} is a system directory; write the {what} "
                          "elsewhere")
    return p, shown


def check_output_file(path: str | os.PathLike[str], what: str = "output file",
                      suffixes: tuple[str, ...] | None = None) -> Path:
    """``path`` can be (re)written as a file: not a directory, not under a regular file or a
    system directory, its directory writable (missing parents will be created).
    ``suffixes`` (lower case, with the dot) restricts the file type."""
    p, shown = _outside_system_dirs(path, what)
    if p.is_dir():
        raise OutputError(f"{shown}: is a directory, and the {what} must be a file; give a "
                          "file name")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        kind = p.suffix or "(no suffix)"
        raise OutputError(f"{shown}: unsupported type {kind!r} for the {what}; "
                          f"use {' or '.join(suffixes)}")
    parent = _nearest_existing(p.parent, shown)
    _probe(parent, shown)
    return Path(path)


def check_output_dir(path: str | os.PathLike[str], what: str = "output directory") -> Path:
    """``path`` can be created (or replaced) as a directory: not an existing regular file, not
    under a regular file or a system directory, and its parent writable."""
    p, shown = _outside_system_dirs(path, what)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{shown}: is a file, and the {what} must be a directory; give "
                          "a directory path")
    parent = _nearest_existing(p.parent, shown)
    _probe(parent, shown)
    if p.is_dir():
        _probe(p, shown)
    return Path(path)


def os_error_message(e: OSError) -> str:
    """``<file>: <problem>`` for an OS error (no errno codes, no Python repr)."""
    reason = e.strerror or (os.strerror(e.errno) if e.errno else str(e))
    if e.errno == errno.ENOSPC:
        reason = "no space left on the device"
    where = e.filename if e.filename is not None else None
    if where is not None and e.filename2 is not None:
        return f"{where} -> {e.filename2}: {reason}"
    return f"{where}: {reason}" if where is not None else reason


@contextlib.contextmanager
def input_file(path: str | os.PathLike[str]) -> Iterator[None]:
    """Inside the block, a ``DataError`` whose problems name no file (``<input>``) is re-raised
    naming ``path`` instead, so messages say which file they are about."""
    try:
        yield
    except DataError as e:
        if not any(p.file == "<input>" for p in e.problems):
            raise
        fixed = [Problem(str(path), p.line, p.message) if p.file == "<input>" else p
                 for p in e.problems]
        raise DataError(fixed, listed_by=e.listed_by) from None


def same_path(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether ``a`` and ``b`` name the same file: ``os.path.samefile`` when both exist (hard
    links, symlinks, ``./x`` vs ``x``), else the resolved paths."""
    pa, pb = Path(a), Path(b)
    if pa.exists() and pb.exists():
        try:
            return os.path.samefile(pa, pb)
        except OSError:
            pass
    return pa.resolve() == pb.resolve()


def check_distinct(outputs: Sequence[tuple[str, str | os.PathLike[str] | None]],
                   inputs: Sequence[tuple[str, str | os.PathLike[str] | None]] = ()) -> None:
    """Refuse (``OutputError``) an output that is one of the command's inputs or another of
    its outputs, or lies inside an input that is a directory (a bundle): writing it would
    destroy the input (or one output would overwrite the other) without a word. Items are
    ``(option or argument name, path)``; ``None`` paths are skipped."""
    seen: list[tuple[str, str | os.PathLike[str]]] = [(n, p) for n, p in inputs if p is not None]
    n_inputs = len(seen)
    for name, path in outputs:
        if path is None:
            continue
        for other_name, other in seen[:n_inputs]:
            if Path(other).is_dir() and Path(path).resolve().is_relative_to(
                    Path(other).resolve()):
                raise OutputError(f"{path}: {name} is inside the input {other_name} ({other}); "
                                  f"writing it would damage {other_name}: give {name} a path "
                                  f"outside it")
        for i, (other_name, other) in enumerate(seen):
            if same_path(path, other):
                kind = "the input" if i < n_inputs else "also the output"
                raise OutputError(f"{path}: {name} is {kind} {other_name}; writing it would "
                                  f"destroy {other_name}: give {name} another path")
        seen.append((name, path))
