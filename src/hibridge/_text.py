"""Text that comes in from outside: a person's name in one spelling (:func:`canonical_name`)
and the form look-alike names share (:func:`lookalike_key`), text that shows nothing
(:func:`is_blank`), control characters (:func:`control_problem`), and text that cannot be
written as UTF-8 (:func:`unicode_problem`): lone
surrogates, which is how Python hands over the bytes of input that was not UTF-8
(``surrogateescape``), or what a JSON ``\\ud800`` escape decodes to. Such a string breaks
every later write (tables, JSON, the terminal), so it is refused where it comes in. Neutral
(no hibridge imports), so every layer can use it."""

from __future__ import annotations

import functools
import unicodedata
from collections.abc import Callable, Mapping
from typing import Any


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


#: The control characters (unicode category Cc) an utterance may hold: tab and line breaks.
TEXT_CONTROLS = frozenset("\t\n\r")


def control_problem(text: str, allowed: frozenset[str] = frozenset()) -> str | None:
    """None when ``text`` holds no control character (unicode category Cc: C0, DEL, C1) but
    those ``allowed``, else the first one and where, for a message: "the control character
    U+0000 at character 3". A NUL or an escape code prints as nothing or moves the cursor,
    so "El\\0na" would be a person of its own who prints like "Elna"."""
    if text.isprintable():  # (C speed) no control character is printable
        return None
    for i, c in enumerate(text):
        if c not in allowed and unicodedata.category(c) == "Cc":
            return f"the control character U+{ord(c):04X} at character {i + 1}"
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
    normalised (NFKC: fullwidth "ｒｏｂｏｔ" is "robot"), case-folded, and with the letters of
    another script that Unicode lists as confusable with a Latin one written as that Latin
    letter (:func:`_homoglyphs`): a Cyrillic "о" in "rоbot" or "і" in "Mіsty" would otherwise
    let a speaker pass for the robot. Only a name that mixes Latin with another script, or
    one all of whose letters look Latin, is rewritten; a name written in Cyrillic, Greek or
    Han ("Наташа", "Νίκος") keeps its letters. ASCII names, a table's hot path, never reach
    the confusables data."""
    name = canonical_name(name)
    if name.isascii():
        return name.casefold()
    return _nonascii_key(name)


#: scripts that letters of every script share: digits, punctuation, combining marks
_NEUTRAL_SCRIPTS = frozenset({"COMMON", "INHERITED", "Unknown"})


@functools.lru_cache(maxsize=4096)
def _nonascii_key(name: str) -> str:
    """:func:`lookalike_key` of a canonical non-ASCII name (cached: a table names the same
    few people on every row)."""
    key = unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", name).casefold())
    if not _homoglyphs(name):
        return key
    # TR39's skeleton decomposes first ("ё" is "е" + U+0308), maps, then composes; mapping
    # before case folding too keeps a Cyrillic capital Т a T (its small т is a small capital)
    latin = _as_latin(unicodedata.normalize("NFKC", name))
    return unicodedata.normalize("NFKC", _as_latin(latin.casefold()))


def _as_latin(text: str) -> str:
    """``text`` (decomposed) with each confusable letter of another script written as the
    Latin letter(s) it looks like."""
    table, _ = _confusables()
    return unicodedata.normalize("NFC", "".join(
        table.get(c, c) for c in unicodedata.normalize("NFD", text)))


def _homoglyphs(name: str) -> list[tuple[str, str]]:
    """The letters of ``name`` that only look Latin, each with the Latin letter(s) it looks
    like, when they can pass it for a Latin name: it mixes Latin with another script, or every
    letter of it has a Latin look-alike. Empty otherwise (a name of one other script keeps its
    letters: "Наташа" has letters no Latin one looks like)."""
    if name.isascii():
        return []
    table, script = _confusables()
    letters = unicodedata.normalize("NFD", unicodedata.normalize("NFKC", name))
    scripts = {script(c) for c in letters} - _NEUTRAL_SCRIPTS
    if scripts <= {"LATIN"}:
        return []
    if "LATIN" not in scripts and not all(
            c in table for c in letters if script(c) not in _NEUTRAL_SCRIPTS):
        return []  # no Latin letter, and some letter no Latin one looks like
    # as typed ("ё", not its decomposed "е"), for a message
    pairs = ((c, _as_latin(c)) for c in dict.fromkeys(unicodedata.normalize("NFKC", name)))
    return [(c, latin) for c, latin in pairs if latin != c]


def homoglyph_note(name: str) -> str:
    """Which letters of ``name`` only look Latin, for a refusal message: " (its 'а' is
    CYRILLIC SMALL LETTER A, not Latin 'a')", or "" when none do, so a name refused for case
    or spacing alone reads as before."""
    pairs = _homoglyphs(canonical_name(name)) if isinstance(name, str) else []
    if not pairs:
        return ""
    parts = [f"{c!r} is {unicodedata.name(c, f'U+{ord(c):04X}')}, not Latin {latin!r}"
             for c, latin in pairs]
    return f" (its {'; '.join(parts)})"


@functools.cache
def _confusables() -> tuple[Mapping[str, str], Callable[[str], str]]:
    """Unicode's confusables (TR39 confusables.txt, as the ``confusable-homoglyphs`` package
    ships it inside its wheel: nothing is fetched) reduced to what a name needs: each
    non-ASCII, non-Latin character that looks like a Latin letter or letters, and the script
    of a character. Loaded on the first non-ASCII name (about 0.1 s)."""
    from confusable_homoglyphs import categories, confusables

    script: Callable[[str], str] = categories.alias
    table: dict[str, str] = {}
    data: Mapping[str, Any] = confusables.confusables_data
    for c, glyphs in data.items():
        if len(c) != 1 or c.isascii() or script(c) == "LATIN":
            continue
        latin = [g["c"] for g in glyphs
                 if all(script(x) == "LATIN" or x.isascii() for x in g["c"])
                 and any(script(x) == "LATIN" for x in g["c"])]
        if latin:  # the ASCII one when there is one ("A" before "ᴀ")
            table[c] = min(latin, key=lambda g: (not g.isascii(), len(g)))
    return table, script


def unquote(text: str) -> str:
    """``text`` without the quotes and markdown a language model wraps around a value
    (``**Bruno**``, ``"Hello"``, curly quotes), for every reply hibridge parses."""
    return text.strip().strip("*_`'\"“”").strip()
