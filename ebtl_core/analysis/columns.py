"""Columns of a run listing beyond the stored run fields: tags, recipe keys and per-run results.

``ebtl list runs --columns`` and ``ebtl export runs --columns`` (and ``ebtl_core.api``) name columns of
four kinds, in any order:

* a stored run field: ``id``, ``name``, ``kind``, ``method``, ``seed``, ``status``, ``note``, ... (and
  ``stored_status``), read by ``Store.run_records`` / ``Store.list_runs`` as the default listing is;
* ``tags`` (every tag, ``key=value, ...``) or ``tag:KEY`` (one tag's value);
* a computed result of the run (:data:`COMPUTED`): ``auc`` and ``final_return`` of its evaluations,
  ``final_success``, and ``guided_fraction`` / ``correct_rate`` of its step records (as ``report
  compare --per-run`` computes them);
* any other name: a dotted key of the run's stored resolved recipe (``ppo.lr``, ``transfer.ebtl.q``;
  :func:`~ebtl_core.analysis.config.flat_config`), empty where a run's recipe has no such key.

Only what is asked for is read: recipes when a recipe key is named, evaluations when a result is.
Imports nothing heavy itself (numpy / pandas / yaml come with the metric or recipe readers, when used).
"""
from __future__ import annotations

import json
from typing import Any, Sequence

from ebtl_core.errors import did_you_mean
from ebtl_core.store import models as m

#: per-run results: what each is (the column help and the unknown-column message)
COMPUTED = {
    "auc": "mean evaluation return over training (area under the curve / its step span)",
    "final_return": "the last evaluation's mean return",
    "final_success": "the last evaluation's success rate (where the env records one)",
    "guided_fraction": "share of training steps the teacher acted in (students with a teacher)",
    "correct_rate": "share of the teacher's steps that were in familiar states",
}
TAGS = "tags"
TAG_PREFIX = "tag:"
#: stored run fields a listing may name (the runs table, and the derived status's stored value)
STORED = tuple(c.name for c in m.runs.columns) + ("stored_status",)


class ColumnError(ValueError):
    """A column that is none of the four kinds (one line, with the known ones and did you mean)."""


def parse(text: str | Sequence[str]) -> list[str]:
    """``"name,ppo.lr, auc"`` (or a list of names) as a list of names, in order, duplicates dropped; an
    empty list is refused."""
    items = text.split(",") if isinstance(text, str) else [str(c) for c in text]
    names = list(dict.fromkeys(c.strip() for c in items if c.strip()))
    if not names:
        raise ColumnError("no columns given; name some, e.g. --columns name,method,seed,ppo.lr,auc")
    return names


def kind_of(name: str) -> str:
    """``stored``, ``tags``, ``tag``, ``computed`` or ``recipe``."""
    if name in STORED:
        return "stored"
    if name == TAGS:
        return "tags"
    if name.startswith(TAG_PREFIX):
        return "tag"
    if name in COMPUTED:
        return "computed"
    return "recipe"


def stored_columns(names: Sequence[str]) -> list[str]:
    """The stored run fields to read for ``names``: those named, ``id`` (tags, results) and
    ``recipe_text`` (recipe keys) when needed."""
    kinds = {kind_of(n) for n in names}
    read = [n for n in names if kind_of(n) == "stored"]
    if kinds - {"stored"} and "id" not in read:
        read.append("id")
    if "recipe" in kinds and "recipe_text" not in read:
        read.append("recipe_text")
    return read


def _cell(value: Any) -> Any:
    """A recipe value as one cell: lists and mappings as JSON text."""
    return json.dumps(value, default=str) if isinstance(value, (list, dict)) else value


def recipe_keys(configs: Sequence[dict]) -> list[str]:
    """Every recipe key of ``configs`` (flat), in order of first appearance, less those named like a
    stored run field (``kind``, ``name``, ``seed``: the run's own field is that column)."""
    keys = dict.fromkeys(k for c in configs for k in c)
    return [k for k in keys if k not in STORED]


def configs_of(records: Sequence[dict]) -> list[dict]:
    """Each record's stored resolved recipe as dotted keys (``flat_config``; {} for none)."""
    from ebtl_core.analysis.config import flat_config
    out = []
    for rec in records:
        text = rec.get("recipe_text")
        try:
            out.append(flat_config(text) if text else {})
        except Exception:  # noqa: BLE001 - an unreadable stored recipe shows as empty cells, not a crash
            out.append({})
    return out


def _known(configs: Sequence[dict], tag_keys: Sequence[str]) -> list[str]:
    return [*STORED, TAGS, *(TAG_PREFIX + k for k in tag_keys), *COMPUTED, *recipe_keys(configs)]


def _unknown(name: str, configs: Sequence[dict], tag_keys: Sequence[str], runs: int) -> ColumnError:
    hint = did_you_mean(name, _known(configs, tag_keys))
    keys = recipe_keys(configs)
    example = ", ".join(k for k in ("ppo.lr", "transfer.ebtl.q", "train.steps") if k in keys) or ", ".join(keys[:2])
    recipes = (f"a recipe key of these runs ({len(keys)}, e.g. {example}; `ebtl show run RUN` shows a recipe)"
               if keys else "a recipe key")
    where = "the tags" if name.startswith(TAG_PREFIX) else "the recipes"
    return ColumnError(f"no column '{name}'{hint} in {where} of the {runs} run{'s' * (runs != 1)} listed; columns: "
                       f"{', '.join(STORED)}; {TAGS}, {TAG_PREFIX}KEY; {', '.join(COMPUTED)}; or {recipes}")


def values(store, records: Sequence[dict], names: Sequence[str]) -> dict[str, list]:
    """The cells of every column of ``names`` that is not a stored run field, one per record (records:
    dicts with ``id`` and, for recipe keys, ``recipe_text``, as :func:`stored_columns` reads). A recipe
    key that no record's recipe has, or a ``tag:KEY`` that no record has, is refused
    (:class:`ColumnError`, with did you mean) unless there are no records."""
    kinds = {n: kind_of(n) for n in names}
    out: dict[str, list] = {}
    wanted = set(kinds.values())
    tags: dict[int, dict] = {}
    if wanted & {"tags", "tag", "recipe"}:
        tags = store.tags_of([int(r["id"]) for r in records]) if records else {}
    configs: list[dict] = configs_of(records) if "recipe" in wanted else []
    tag_keys = sorted({k for t in tags.values() for k in t})
    for name, kind in kinds.items():
        if kind == "recipe":
            if records and not any(name in c for c in configs):
                raise _unknown(name, configs, tag_keys, len(records))
            out[name] = [_cell(c.get(name)) for c in configs]
        elif kind == "tags":
            out[name] = [", ".join(f"{k}={v}" for k, v in tags.get(int(r["id"]), {}).items()) for r in records]
        elif kind == "tag":
            if records and name[len(TAG_PREFIX):] not in tag_keys:
                raise _unknown(name, configs or configs_of(records), tag_keys, len(records))
            out[name] = [tags.get(int(r["id"]), {}).get(name[len(TAG_PREFIX):]) for r in records]
    computed = [n for n, k in kinds.items() if k == "computed"]
    if computed:
        results = [results_of(store, int(r["id"]), computed) for r in records]
        for name in computed:
            out[name] = [res[name] for res in results]
    return out


def results_of(store, run_id: int, names: Sequence[str] = tuple(COMPUTED)) -> dict[str, float]:
    """The computed results ``names`` of one run (NaN where it has none): ``frame.run_results``, the
    per-run fields ``report compare`` and ``report paper`` read."""
    from ebtl_core.analysis.frame import run_results
    return run_results(store, int(run_id), list(names))
