"""Text that comes in from outside: a person's name in one spelling (:func:`canonical_name`)
and the form look-alike names share (:func:`lookalike_key`), text that shows nothing
(:func:`is_blank`), and text that cannot be written as UTF-8 (:func:`unicode_problem`): lone
surrogates, which is how Python hands over the bytes of input that was not UTF-8
(``surrogateescape``), or what a JSON ``\\ud800`` escape decodes to. Such a string breaks
every later write (tables, JSON, the terminal), so it is refused where it comes in. Neutral
(no hibridge imports), so every layer can use it."""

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


#: Format characters that only hide or steer text and never belong to how a name is written:
#: the soft hyphen, zero-width space, left-to-right / right-to-left marks and embeddings,
#: word joiner and invisible operators, bidi isolates, the byte order mark. The zero-width
#: (non-)joiners U+200C / U+200D are left alone: they shape Persian or Indic letters and join
#: emoji sequences, so dropping them writes another name.
_INVISIBLE = frozenset("\u00ad\u200b\u200e\u200f\u202a\u202b\u202c\u202d\u202e"
                       "\u2060\u2061\u2062\u2063\u2064\u2066\u2067\u2068\u2069\ufeff")


def _visible(text: str) -> str:
    """``text`` without :data:`_INVISIBLE` characters, which print as nothing."""
    if text.isprintable():  # (C speed) every one of them is non-printable
        return text
    return "".join(c for c in text if c not in _INVISIBLE)


def canonical_name(name: str) -> str:
    """A person's name in the one spelling the session keeps: stripped, without invisible
    format characters (U+200B, U+FEFF, bidi marks ... :data:`_INVISIBLE`: they print as
    nothing, so "\ufeffleft" and "left" would be two people who look the same), and composed
    (NFC), since speech-to-text or a keyboard may send "Zoe" + U+0308 for "Zoë", and the two
    must be one person wherever the name comes in
    (the shell, the server, a table, a library caller). A name of only such characters is
    blank (""). ASCII names, a table's hot path, are only stripped."""
    if not isinstance(name, str):
        raise TypeError(f"a person's name must be a string, got {name!r}")
    name = name.strip()
    if name.isascii():  # no format characters, nothing to compose
        return name
    return unicodedata.normalize("NFC", _visible(name)).strip()


def is_blank(text: str) -> bool:
    """Whether ``text`` shows nothing: only whitespace and format characters (unicode
    category Cf, the joiners included: an utterance of a zero-width space is as empty as one
    of spaces)."""
    if text.isascii() or text.isprintable():
        return not text.strip()
    return not "".join(c for c in text if unicodedata.category(c) != "Cf").strip()


def lookalike_key(name: str) -> str:
    """The form two names that only look alike share: ``canonical_name``, compatibility
    normalised (NFKC: fullwidth "ｒｏｂｏｔ" is "robot") and case-folded. Homoglyphs of other
    scripts (a Cyrillic "о" in "rоbot") would need Unicode's confusables table, which no
    installed library provides: they stay distinct."""
    name = canonical_name(name)
    if name.isascii():
        return name.casefold()
    return unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", name).casefold())


def unquote(text: str) -> str:
    """``text`` without the quotes and markdown a language model wraps around a value
    (``**Bruno**``, ``"Hello"``, curly quotes), for every reply hibridge parses."""
    return text.strip().strip("*_`'\"“”").strip()
