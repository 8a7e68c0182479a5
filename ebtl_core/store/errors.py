"""The store's one error type, and how a driver's error becomes one line."""

from __future__ import annotations

from typing import Any

#: the end of a message about a database that cannot be opened: where its URL comes from
FIX_HINT = "check --db / EBTL_DB"


class StoreError(Exception):
    """A database problem, described in one line that says what is wrong and how to fix it."""

    def __init__(self, message: str):
        super().__init__(one_line(message))


def one_line(text: Any) -> str:
    return " ".join(str(text).split())


def reason(err: BaseException) -> str:
    """The driver's own message (first line) for a SQLAlchemy/DBAPI error, else the error itself."""
    orig = getattr(err, "orig", None)
    text = str(orig if orig is not None else err).strip()
    first = text.splitlines()[0] if text else type(err).__name__
    return one_line(first) or type(err).__name__
