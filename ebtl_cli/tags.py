"""`ebtl tag RUN key=value ... [--remove KEY]` and `ebtl note RUN TEXT`: a run's metadata (tags and
note), which never changes its identity (the resolved recipe); and the `--tag` option the listing,
report and export commands filter by."""
from __future__ import annotations

import shlex
from typing import Optional

import typer

from ebtl_cli.common import DbOption, UserError, console, user_errors

TagFilterOption = typer.Option(None, "--tag", help="only runs with this tag: key=value, or key for any value "
                               "(repeatable: every one must match; `ebtl tag RUN key=value` sets them)")
TagStartOption = typer.Option(None, "--tag", help="tag the new run: key=value (repeatable); metadata, not part of the "
                              "run's identity (`ebtl tag` changes them later)")
NoteStartOption = typer.Option(None, "--note", help="a note about the run (shown by `ebtl show run`; `ebtl note` "
                               "changes it); metadata, not part of the run's identity")


def tag_pairs(texts: Optional[list[str]], *, bare: bool = False, option: str = "--tag") -> dict[str, Optional[str]]:
    """``key=value`` texts (``bare``: also a lone ``key``, any value) as {key: value}, each checked by the
    tag rules; a key given twice is refused. Empty when none are given."""
    from ebtl_core.recipe import shown
    from ebtl_core.store import StoreError, parse_tag
    out: dict[str, Optional[str]] = {}
    for text in texts or []:
        try:
            key, value = parse_tag(text, bare=bare)
        except StoreError as exc:
            raise UserError(f"{option} {shown(text, 80)}: {exc}") from None  # bounded: the text may be huge
        if key in out:
            raise UserError(f"{option}: tag '{key}' is given twice")
        out[key] = value
    return out


def checked_note(note: Optional[str]) -> Optional[str]:
    """``--note``: checked before anything is written (an empty or oversized note is one error line)."""
    if note is None:
        return None
    from ebtl_core.store import StoreError, check_note
    try:
        return check_note(note)
    except StoreError as exc:
        raise UserError(f"--note: {exc}") from None


def _writable_store(db: Optional[str]):
    """The database opened for writing; a SQLite file that does not exist is refused (tagging creates
    no database)."""
    from ebtl_cli.common import sqlite_file
    from ebtl_core.store import Store, resolve_db_url
    url = resolve_db_url(db)
    file = sqlite_file(url)
    if file is not None and not file.exists():
        raise UserError(f"no database at {file}; train a run first or pass --db")
    return Store.open(url)


def tags_text(tags: dict) -> str:
    """``a=1, b=x`` (sorted by key); ``-`` for none."""
    return ", ".join(f"{k}={v}" for k, v in sorted(tags.items())) or "-"


def tag(
    run: str = typer.Argument(..., help="run id or name"),
    pairs: Optional[list[str]] = typer.Argument(None, help="key=value tags to set (a key that has a value gets the new one)"),
    remove: Optional[list[str]] = typer.Option(None, "--remove", "-r", help="remove this tag (repeatable)"),
    db: Optional[str] = DbOption,
):
    """Set or remove a run's tags (key=value; filter by them with --tag in `ebtl list runs`, `report
    compare`, `export`). Without tags or --remove, print the run's tags. Tags are metadata: they never
    change the run's identity. All changes are one transaction: on any error nothing changes."""
    with user_errors():
        from ebtl_core.errors import lookup_run
        values = tag_pairs(pairs, option="tag")
        keys = list(dict.fromkeys(remove or []))
        if keys:
            from ebtl_core.store import StoreError, check_tag
            for k in keys:
                try:
                    check_tag(k)
                except StoreError as exc:
                    raise UserError(f"--remove {k}: {exc}") from None
        with _writable_store(db) if values or keys else _read(db) as store:
            info = lookup_run(store, run)
            tags = store.update_tags(info["name"], set=values, remove=keys) if values or keys else store.tags(info["id"])
        console.print(f"run {info['id']} ({info['name']}) tags: {tags_text(tags)}", highlight=False, markup=False,
                      soft_wrap=True)


def _read(db):
    from ebtl_cli.common import read_store
    return read_store(db)


def note(
    run: str = typer.Argument(..., help="run id or name"),
    text: Optional[str] = typer.Argument(None, help="the note (replaces the run's note); leave out to print it"),
    clear: bool = typer.Option(False, "--clear", help="remove the run's note"),
    db: Optional[str] = DbOption,
):
    """Set, print or clear a run's note (metadata, shown by `ebtl show run`; never part of its identity)."""
    with user_errors():
        from ebtl_core.errors import lookup_run
        if clear and text is not None:
            raise UserError("give a note or --clear, not both")
        if text is not None:
            checked_note(text)
        with _writable_store(db) if clear or text is not None else _read(db) as store:
            info = lookup_run(store, run)
            if clear or text is not None:
                store.set_note(info["id"], text)
        what = f"run {info['id']} ({info['name']})"
        if clear:
            console.print(f"{what}: note cleared", highlight=False, markup=False)
        elif text is not None:
            console.print(f"{what}: note set (`ebtl show run {shlex.quote(info['name'])}` shows it)", highlight=False,
                          markup=False, soft_wrap=True)
        else:
            console.print(info.get("note") or f"{what} has no note", highlight=False, markup=False, soft_wrap=True)
