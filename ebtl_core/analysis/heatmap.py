"""Per-cell energy-quantile heatmaps (the paper's Fig. 5b), rebuilt from the store.

Each step row of a transfer run with a teacher holds ``phi`` (the teacher's energy score of that state),
``familiar`` (ground truth: the state belongs to the sub-task the teacher knows) and, since schema 0003,
the agent's cell ``cell_x`` (column) / ``cell_y`` (row), counted from the top-left cell. A state's
*energy quantile* is the fraction of the teacher's own training-state scores (``energy_scores``) that
lie strictly below its ``phi``: 0 = less familiar-looking than every training state, 1 = more than all
of them; ``phi >= tau`` exactly when the quantile is at least ``q``. A heatmap is the mean quantile of
the states seen in each cell, one panel per set of states:

* ``source``: the teacher's own training states (its run's step rows, when it recorded them: the last
  ``train.score_states`` rows, the window its ``energy_scores`` come from);
* ``familiar`` / ``unfamiliar``: the transfer run's target states of the shared / the new sub-task.

Cells never visited (walls, counters) are NaN and drawn blank. Pure analysis: numpy, pandas and
matplotlib only (no torch, no envs; the Overcooked kitchens' sizes are written down here).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from ebtl_core.analysis.config import flat_config

#: The step columns a heatmap reads.
STEP_COLUMNS = ["phi", "familiar", "cell_x", "cell_y"]

#: Panel order and titles.
PANELS: dict[str, str] = {
    "source": "Source task: teacher's own training states",
    "familiar": "Target task: familiar sub-task",
    "unfamiliar": "Target task: unfamiliar sub-task",
}
DEFAULT_SCORE_STATES = 10_000  # train.score_states's default (ebtl_core/recipe.py)


def energy_quantiles(phi: Any, teacher_scores: Any) -> np.ndarray:
    """The fraction of ``teacher_scores`` strictly below each ``phi`` (float64; NaN where phi is NaN)."""
    scores = np.sort(np.asarray(teacher_scores, dtype=np.float64).reshape(-1))
    if scores.size == 0:
        raise ValueError("no teacher energy scores to take quantiles against")
    phi = np.asarray(phi, dtype=np.float64)
    out = np.searchsorted(scores, phi, side="left") / scores.size
    return np.where(np.isnan(phi), np.nan, out)


def cell_means(x: Any, y: Any, values: Any, grid_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``values`` per cell (x = column, y = row) on a ``(height, width)`` grid, and the count
    per cell; cells without a value are NaN in the means (count 0)."""
    h, w = (int(grid_shape[0]), int(grid_shape[1]))
    x, y = np.asarray(x, dtype=np.int64), np.asarray(y, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    outside = (x < 0) | (x >= w) | (y < 0) | (y >= h)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise ValueError(f"cell (x={int(x[i])}, y={int(y[i])}) lies outside the {h}x{w} grid (height x width)")
    flat = y * w + x
    count = np.bincount(flat, minlength=h * w).astype(np.float64)
    total = np.bincount(flat, weights=values, minlength=h * w)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / count, np.nan)
    return mean.reshape(h, w), count.reshape(h, w).astype(np.int64)


def _usable(frame: pd.DataFrame) -> pd.DataFrame:
    """Rows with a phi and a cell."""
    keep = frame["phi"].notna() & frame["cell_x"].notna() & frame["cell_y"].notna()
    return frame[keep.to_numpy(dtype=bool)]


def _set_map(frame: pd.DataFrame, scores: np.ndarray, shape) -> tuple[np.ndarray, int]:
    rows = _usable(frame)
    quantile = energy_quantiles(rows["phi"].to_numpy(dtype=np.float64), scores)
    mean, _ = cell_means(rows["cell_x"].to_numpy(dtype=np.int64), rows["cell_y"].to_numpy(dtype=np.int64), quantile, shape)
    return mean, len(rows)


def cell_quantiles_with_counts(steps_frame: pd.DataFrame, teacher_scores: Any, grid_shape: tuple[int, int], *,
                               source: pd.DataFrame | None = None,
                               source_shape: tuple[int, int] | None = None) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """:func:`cell_quantiles` plus the number of states behind each map."""
    scores = np.asarray(teacher_scores, dtype=np.float64).reshape(-1)
    maps: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    if source is not None and len(_usable(source)):
        maps["source"], counts["source"] = _set_map(source, scores, source_shape or grid_shape)
    familiar = steps_frame["familiar"]
    known = familiar.notna().to_numpy(dtype=bool)
    fam = familiar.fillna(False).to_numpy(dtype=bool)
    for name, sel in (("familiar", known & fam), ("unfamiliar", known & ~fam)):
        maps[name], counts[name] = _set_map(steps_frame[sel], scores, grid_shape)
    return maps, counts


def cell_quantiles(steps_frame: pd.DataFrame, teacher_scores: Any, grid_shape: tuple[int, int], *,
                   source: pd.DataFrame | None = None,
                   source_shape: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
    """Mean energy quantile per cell, ``(height, width)`` arrays indexed ``[y, x]`` (row, column).

    ``steps_frame`` has columns phi, familiar, cell_x, cell_y (``store.steps(run, STEP_COLUMNS)``);
    rows lacking phi or a cell are left out, rows with an unknown familiar label too. Keys, in panel
    order: ``"source"`` (only when ``source``, the teacher's own step rows, has usable rows; on
    ``source_shape``, default ``grid_shape``), ``"familiar"``, ``"unfamiliar"`` (always present; all NaN
    when the run saw no such state). ``teacher_scores``: the teacher's training-state energy scores."""
    return cell_quantiles_with_counts(steps_frame, teacher_scores, grid_shape, source=source, source_shape=source_shape)[0]


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_heatmaps(maps: Mapping[str, np.ndarray], out: Path, *, title: str | None = None,
                  counts: Mapping[str, int] | None = None, layout: bool = False) -> Path:
    """One panel per map (in :data:`PANELS` order, then any others), a shared colour scale 0..1 with one
    colorbar, unvisited (NaN) cells blank. Writes a PDF when ``out`` ends in ``.pdf``, else a PNG (with
    ``layout``, its panel layout beside it as ``.layout.json``); returns ``out``."""
    plt = _pyplot()
    from matplotlib import colormaps
    names = [k for k in PANELS if k in maps] + [k for k in maps if k not in PANELS]
    if not names:
        raise ValueError("no heatmaps to draw")
    cmap = colormaps["viridis"].with_extremes(bad="white")
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names) + 1.2, 4.4), squeeze=False, layout="constrained")
    image = None
    for ax, name in zip(axes[0], names):
        grid = np.asarray(maps[name], dtype=np.float64)
        image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0.0, vmax=1.0, origin="upper",
                          interpolation="nearest")
        label = PANELS.get(name, name)
        if counts is not None and name in counts:
            label += f"\n({counts[name]:,} states)" if counts[name] else "\n(no states)"
        ax.set_title(label, fontsize=9)
        h, w = grid.shape
        ax.set_xticks(range(w))
        ax.set_yticks(range(h))
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x (column)", fontsize=8)
        ax.set_ylabel("y (row)", fontsize=8)
        ax.set_facecolor("white")
    cbar = fig.colorbar(image, ax=list(axes[0]), shrink=0.85)
    cbar.set_label("mean energy quantile under the teacher\n(higher = more familiar)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pdf = out.suffix.lower() == ".pdf"   # no timestamps or versions: the same runs give the same bytes
    fig.savefig(out, dpi=120, format="pdf" if pdf else "png",
                metadata={"CreationDate": None, "Creator": None} if pdf else {"Software": None})
    plt.close(fig)
    if layout and not pdf:   # the panel layout beside the picture (report paper's figures all have one)
        import json
        out.with_suffix(".layout.json").write_text(json.dumps({"panels": len(names), "rows": 1, "cols": len(names)}),
                                                   encoding="utf-8")
    return out


def grid_shape_of(recipe_text: str, cells: pd.DataFrame | None = None) -> tuple[int, int]:
    """``(height, width)`` of a run's grid from its resolved recipe: its env family's ``grid_shape``
    of the recipe's env section (MiniGrid: side 2 * room_size + 3; Overcooked: the kitchen's size);
    a family without one, or not installed here: the smallest grid holding the recorded ``cells``."""
    import yaml

    from ebtl_core.envs import FAMILIES
    env = dict((yaml.safe_load(recipe_text) or {}).get("env") or {})
    fam = FAMILIES.get(env.get("family"))
    if fam is not None and fam.grid_shape is not None:
        # the stored recipe was validated when its run was made: read it without validating again
        try:
            return tuple(int(v) for v in fam.grid_shape(fam.config.model_construct(**env)))
        except (KeyError, AttributeError, TypeError, ValueError):
            pass   # a layout (or field) this install does not know: the recorded cells tell the grid
    if cells is None or cells.empty or cells["cell_x"].isna().all():
        raise ValueError(f"cannot tell the grid size of env family {env.get('family')!r}")
    return int(cells["cell_y"].max()) + 1, int(cells["cell_x"].max()) + 1


def _teacher_rows(store, teacher: dict) -> tuple[pd.DataFrame | None, tuple[int, int] | None]:
    """The teacher's own step rows of the window its energy scores come from, when it recorded them
    with phi and cells; else (None, None)."""
    rows = store.steps(int(teacher["id"]), STEP_COLUMNS)
    if rows.empty or rows["cell_x"].isna().all() or rows["phi"].isna().all():
        return None, None
    keep = flat_config(teacher["recipe_text"]).get("train.score_states", DEFAULT_SCORE_STATES)
    rows = rows.tail(int(keep))
    return rows, grid_shape_of(teacher["recipe_text"], rows)


def heatmap_for_run(store, run_ref, out: Path, layout: bool = False) -> Path:
    """Draw the per-cell energy-quantile heatmaps of a transfer run with a teacher to ``out`` (PNG, or
    PDF for a ``.pdf`` path) and return the path. Raises ``ValueError`` with one line when the run cannot
    give them (no teacher, no step rows, no phi, recorded without agent cells, ...); an unknown run is
    the store's own one-line ``StoreError``."""
    run = store.get_run(run_ref)
    rid = int(run["id"])
    if run["kind"] != "transfer" or run.get("teacher_run_id") is None:
        raise ValueError(f"run {rid} has no teacher, so no teacher energy quantiles to map; "
                         f"heatmaps need a transfer run that used a teacher")
    steps = store.steps(rid, STEP_COLUMNS)
    if steps.empty:
        raise ValueError(f"run {rid} has no step rows (was train.record_steps off?); rerun it with them to draw heatmaps")
    if steps["cell_x"].isna().all():
        raise ValueError(f"run {rid} was recorded without agent cells (before ebtl 0.2); rerun it to draw heatmaps")
    if steps["phi"].isna().all():
        raise ValueError(f"run {rid} has no teacher energy scores (phi) in its step rows; rerun it to draw heatmaps")
    teacher = store.get_run(int(run["teacher_run_id"]))
    scores = store.energy_scores(int(teacher["id"]))
    if scores.size == 0:
        raise ValueError(f"teacher run {teacher['id']} ({teacher['name']}) has no stored energy scores "
                         f"(did it finish?); heatmaps need them")
    shape = grid_shape_of(run["recipe_text"], steps)
    source, source_shape = _teacher_rows(store, teacher)
    maps, counts = cell_quantiles_with_counts(steps, scores, shape, source=source, source_shape=source_shape)
    title = f"{run['name']} ({run['env']}): energy quantiles under teacher {teacher['name']}"
    return plot_heatmaps(maps, out, title=title, counts=counts, layout=layout)
