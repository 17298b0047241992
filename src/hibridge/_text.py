"""Text that comes in from outside: a person's name in one spelling (:func:`canonical_name`),
and text that cannot be written as UTF-8 (:func:`unicode_problem`): lone surrogates, which is
how Python hands over the bytes of input that was not UTF-8 (``surrogateescape``), or what a
JSON ``\\ud800`` escape decodes to. Such a string breaks every later write (tables, JSON, the
terminal), so it is refused where it comes in. Neutral (no hibridge imports), so every layer
can use it."""

from __future__ import annotations

import unicodedata


def unicode_problem(text: str) -> str | None:
    """None when ``text`` is valid unicode (encodable as UTF-8), else what is wrong with it,
    for a message: the first byte that was not UTF-8, or the first lone surrogate."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:
        c = text[e.start]
        at = f"at character {e.start + 1}"
        if 0xDC80 <= ord(c) <= 0xDCFF:  # an undecodable byte kept by surrogateescape
            return f"byte 0x{ord(c) - 0xDC00:02x} {at} is not UTF-8"
        return f"lone surrogate \\u{ord(c):04x} {at} is not valid unicode"
    return None


def canonical_name(name: str) -> str:
    """A person's name in the one spelling the session keeps: stripped, and composed (NFC),
    since speech-to-text or a keyboard may send "Zoe" + U+0308 for "Zoë", and the two must be
    one person wherever the name comes in (the shell, the server, a library caller)."""
    if not isinstance(name, str):
        raise TypeError(f"a person's name must be a string, got {name!r}")
    name = name.strip()
    return name if name.isascii() else unicodedata.normalize("NFC", name)  # (a table's hot path)


def unquote(text: str) -> str:
    """``text`` without the quotes and markdown a language model wraps around a value
    (``**Bruno**``, ``"Hello"``, curly quotes), for every reply hibridge parses."""
    return text.strip().strip("*_`'\"“”").strip()
