"""Atomic file writes: write to a temporary file beside the target, then rename.

A crash or an error mid-write never leaves a half-written output file behind.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", encoding: str | None = "utf-8",
                newline: str | None = None) -> Iterator[IO]:
    """Open a temp file next to ``path``; on clean exit rename it over ``path``.

    On any exception the temp file is removed and ``path`` is left untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    binary = "b" in mode
    # mkstemp creates 0600 files; give the output the permissions a plain open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        with os.fdopen(fd, mode, encoding=None if binary else encoding,
                       newline=None if binary else newline) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        _name_the_file(e, target)
        raise


def _name_the_file(e: BaseException, target: Path) -> None:
    """A write that failed on the temporary file's descriptor (a full disk, a file size
    limit) raises an OSError without a file name; it is about ``target``, so it says so
    ("f.csv: File too large", not "File too large")."""
    if isinstance(e, OSError) and e.filename is None:
        e.filename = str(target)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_open(path, "w") as fh:
        fh.write(text)


def atomic_write_texts(files: Sequence[tuple[str | os.PathLike[str], str]]) -> None:
    """Write several files all-or-nothing (UTF-8): every temporary file is written and
    synced first, then each replaces its target; if any step fails, the targets already
    replaced get their old contents back (or are removed if they did not exist) and the error
    is raised, and the directories it created for them are removed again. For files that
    only make sense together (a table and its decisions)."""
    temps: list[tuple[Path, str]] = []
    moved: list[tuple[Path, str | None]] = []  # (target, its old file moved aside, or None)
    made: list[Path] = []  # directories created here
    umask = os.umask(0)
    os.umask(umask)
    current: Path | None = None  # the file being written or put in place
    try:
        for path, text in files:
            target = current = Path(path)
            made += itertools.takewhile(lambda d: not d.exists(),
                                        (target.parent, *target.parent.parents))
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                       dir=target.parent)
            temps.append((target, tmp))
            os.chmod(tmp, 0o666 & ~umask)
            with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
        for target, tmp in temps:
            current = target
            old: str | None = None
            if target.is_file():
                fd, old = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".old",
                                           dir=target.parent)
                os.close(fd)
                try:
                    os.replace(target, old)
                except BaseException:
                    with contextlib.suppress(OSError):
                        os.unlink(old)
                    raise
            moved.append((target, old))
            os.replace(tmp, target)
    except BaseException as e:
        if current is not None:
            _name_the_file(e, current)
        for target, old in reversed(moved):
            with contextlib.suppress(OSError):
                if old is not None:
                    os.replace(old, target)
                elif target.is_file():
                    os.unlink(target)
        for _, tmp in temps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        for d in sorted(made, key=lambda d: len(d.parts), reverse=True):
            with contextlib.suppress(OSError):  # not empty: someone else's file is there now
                d.rmdir()
        raise
    for _, old in moved:
        if old is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(old)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


@contextlib.contextmanager
def atomic_directory(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield an empty temporary directory beside ``target``; on clean exit it replaces
    ``target`` in one rename (the old one is removed afterwards). On any exception the
    temporary directory is removed and ``target`` is left as it was."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would hide the output from other users
    try:
        yield tmp
        old: Path | None = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                        dir=target.parent))
            os.rmdir(old)
            os.replace(target, old)
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
