"""Names are data: one rule for plain names, slugs for paths, escaping for every display.

Robot, link and joint names, scenario names and descriptions, labels and folder names come
from files other people wrote. This module is the one place that decides what such a string
may be and how it is shown or turned into a file name:

* :func:`plain_name` - the rule for names that name a file or a folder as they are (controller
  labels, sweep names, subfolders): ``[A-Za-z0-9][A-Za-z0-9._+-]*``, matched against the whole
  string (``re.fullmatch``: a trailing newline cannot slip through), at most
  :data:`PLAIN_MAX` characters, not ``.``/``..``, and not one of the file names cdm-arm writes
  beside it (:data:`RESERVED`).
* :func:`check_text` - free text from a file (a joint name, a scenario name, a description):
  any characters but control characters (and bidirectional overrides), at most a length
  limit. Such a name is shown escaped and never used in a path raw.
* :func:`slug` / :func:`unique_slugs` - a file-name part derived from any name: the plain
  characters kept, the rest replaced, cut to :data:`SLUG_MAX`; a name whose slug differs from it
  gets a short hash of the name, so that two names never share a slug (the collision rule).
* :func:`md_escape` (markdown that may carry raw HTML: viser's pages and ``report.md``),
  :func:`html_escape`, :func:`mpl_escape` (matplotlib text: ``$`` starts mathtext) and
  :func:`shorten` (a value inside an error message).
"""

from __future__ import annotations

import hashlib
import html
import re
import unicodedata
from collections.abc import Iterable

__all__ = ["PLAIN_MAX", "NAME_MAX", "TEXT_MAX", "SLUG_MAX", "RESERVED", "BadName",
           "plain_name", "is_plain", "check_text", "slug", "unique_slugs", "md_escape",
           "html_escape", "mpl_escape", "shorten"]

#: Longest plain name (a label, a sweep name, a subfolder) [characters].
PLAIN_MAX = 64
#: Longest name from a file (robot, link, joint, scenario name) [characters].
NAME_MAX = 200
#: Longest free text from a file (a description) [characters].
TEXT_MAX = 4000
#: Longest slug before its hash [characters] (a file name stays well under 255 bytes).
SLUG_MAX = 48

_PLAIN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
_UNPLAIN = re.compile(r"[^A-Za-z0-9._+-]+")
#: File names cdm-arm writes in its output folders, and the suffixes of the kinds of files it
#: writes: a label or a subfolder must not be one of them (a label ``report.md`` would make a
#: folder where compare writes its report).
RESERVED = frozenset({"metrics.json", "trajectory.npz", "report.md", "summary.json",
                      "runs.jsonl", "partial.json", "cdm-arm.manifest.json", ".cdm-arm.lock"})
_RESERVED_SUFFIXES = (".png", ".md", ".json", ".jsonl", ".npz", ".toml", ".lock", ".tmp")
#: Bidirectional overrides and isolates, line and paragraph separators: not control
#: characters by category, but they reorder or break the text they are shown in.
_INVISIBLE = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u2028\u2029"
                       "\u200e\u200f\u061c")


class BadName(ValueError):
    """Internal: why a string is not a valid name (callers re-raise it as their error)."""


def shorten(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to about ``limit`` characters (``'aaaa...aaa' (5000 chars)``)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    n = len(value) if isinstance(value, str | bytes | list | tuple) else len(text)
    return f"{text[:limit - 10]}...{text[-6:]} ({n} characters)"


def _bad_char(text: str, allowed: str = "") -> str | None:
    for c in text:
        if c in allowed:
            continue
        if unicodedata.category(c) == "Cc" or c in _INVISIBLE:
            return c
    return None


def is_plain(name: object) -> bool:
    """Whether ``name`` passes :func:`plain_name` (no exception)."""
    try:
        plain_name(name)
    except BadName:
        return False
    return True


def plain_name(name: object, what: str = "name") -> str:
    """``name`` if it is a plain name, else :class:`BadName` saying why.

    A plain name is ``[A-Za-z0-9][A-Za-z0-9._+-]*`` over the whole string, at most
    :data:`PLAIN_MAX` characters, not a file name cdm-arm writes (:data:`RESERVED`, or ending
    in one of their suffixes such as ``.png`` or ``.json``)."""
    if not isinstance(name, str):
        raise BadName(f"{what} must be a string, got {type(name).__name__} {shorten(name)}")
    if len(name) > PLAIN_MAX:
        raise BadName(f"{what} {shorten(name)} is too long ({len(name)} characters, at "
                         f"most {PLAIN_MAX})")
    if not _PLAIN.fullmatch(name):
        raise BadName(f"{what} {shorten(name)} is not a plain name (letters, digits and "
                         "._+- only, starting with a letter or digit; no '/', space, newline "
                         "or leading '.')")
    if name in RESERVED or name.lower().endswith(_RESERVED_SUFFIXES):
        raise BadName(f"{what} {shorten(name)} looks like a file cdm-arm writes (names "
                         f"ending in {', '.join(_RESERVED_SUFFIXES)} are reserved)")
    return name


def check_text(text: object, what: str = "name", limit: int = NAME_MAX,
               multiline: bool = False, empty: bool = False) -> str:
    """``text`` if it is acceptable free text from a file, else :class:`BadName`.

    A string of at most ``limit`` characters without control characters (tab and newline
    allowed when ``multiline``) or bidirectional overrides; empty only if ``empty``."""
    if not isinstance(text, str):
        raise BadName(f"{what} must be a string, got {type(text).__name__} {shorten(text)}")
    if not text and not empty:
        raise BadName(f"{what} is empty")
    if len(text) > limit:
        raise BadName(f"{what} {shorten(text)} is too long ({len(text)} characters, at "
                         f"most {limit})")
    bad = _bad_char(text, "\n\t" if multiline else "")
    if bad is not None:
        raise BadName(f"{what} {shorten(text)} holds the control character "
                         f"U+{ord(bad):04X}")
    return text


def _digest(name: str) -> str:
    return hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]


def slug(name: str) -> str:
    """A file-name part for ``name``: ``name`` itself if it is plain and at most
    :data:`SLUG_MAX` characters, else its plain characters (runs of others as ``_``, no
    leading ``.``/``_``/``-``, cut to :data:`SLUG_MAX`) followed by ``-`` and 8 hex digits
    of its SHA-256: two different names never get the same slug through this rule."""
    if len(name) <= SLUG_MAX and _PLAIN.fullmatch(name):
        return name
    base = _UNPLAIN.sub("_", name).lstrip("._+-")[:SLUG_MAX].rstrip(".") or "x"
    return f"{base}-{_digest(name)}"


def unique_slugs(names: Iterable[str]) -> dict[str, str]:
    """:func:`slug` of each name, made unique over the set, also ignoring case (a plain name
    ``Joint-0123abcd`` could equal another's hashed slug; ``A`` and ``a`` are one file on a
    case-insensitive disk): on a clash every name involved gets its hash."""
    names = list(dict.fromkeys(names))
    out = {n: slug(n) for n in names}
    seen: dict[str, list[str]] = {}
    for n, s in out.items():
        seen.setdefault(s.casefold(), []).append(n)
    for group in seen.values():
        if len(group) > 1:
            for n in group:
                base = _UNPLAIN.sub("_", n).lstrip("._+-")[:SLUG_MAX].rstrip(".") or "x"
                out[n] = f"{base}-{_digest(n)}"
    if len({s.casefold() for s in out.values()}) != len(out):  # a SHA-256 prefix collision
        for i, n in enumerate(out):
            out[n] = f"{out[n]}-{i}"
    return out


_MD_SPECIAL = set("\\`*_{}[]()#+!|~:@$")


def md_escape(text: object) -> str:
    """``text`` as literal text inside markdown that may also carry raw HTML (viser renders
    HTML in markdown; report.md is read by any renderer): ``<``, ``>``, ``&`` as entities,
    markdown punctuation (emphasis, links, images, code, headings, table ``|``, autolink
    ``:`` and ``@``) backslash-escaped, newlines and tabs as spaces, other control
    characters as U+FFFD. Safe in a paragraph, a heading and a table cell."""
    out = []
    for c in str(text):
        if c == "&":
            out.append("&amp;")
        elif c == "<":
            out.append("&lt;")
        elif c == ">":
            out.append("&gt;")
        elif c in _MD_SPECIAL:
            out.append("\\" + c)
        elif c in "\n\r\t":
            out.append(" ")
        elif unicodedata.category(c) == "Cc" or c in _INVISIBLE:
            out.append("\ufffd")
        else:
            out.append(c)
    return "".join(out)


def html_escape(text: object) -> str:
    """``text`` as literal HTML text or attribute value (``&<>"'`` as entities)."""
    return html.escape(str(text), quote=True)


def mpl_escape(text: object) -> str:
    """``text`` as literal matplotlib text: every ``$`` escaped, so mathtext never starts
    (``$\\frac{...}$`` in a joint name is shown as typed)."""
    return str(text).replace("$", r"\$")
