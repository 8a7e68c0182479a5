"""The rules for what users name: run names (and run ids), tag keys and values, notes (docs/database.md).
Each check returns its input unchanged or raises :class:`StoreError` in one line."""

from __future__ import annotations

from typing import Any

from . import models as m
from .errors import StoreError

#: Unicode's bidirectional controls (embeddings, overrides, isolates, marks): a name holding one can
#: display as another name (U+202E reverses what follows)
_BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
#: the largest id a run can have (SQLite's and PostgreSQL's 64-bit integers)
MAX_ID = (1 << 63) - 1


def check_name(name: Any) -> str:
    """A run name, checked against the name rules (docs/database.md); returns it unchanged."""
    if not isinstance(name, str) or not name.strip():
        raise StoreError("a run needs a non-empty name")
    if name != name.strip():
        raise StoreError(f"run name {name!r} starts or ends with whitespace; remove it")
    if len(name) > m.NAME_MAX_LENGTH:
        raise StoreError(
            f"run name '{name[:40]}...' is {len(name)} characters long; the limit is {m.NAME_MAX_LENGTH}"
        )
    if any(ord(c) < 32 or 127 <= ord(c) < 160 for c in name):
        raise StoreError(f"run name {name!r} contains control characters (newline, tab, ...); remove them")
    bidi = [c for c in name if c in _BIDI_CONTROLS]
    if bidi:
        raise StoreError(f"run name {name.encode('ascii', 'backslashreplace').decode()!r} contains a bidirectional "
                         f"text control (U+{ord(bidi[0]):04X}), which makes a name display as another; remove it")
    if name.isdigit():
        raise StoreError(f"run name '{name}' is all digits, which would read as a run id; add a letter")
    return name


def _control_chars(text: str, allowed: str = "") -> bool:
    return any((ord(c) < 32 or ord(c) == 127) and c not in allowed for c in text)


def check_tag(key: Any, value: Any = None) -> tuple[str, str | None]:
    """A tag's key (and value, unless None), checked against the tag rules; returns them unchanged.

    A key is 1-64 characters with no control characters, no leading/trailing whitespace, and no ``=``
    (``key=value`` on the command line) or ``,`` (``--columns tag:KEY,...``); a value is 1-256
    characters with no control characters and no leading/trailing whitespace. Tags are metadata: they
    are not part of a run's identity (its resolved recipe)."""
    if not isinstance(key, str) or not key.strip():
        raise StoreError("a tag needs a non-empty key, as in key=value")
    if key != key.strip():
        raise StoreError(f"tag key {key!r} starts or ends with whitespace; remove it")
    if len(key) > m.TAG_KEY_MAX_LENGTH:
        raise StoreError(f"tag key '{key[:20]}...' is {len(key)} characters long; the limit is {m.TAG_KEY_MAX_LENGTH}")
    if _control_chars(key):
        raise StoreError(f"tag key {key!r} contains control characters (newline, tab, ...); remove them")
    if "=" in key or "," in key:
        raise StoreError(f"tag key {key!r} contains '{'=' if '=' in key else ','}', which a tag key may not hold")
    if value is None:
        return key, None
    if not isinstance(value, str) or not value.strip():
        raise StoreError(f"tag '{key}' needs a non-empty value, as in {key}=value (remove a tag with --remove {key})")
    if value != value.strip():
        raise StoreError(f"the value of tag '{key}' ({value!r}) starts or ends with whitespace; remove it")
    if len(value) > m.TAG_VALUE_MAX_LENGTH:
        raise StoreError(f"the value of tag '{key}' is {len(value)} characters long; the limit is {m.TAG_VALUE_MAX_LENGTH}")
    if _control_chars(value):
        raise StoreError(f"the value of tag '{key}' ({value!r}) contains control characters (newline, tab, ...); remove them")
    return key, value


def parse_tag(text: str, *, bare: bool = False) -> tuple[str, str | None]:
    """``key=value`` (the first ``=`` splits) as a checked (key, value); with ``bare``, a lone ``key``
    is (key, None): a filter for the key with any value."""
    text = str(text)
    if "=" not in text:
        if bare:
            return check_tag(text)
        raise StoreError(f"tag {text!r} is not key=value")
    key, value = text.split("=", 1)
    return check_tag(key, value)


def check_note(note: Any) -> str | None:
    """A run's note, checked: None (no note), or 1-4000 characters of text (newlines and tabs allowed,
    other control characters not) that are not all whitespace. Returns it unchanged."""
    if note is None:
        return None
    if not isinstance(note, str) or not note.strip():
        raise StoreError("a note needs some text (an empty note is none: clear it instead)")
    if len(note) > m.NOTE_MAX_LENGTH:
        raise StoreError(f"the note is {len(note)} characters long; the limit is {m.NOTE_MAX_LENGTH}")
    if _control_chars(note, allowed="\n\t"):
        raise StoreError("the note contains control characters other than newlines and tabs; remove them")
    return note
