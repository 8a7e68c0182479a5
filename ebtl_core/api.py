"""The results database from Python (a notebook, a script): thin functions over the store and the
analysis, returning pandas DataFrames. docs/api.md walks through every one on a tiny database.

    from ebtl_core import api

    db = api.open("ebtl.db")                      # read-only by default; None: EBTL_DB, else ./ebtl.db
    runs = api.runs(db, kind="transfer", tags={"owner": "me"}, columns=["ppo.lr", "auc"])
    curve = api.curves(db, "alt_goal-ebtl-s0")    # its evaluations: step, mean_return, success_rate, ...
    steps = api.steps(db, "alt_goal-ebtl-s0", ["phi", "guided"])
    table = api.summary(db, study="studies/alt_goal_main.yaml")   # `ebtl report compare` as a frame
    db.close()                                    # or: with api.open(...) as db: ...

``db`` is a :class:`ebtl_core.store.Store`: everything it has (``db.metrics(run_id)``,
``db.episodes(run_id)``, ``db.get_run(ref)``, ...; docs/database.md) is there too. A run is named by
id or name everywhere. Nothing here imports torch.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

if TYPE_CHECKING:
    import pandas as pd

    from ebtl_core.store import Store

__all__ = ["open", "runs", "run", "tags", "curves", "steps", "summary", "results"]


def open(url: str | None = None, readonly: bool = True) -> "Store":  # noqa: A001 - api.open reads as it should
    """The results database at ``url`` (a SQLAlchemy URL or a SQLite file path; None: env EBTL_DB,
    else ./ebtl.db). ``readonly`` (the default): never writes or migrates, and a SQLite file must
    exist; ``readonly=False`` to tag runs (``db.set_tags``, ``db.set_note``) or write otherwise. A
    context manager; ``close()`` it when done."""
    from ebtl_core.store import Store
    return Store.open(url, readonly=readonly)


def _tag_filter(tags) -> dict | None:
    """{key: value or None}, or ``["key=value", "key"]`` as the CLI's --tag takes them."""
    if not tags:
        return None
    if isinstance(tags, Mapping):
        return dict(tags)
    from ebtl_core.store import parse_tag
    return dict(parse_tag(t, bare=True) for t in ([tags] if isinstance(tags, str) else tags))


def runs(db: "Store", *, kind: str | None = None, status: str | Sequence[str] | None = None, recipe: str | None = None,
         method: str | None = None, env: str | None = None, tags: Mapping[str, str | None] | Sequence[str] | None = None,
         columns: Sequence[str] | None = None, recipe_columns: bool = False) -> "pd.DataFrame":
    """Runs, oldest first, as ``ebtl list runs`` selects them (same filters; ``tags``: {key: value}, a
    value of None for the key with any value, or ``["key=value", ...]``).

    By default every stored run field but ``recipe_text``, then ``tags`` (a dict per run). ``columns``:
    exactly these, named as ``ebtl list runs --columns`` names them (run fields, ``tags``, ``tag:KEY``,
    ``auc``, ``final_return``, ``final_success``, ``guided_fraction``, ``correct_rate``, any dotted
    recipe key). ``recipe_columns``: the default columns, then every key of the runs' resolved recipes."""
    from ebtl_core.analysis import columns as cols
    filters = dict(kind=kind, status=status, recipe=recipe, method=method, env=env, tags=_tag_filter(tags))
    if columns is not None:
        names = cols.parse(list(columns))
        frame = db.list_runs(**filters, columns=cols.stored_columns(names))
        records = frame.to_dict("records")
        for name, cells in cols.values(db, records, names).items():
            frame[name] = cells
        return frame[names]
    frame = db.list_runs(**filters)
    records = frame.to_dict("records")
    of = db.tags_of(frame["id"].tolist()) if len(frame) else {}
    frame["tags"] = [of.get(int(i), {}) for i in frame["id"]]
    if recipe_columns:
        configs = cols.configs_of(records)
        for key in cols.recipe_keys(configs):
            frame[key] = [cols._cell(c.get(key)) for c in configs]
    return frame.drop(columns=["recipe_text"])


def run(db: "Store", ref: int | str) -> dict:
    """One run's stored fields (``ebtl show run``'s), its ``tags`` added; an unknown run is a one-line
    RunError naming the closest run names."""
    from ebtl_core.errors import lookup_run
    info = lookup_run(db, ref)
    info["tags"] = db.tags(int(info["id"]))
    return info


def tags(db: "Store", ref: int | str) -> dict[str, str]:
    """Run ``ref``'s tags, {key: value}."""
    from ebtl_core.errors import lookup_run
    return db.tags(int(lookup_run(db, ref)["id"]))


def curves(db: "Store", ref: int | str) -> "pd.DataFrame":
    """Run ``ref``'s evaluations (the learning curve of the policy alone): step, episodes, mean_return,
    std_return, success_rate, extra, one row per evaluation in step order."""
    from ebtl_core.errors import lookup_run
    return db.evaluations(int(lookup_run(db, ref)["id"])).drop(columns=["id", "run_id"])


def steps(db: "Store", ref: int | str, columns: Sequence[str] | None = None, *, start: int | None = None,
          stop: int | None = None) -> "pd.DataFrame":
    """Run ``ref``'s step records (``Store.steps``): global_step, env_index, then ``columns`` (None:
    every step column), global steps in [start, stop)."""
    from ebtl_core.errors import lookup_run
    return db.steps(int(lookup_run(db, ref)["id"]), None if columns is None else list(columns), start=start, stop=stop)


def results(db: "Store", ref: int | str) -> dict[str, float]:
    """Run ``ref``'s results: auc, final_return, final_success, guided_fraction, correct_rate (NaN
    where it has none), as ``report compare --per-run`` computes them."""
    from ebtl_core.analysis.columns import results_of
    from ebtl_core.errors import lookup_run
    return results_of(db, int(lookup_run(db, ref)["id"]))


def summary(db: "Store", *, study: str | Path | None = None, env: str | None = None, recipe: str | None = None,
            runs: Sequence[str | int] | None = None, teacher: str | None = None, method: str | None = None,
            tags: Mapping[str, str | None] | Sequence[str] | None = None, per_run: bool = False,
            pool_teacher_seeds: bool = False) -> "pd.DataFrame":
    """``ebtl report compare`` as a frame: the finished transfer runs the filters pick (a study's, when
    ``study`` is given; the others narrow them), one row per configuration with each value's mean,
    std, IQM and 95% t interval over seeds (``auc_mean``, ``auc_mean_low``, ...; the frame
    ``report compare --format json`` prints), or with ``per_run`` one row per run."""
    from ebtl_core.analysis.tables import compare_methods, run_summaries, transfer_runs
    tag_filter = _tag_filter(tags)
    if study is not None:
        from ebtl_core.studies import load_study, study_runs
        chosen = study_runs(load_study(study), db)
        chosen = chosen[chosen["kind"] == "transfer"] if not chosen.empty else chosen
        if any(f is not None for f in (env, recipe, runs, teacher, method, tag_filter)) and not chosen.empty:
            picked = transfer_runs(db, env=env, recipe=recipe, runs=list(runs) if runs else None, teacher=teacher,
                                   method=method, tags=tag_filter)
            chosen = chosen[chosen["id"].isin(set(picked["id"]) if not picked.empty else set())]
        chosen = chosen.reset_index(drop=True)
    else:
        chosen = transfer_runs(db, env=env, recipe=recipe, runs=[str(r) for r in runs] if runs else None,
                               teacher=teacher, method=method, tags=tag_filter)
    summaries = run_summaries(db, chosen, pool_teacher_seeds=pool_teacher_seeds)
    return summaries if per_run else compare_methods(summaries)
