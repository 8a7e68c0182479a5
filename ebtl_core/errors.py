"""Errors a user can fix, each with a one-line message (the CLI prints them without a traceback).
Torch-free, so read-only commands can catch them without importing the training stack."""


class RecipeError(ValueError):
    """A recipe that cannot be loaded or does not validate."""


class RunError(RuntimeError):
    """A run that cannot start or continue for a reason the user can fix."""


class CheckpointError(RunError):
    """A checkpoint that is missing, damaged, or not one ebtl may load."""


class EbtlWarning(UserWarning):
    """Something a user should see every time (the CLI prints it as one `warning:` line)."""


def did_you_mean(word: object, options, n: int = 3) -> str:
    """`` (did you mean 'x'?)`` naming the options closest to ``word`` (difflib, case aside), else ''."""
    import difflib
    options = [str(o) for o in options]
    lower = {o.lower(): o for o in options}
    close = difflib.get_close_matches(str(word).lower(), list(lower), n=n, cutoff=0.6)
    if not close:
        return ""
    return " (did you mean " + " or ".join(f"'{lower[c]}'" for c in close) + "?)"


def lookup_run(store, ref, kind: str | None = None) -> dict:
    """``store.get_run(ref)``; a run that is not there is a one-line RunError naming the database it
    searched and the run names closest to ``ref`` (those that start with it first: ``demo-teacher`` ->
    ``demo-teacher-s0``), among runs of ``kind`` when given."""
    try:
        return store.get_run(ref)
    except Exception as exc:  # noqa: BLE001 - the store's StoreError; anything but "no run" is passed on
        if not str(exc).startswith("no run "):
            raise
    names = [str(n) for n in store.list_runs(kind=kind, columns=["name"])["name"]]
    text = str(ref).strip()
    starts = [n for n in names if n.startswith(text)][:3]
    hint = (" (did you mean " + " or ".join(f"'{n}'" for n in starts) + "?)") if starts else did_you_mean(text, names)
    where = database_location(store)
    listing = f"ebtl list runs{' --kind ' + kind if kind else ''}"
    raise RunError(f"no run '{text}' in {where}{hint}; see `{listing}`") from None


def database_location(store) -> str:
    """A database for people: a SQLite file's path, else its URL (password masked)."""
    url = store.display_url
    return url.removeprefix("sqlite:///") if url.startswith("sqlite:///") else url
