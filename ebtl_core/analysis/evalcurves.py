"""Evaluation curves of runs: one key of their evaluations (``mean_return`` or a family's extra key
such as Overcooked's ``correct_deliveries``) per run, on a shared step grid; that key's AUC and final
value; and the configurations of a table of runs as a legend names them (one curve each, never
pooled across configurations)."""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pandas as pd

from ebtl_core.analysis.figures import method_name
from ebtl_core.analysis.metrics import curve_auc, final_return
from ebtl_core.methods.registry import method_order


def series(evals: pd.DataFrame, key: str = "mean_return") -> pd.DataFrame:
    """A run's evaluations with ``mean_return`` replaced by ``key``'s values (NaN where not recorded)."""
    if key == "mean_return" or evals.empty:
        return evals
    values = evals["extra"].map(lambda d: (d or {}).get(key, np.nan))
    out = evals.assign(mean_return=pd.to_numeric(values, errors="coerce"))
    return out[out["mean_return"].notna()]   # an evaluation without the key is no point of its curve


def curves(store, runs: pd.DataFrame, points: int = 40, key: str = "mean_return"):
    """Per-run evaluation curves of ``key`` interpolated on a common step grid: (grid, [runs, points]);
    a run that never recorded ``key`` has no curve (its row is left out)."""
    evs = [e for e in (series(store.evaluations(int(r)), key) for r in runs["id"]) if len(e)]
    if not evs:   # no run recorded the key: no curve
        return np.zeros(0), np.zeros((0, points))
    hi = min(e["step"].max() for e in evs)
    grid = np.linspace(0, hi, points)
    ys = [np.interp(grid, e["step"].to_numpy(float), e["mean_return"].to_numpy(float)) for e in evs]
    return grid, np.array(ys)


def results(store, run_id: int, key: str) -> dict[str, float]:
    """``key``'s AUC (mean over training, trapezoids) and final value of one run."""
    e = series(store.evaluations(int(run_id)), key)
    return {"auc": curve_auc(e), "final": final_return(e)}


def q_text(table: pd.DataFrame, method: str, q, sep: str) -> str:
    """`` q=0.2`` for a legend: a run's stored quantile, left out where every run of its method in
    ``table`` has the same one (action advising's -1: the method's name says it)."""
    if q is None or q != q:
        return ""
    own = table.loc[table["method"] == method, "q"].dropna().unique()
    return "" if len(own) == 1 and q == -1 else f"{sep}q={q:g}"


#: a method's k-th curve: these line styles, then a marker past them
STYLES = ["-", "--", ":", "-."]
MARKERS = ["o", "s", "^", "v", "D", "x"]


def configurations(table: pd.DataFrame, runs: pd.DataFrame) -> Iterator[tuple[str, str, dict, pd.DataFrame]]:
    """(legend label, method, line style kwargs, its rows of ``runs``) per configuration (method, q,
    decay, variant) of ``runs`` (rows of ``table``, the report's run table: what q labels read), in
    the tables' method order."""
    groups = sorted(runs.groupby(["method", "q", "decay", "variant"], dropna=False),
                    key=lambda kv: (method_order(kv[0][0]), str(kv[0][1:])))
    seen: dict[str, int] = {}
    for (method, q, decay, variant), g in groups:
        label = method_name(method) + q_text(table, method, q, " ")
        if len({str(d) for (m, _, d, _), _ in groups if m == method}) > 1 and decay == decay and decay is not None:
            label += f", decay {decay:.0%}"
        label += f", {variant}" if variant else ""
        k = seen.get(method, 0)
        seen[method] = k + 1
        style = {"linestyle": STYLES[k % len(STYLES)],
                 "marker": None if k < len(STYLES) else MARKERS[(k - len(STYLES)) % len(MARKERS)]}
        yield label, method, style, g


def of_teacher(table: pd.DataFrame, teacher) -> pd.DataFrame:
    """The rows of ``table`` (one env's runs) a teacher's panel shows: its students, runs without a
    teacher, and no-transfer runs: its own, else those of the lowest-id other teacher that has them
    for the students' settings and budgets (no transfer never asks its teacher, so its training is the
    same under any; only its recorded phi differs): a study that trains no transfer beside one teacher
    is then compared under every teacher."""
    own = table[(table["teacher"] == teacher) | table["teacher"].isna()]
    if (own["method"] == "none").any():
        return own
    students = own[own["method"] != "none"]
    none = table[(table["method"] == "none") & table["teacher"].notna()
                 & table["setting"].isin(students["setting"]) & table["steps"].isin(students["steps"])]
    if none.empty:
        return own
    return pd.concat([own, none[none["teacher"] == none["teacher"].min()]])


def baseline(rows: pd.DataFrame, g: pd.DataFrame) -> pd.DataFrame:
    """The no-transfer runs of ``rows`` that are the baseline of configuration ``g``: the same setting
    (every non-method key that tells runs apart) and budget, as the transfer grid pairs them."""
    none = rows[rows["method"] == "none"]
    return none[none["setting"].isin(g["setting"]) & none["steps"].isin(g["steps"])]
