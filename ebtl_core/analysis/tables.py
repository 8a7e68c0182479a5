"""Tables rebuilt from the store: per-run summaries and method comparisons over seeds.

Runs are pooled over seeds only when everything else about them is the same: the group of a run is
its full resolved configuration minus the seed (and its name), plus its teacher run, so q, decay,
teacher, budget and env are always apart. The keys that differ between the groups of a selection
become columns, so every row says what it is."""
from __future__ import annotations

import hashlib
import json
import warnings

import pandas as pd

from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.frame import RESULTS, identity, run_results
from ebtl_core.analysis.stats import SHARE, summarize
from ebtl_core.errors import EbtlWarning, lookup_run
from ebtl_core.methods.registry import method_order
from ebtl_core.recipe import marked_keys

#: recipe keys that never make two runs different experiments
NOT_CONFIG = ("seed", "name", "transfer.teacher", "train.threads", "train.record_flush")


class GroupError(ValueError):
    """A group of runs that must not be pooled (one line)."""


def config_of(run: dict) -> dict:
    """A run's configuration as dotted keys, minus what does not make it another experiment."""
    flat = flat_config(run["recipe_text"])
    execution = marked_keys(flat.get("env.family"))[1]
    cfg = {k: v for k, v in flat.items() if k not in NOT_CONFIG and k not in execution}
    cfg["teacher_run"] = run.get("teacher_run_id")
    return cfg


def config_key(cfg: dict) -> str:
    """A short stable hash of a configuration (config_of): runs of one key are seeds of one group."""
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:10]


def _cell(v):
    """A configuration value as a table cell (lists and mappings as their YAML-ish text)."""
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def varying_keys(configs: list[dict]) -> list[str]:
    """The configuration keys whose values differ between runs (method first, the rest sorted)."""
    keys = sorted({k for c in configs for k in c})
    vary = [k for k in keys if len({json.dumps(c.get(k), default=str) for c in configs}) > 1]
    return sorted(vary, key=lambda k: (k != "transfer.method", k))


def _varies_within_a_method(key: str, configs: list[dict]) -> bool:
    """A method's own setting (transfer.<method>.x) separates rows only where runs of that method
    differ in it; that other methods lack it is no difference (the method column says so)."""
    parts = key.split(".")
    if len(parts) < 3 or parts[0] != "transfer":
        return True
    values = {json.dumps(c.get(key), default=str) for c in configs if c.get("transfer.method") == parts[1]}
    return len(values) > 1


def distinguishing_keys(configs: list[dict], exclude=("transfer.method", "env.task", "env.variant")) -> list[str]:
    """The keys that tell the configurations of a selection apart, less ``exclude`` (shown elsewhere)."""
    return [k for k in varying_keys(configs) if k not in exclude and _varies_within_a_method(k, configs)]


def config_label(cfg: dict, keys: list[str], names: dict[str, str] | None = None) -> str:
    """``"key=value, ..."`` of ``keys`` in ``cfg`` (``names``: their column names), leaving out the keys
    that do not apply to it (None)."""
    return ", ".join(f"{(names or {}).get(k, k)}={cfg[k]}" for k in keys if cfg.get(k) is not None)


def short_names(keys: list[str]) -> dict[str, str]:
    """Column names for configuration keys: the last segment where it is unambiguous."""
    last = [k.split(".")[-1] for k in keys]
    return {k: (l if last.count(l) == 1 and l not in ("method",) else k) for k, l in zip(keys, last)}


def transfer_runs(store, env: str | None = None, recipe: str | None = None, runs: list[str] | None = None,
                  status: str = "finished", teacher: str | None = None, kind: str | None = "transfer",
                  method: str | None = None, tags: dict | None = None) -> pd.DataFrame:
    """The runs a report covers: ``runs`` by id or name, else every ``status`` run of ``kind`` (None:
    teachers too) that matches ``env``, ``recipe``, ``method`` and (id or name of) ``teacher``; either
    way only those with every tag of ``tags`` ({key: value, or None for any value})."""
    if runs:
        chosen = pd.DataFrame([lookup_run(store, r) for r in runs])
        if tags:
            tagged = set(store.list_runs(tags=tags, columns=["id"])["id"])
            chosen = chosen[chosen["id"].isin(tagged)].reset_index(drop=True)
        return chosen[chosen["method"] == method].reset_index(drop=True) if method is not None else chosen
    chosen = store.list_runs(kind=kind, status=status, env=env, recipe=recipe, method=method, tags=tags)
    if teacher is not None:
        chosen = chosen[chosen["teacher_run_id"] == lookup_run(store, teacher, "teacher")["id"]].reset_index(drop=True)
    return chosen


def _pool_teacher_seeds(store, records: list[dict], configs: list[dict]) -> None:
    """Each student's teacher as its teacher's configuration less the seed (``teacher_config``: the
    keys that tell the selection's teachers apart), so students of teachers that differ only in their
    seed are seeds of one group."""
    tcfg = {int(t): config_of(store.get_run(int(t))) for t in {r.get("teacher_run_id") for r in records} if pd.notna(t)}
    keys = distinguishing_keys(list(tcfg.values()), exclude=())
    label = {t: config_label(c, keys) or "one configuration" for t, c in tcfg.items()}
    for run, cfg in zip(records, configs):
        t = run.get("teacher_run_id")
        if pd.notna(t):   # the row's teacher becomes its configuration, not a run
            cfg["teacher_run"] = None
            cfg["teacher_config"] = label[int(t)]
            run["teacher_run_id"] = None


def run_summaries(store, runs: pd.DataFrame, guidance: bool = True, pool_teacher_seeds: bool = False) -> pd.DataFrame:
    """One row per run: method, seed, its configuration group and the keys that vary across the
    selection, AUC, final return, and (with step records) guidance figures; the per-run fields are
    ``frame.run_frame``'s (q: the run's stored quantile). ``pool_teacher_seeds``: a student's teacher
    counts by its configuration less the seed, not by its run."""
    rows = []
    records = runs.to_dict("records")
    configs = [config_of(r) for r in records]
    if pool_teacher_seeds:
        _pool_teacher_seeds(store, records, configs)
    vary = distinguishing_keys(configs)
    names = short_names(vary)
    wanted = (*RESULTS, "guided_fraction", "correct_rate") if guidance else RESULTS
    for run, cfg in zip(records, configs):
        own = identity(run)
        row = {"id": own["id"], "name": own["name"], "env": own["env"], "method": own["method"], "q": own["q"],
               "seed": own["seed"], "teacher": run.get("teacher_run_id"), "steps": own["steps"], "group": config_key(cfg),
               **{names[k]: _cell(cfg.get(k)) for k in vary}, **run_results(store, int(run["id"]), wanted),
               "family": own["family"]}   # last: what the intervals are cut to (compare_methods)
        rows.append(row)
    df = pd.DataFrame(rows)
    if not df.empty:
        if df["final_success"].isna().all():   # an env that records no success rate: no such column
            df = df.drop(columns="final_success")
        df["_order"] = df["method"].map(method_order)
        df = df.sort_values(["env", "_order", "seed"]).drop(columns="_order").reset_index(drop=True)
    return df


VALUE_COLUMNS = ("auc", "final_return", "final_success", "guided_fraction", "correct_rate")


def check_groups(summaries: pd.DataFrame) -> None:
    """Refuse a group whose runs reached different budgets; warn when a group repeats a seed."""
    for _, g in summaries.groupby("group"):
        if g["steps"].nunique() > 1:
            raise GroupError(f"runs {', '.join(g['name'].astype(str))} share a configuration but reached different "
                             f"budgets ({', '.join(map(str, sorted(g['steps'].unique())))} steps); finish or resume "
                             f"them first, or pick runs with --run")
        seeds = g["seed"]
        if seeds.duplicated().any():
            dup = int(seeds[seeds.duplicated()].iloc[0])
            twice = ", ".join(g.loc[seeds == dup, "name"].astype(str))
            warnings.warn(f"runs {twice} are the same configuration with the same seed {dup}; both are pooled "
                          f"(pick one with --run)", EbtlWarning, stacklevel=2)


def group_columns(summaries: pd.DataFrame) -> list[str]:
    """What tells a group apart in a table: env, method, then the varying configuration keys."""
    fixed = ("id", "name", "env", "family", "method", "q", "seed", "teacher", "steps", "group", *VALUE_COLUMNS)
    return ["env", "method", *[c for c in summaries.columns if c not in fixed], "q", "teacher", "steps"]


#: the per-run values that are shares (of steps, of teacher actions, of episodes): cut to [0, 1]
SHARE_COLUMNS = ("final_success", "guided_fraction", "correct_rate", "correct_of_steps", "incorrect_of_steps")


def value_bounds(families) -> dict[str, tuple[float, float]]:
    """Per-run value -> the range its intervals are cut to: the shares, and the evaluation return, its
    AUC and final value within the range the runs' env families (``families``: their names) declare
    for ``mean_return``, where they agree on one. Every table of ebtl (pages, `report compare`) cuts
    with it."""
    from ebtl_core.envs import family_record
    returns = {family_record(f).eval_bounds.get("mean_return") for f in pd.Series(families, dtype=object).dropna().unique()}
    ret = returns.pop() if len(returns) == 1 else None
    return {**dict.fromkeys(SHARE_COLUMNS, SHARE),
            **({key: ret for key in ("mean_return", "auc", "final_return")} if ret else {})}


def compare_methods(summaries: pd.DataFrame) -> pd.DataFrame:
    """Mean (with std) and IQM over seeds of each configuration group's AUC, final return and
    guidance figures, each with its 95% t interval (the paper report's: it holds its coverage with 3
    to 10 seeds; the shares' cut to [0, 1], the AUC's and final return's to the range of the runs'
    evaluation return where their env families agree on one): one row per group, never pooled across
    configurations, with its seed count."""
    if summaries.empty:
        return summaries
    check_groups(summaries)
    values = [c for c in VALUE_COLUMNS if c in summaries]
    by = group_columns(summaries)
    out = summarize(summaries, ["group", *by], values, method="t",
                    bounds=value_bounds(summaries["family"] if "family" in summaries else []))
    out["_order"] = out["method"].map(method_order)
    return out.sort_values(["env", "_order", *by[2:]], na_position="first").drop(columns=["_order", "group"]).reset_index(drop=True)


#: what `report compare` shows in a terminal by default (the rest: --columns, or json/csv)
DEFAULT_COLUMNS = ("method", "teacher", "seeds", "auc", "final_return", "correct_rate")


def display_table(table: pd.DataFrame, teacher_names: dict, columns: list[str] | None = None) -> pd.DataFrame:
    """A compact view of ``compare_methods``: names instead of ids, each value as 'mean [low, high]',
    the configuration keys that vary between rows, then the default (or the chosen) columns."""
    out = pd.DataFrame(index=table.index)
    fixed = {"env", "method", "q", "teacher", "steps", "seeds"}
    value_cols = {c.rsplit("_", 1)[0] for c in table.columns if c.endswith("_mean")}
    varying = [c for c in table.columns if c not in fixed and not any(c.startswith(v + "_") for v in value_cols)
               and c != "group" and table[c].nunique(dropna=False) > 1]
    wanted = list(columns) if columns else [c for c in DEFAULT_COLUMNS if c in value_cols or c in table.columns]
    if not columns:
        wanted[1:1] = [c for c in ("q", *varying) if c in table.columns and table[c].notna().any() and c not in wanted]
        if table["env"].nunique() > 1:
            wanted.insert(0, "env")
        if table["teacher"].nunique(dropna=True) <= 1:   # one teacher: the title can say it, not every row
            wanted.remove("teacher")
    for c in wanted:
        if c in value_cols:
            out[c] = [f"{m:.2f} [{lo:.2f}, {hi:.2f}]" if lo == lo else (f"{m:.2f}" if m == m else "")
                      for m, lo, hi in zip(table[f"{c}_mean"], table[f"{c}_mean_low"], table[f"{c}_mean_high"])]
        elif c == "teacher":
            out[c] = table[c].map(lambda t: teacher_names.get(int(t), str(t)) if t == t and t is not None else "")
        elif c in table.columns:
            out[c] = table[c]
        else:
            raise KeyError(c)
    return out.reset_index(drop=True)
