"""Reading a streamed HTTP reply within a size cap and a deadline: the one loop of the robot
adapter (``runtime.robots.HTTPRobot``) and the LLM client (``llm.LLMClient``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable


class Late(Exception):
    """The deadline passed while the reply was still arriving."""


def read_capped(chunks: Iterable[bytes], *, limit: int, t_end: float,
                clock: Callable[[], float]) -> bytes:
    """The reply's ``chunks`` joined, read until the stream ends or at least ``limit`` bytes
    are in (the rest is never read: the caller says whether that is a cut or an error).

    httpx's timeout is per read, which a server sending a byte at a time never trips, so
    ``clock`` is read once per chunk and the first chunk that arrives after ``t_end`` raises
    :class:`Late`."""
    parts: list[bytes] = []
    size = 0
    for chunk in chunks:
        if clock() > t_end:
            raise Late()
        parts.append(chunk)
        size += len(chunk)
        if size >= limit:
            break
    return b"".join(parts)
