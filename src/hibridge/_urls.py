"""Database URLs in messages (the service's ``--db``, the tuner's ``--storage``): without
their password (:func:`redact`), and a driver's error as its first line, also without it
(:func:`db_error`: SQLAlchemy's "Background on this error at: https://sqlalche.me/..." link
and a driver's continuation lines are dropped). Neutral (no hibridge imports)."""

from __future__ import annotations

import re


def redact(url: str) -> str:
    """``url`` without its password (for messages and logs); a password holding ``@`` is
    hidden whole (up to the last ``@``)."""
    return re.sub(r"(://[^:/@]*):[^\s]*@", r"\1:***@", url)


def db_error(e: BaseException) -> str:
    """The first line of a database error (the driver's own error when SQLAlchemy wraps
    one), without credentials."""
    text = str(getattr(e, "orig", None) or e).strip().splitlines()
    return redact(text[0] if text else e.__class__.__name__)
