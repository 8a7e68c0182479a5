"""Per-cell energy-quantile heatmaps (paper Fig. 5b): quantiles and cell means on hand-made frames,
the figure, and heatmap_for_run on a tiny real teacher + EBTL transfer run through the CLI."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.analysis.heatmap import (
    cell_means,
    cell_quantiles,
    cell_quantiles_with_counts,
    energy_quantiles,
    grid_shape_of,
    heatmap_for_run,
    plot_heatmaps,
)
from ebtl_core.store import Store

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def test_energy_quantile_is_the_fraction_of_teacher_scores_below():
    scores = np.array([4.0, 1.0, 3.0, 2.0])  # unsorted on purpose
    q = energy_quantiles([0.5, 1.0, 2.5, 4.0, 9.0, np.nan], scores)
    assert q[:5].tolist() == [0.0, 0.0, 0.5, 0.75, 1.0] and np.isnan(q[5])
    # phi >= tau_q exactly when the quantile >= q (tau = an order statistic of the scores)
    assert energy_quantiles([2.0], scores)[0] == 0.25
    with pytest.raises(ValueError):
        energy_quantiles([1.0], [])


def test_cell_means_and_bounds():
    mean, count = cell_means([0, 0, 2], [1, 1, 0], [0.2, 0.4, 1.0], (2, 3))
    assert mean.shape == (2, 3) and count.tolist() == [[0, 0, 1], [2, 0, 0]]
    assert mean[1, 0] == pytest.approx(0.3) and mean[0, 2] == 1.0
    assert np.isnan(mean[0, 0]) and np.isnan(mean[1, 2])
    with pytest.raises(ValueError, match=r"x=3, y=0.*2x3"):
        cell_means([3], [0], [0.5], (2, 3))


def test_cell_quantiles_on_a_hand_made_frame():
    scores = np.arange(10, dtype=float)  # quantile of phi = (number of integers < phi) / 10
    steps = pd.DataFrame({
        "phi": [9.5, 5.5, 1.5, 0.5, 3.5, np.nan, 7.5, 2.5],
        "familiar": pd.array([True, True, False, False, False, True, None, True], dtype="boolean"),
        "cell_x": pd.array([1, 1, 1, 2, 2, 0, 0, None], dtype="Int64"),
        "cell_y": pd.array([0, 0, 0, 1, 1, 0, 0, None], dtype="Int64"),
    })
    maps = cell_quantiles(steps, scores, (2, 3))
    assert list(maps) == ["familiar", "unfamiliar"]
    fam, unf = maps["familiar"], maps["unfamiliar"]
    # familiar: (x=1, y=0) holds 9.5 -> 1.0 and 5.5 -> 0.6; the NaN phi, the unknown label and the row
    # without a cell are left out
    assert fam[0, 1] == pytest.approx(0.8) and np.isnan(fam).sum() == 5
    # unfamiliar: (1, 0): 1.5 -> 0.2; (2, 1): 0.5 -> 0.1 and 3.5 -> 0.4
    assert unf[0, 1] == pytest.approx(0.2) and unf[1, 2] == pytest.approx(0.25) and np.isnan(unf).sum() == 4
    source = pd.DataFrame({"phi": [8.5, 6.5], "familiar": pd.array([True, True], dtype="boolean"),
                           "cell_x": pd.array([0, 0], dtype="Int64"), "cell_y": pd.array([0, 0], dtype="Int64")})
    maps, counts = cell_quantiles_with_counts(steps, scores, (2, 3), source=source, source_shape=(1, 1))
    assert list(maps) == ["source", "familiar", "unfamiliar"]
    assert maps["source"].shape == (1, 1) and maps["source"][0, 0] == pytest.approx(0.8)
    assert counts == {"source": 2, "familiar": 2, "unfamiliar": 3}
    # a set without any state is all NaN (the panel is drawn blank), never missing
    only_fam = steps[steps["familiar"].fillna(False).to_numpy(dtype=bool)]
    assert np.isnan(cell_quantiles(only_fam, scores, (2, 3))["unfamiliar"]).all()


def test_plot_heatmaps_writes_png_and_pdf(tmp_path):
    maps = {"unfamiliar": np.array([[np.nan, 0.1], [0.9, 0.5]]), "familiar": np.full((2, 2), np.nan),
            "source": np.array([[0.3, 0.7], [np.nan, 1.0]])}
    png = plot_heatmaps(maps, tmp_path / "sub" / "h.png", title="t", counts={"source": 3, "familiar": 0, "unfamiliar": 3})
    assert png.read_bytes().startswith(PNG)
    pdf = plot_heatmaps(maps, tmp_path / "h.pdf")
    assert pdf.read_bytes().startswith(b"%PDF")


def test_grid_shapes_from_the_recipe_match_the_envs():
    from ebtl_core.envs.fourrooms import grid_side
    from ebtl_core.envs.overcooked.layouts import LAYOUTS, get_layout

    assert grid_shape_of("env: {family: minigrid, room_size: 3}\n") == (9, 9)
    assert grid_shape_of("env: {family: minigrid, room_size: 5}\n") == (grid_side(5), grid_side(5))
    for name, rows in LAYOUTS.items():   # the family's grid_shape: the kitchen as layouts.py draws it
        assert grid_shape_of(f"env: {{family: overcooked, layout: {name}}}\n") == (len(rows), len(rows[0]))
        assert grid_shape_of(f"env: {{family: overcooked, layout: {name}}}\n") == (get_layout(name).height, get_layout(name).width)
    cells = pd.DataFrame({"cell_x": [0, 4], "cell_y": [2, 1]})
    assert grid_shape_of("env: {family: other}\n", cells) == (3, 5)


def test_heatmap_module_imports_no_torch_and_no_envs():
    code = ("import sys, ebtl_core.analysis.heatmap; "
            "bad = [m for m in sys.modules if m == 'torch' or m.startswith('ebtl_core.envs')]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------------------------------
# end to end: a tiny teacher and an EBTL transfer through the CLI

def _ebtl(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("heat")
    old = os.environ.get("EBTL_ARTIFACTS")
    os.environ["EBTL_ARTIFACTS"] = str(d / "artifacts")
    url = f"sqlite:///{d / 'h.db'}"
    mg = ROOT / "recipes/minigrid/alt_goal"
    res = _ebtl("teacher", "train", mg / "teacher.yaml", "--steps", "512", "--set", "train.eval_episodes=2",
                "--name", "heat-teacher", "--db", url)
    assert res.exit_code == 0, res.output
    res = _ebtl("transfer", mg / "transfer.yaml", "--method", "ebtl", "--teacher", "heat-teacher", "--steps", "512",
                "--set", "train.eval_episodes=2", "--name", "heat-ebtl", "--db", url)
    assert res.exit_code == 0, res.output
    yield url
    if old is None:
        os.environ.pop("EBTL_ARTIFACTS", None)
    else:
        os.environ["EBTL_ARTIFACTS"] = old


def test_heatmap_for_run_draws_source_familiar_and_unfamiliar(db, tmp_path):
    with Store.open(db, readonly=True) as store:
        out = heatmap_for_run(store, "heat-ebtl", tmp_path / "heat.png")
        assert out == tmp_path / "heat.png" and out.read_bytes().startswith(PNG)
        assert heatmap_for_run(store, "heat-ebtl", tmp_path / "heat.pdf").read_bytes().startswith(b"%PDF")
        # the numbers behind the picture: every recorded state is in one panel, walls stay blank
        run = store.get_run("heat-ebtl")
        steps = store.steps(run["id"], ["phi", "familiar", "cell_x", "cell_y"])
        teacher = store.get_run(run["teacher_run_id"])
        scores = store.energy_scores(teacher["id"])
        maps, counts = cell_quantiles_with_counts(steps, scores, (9, 9), source=store.steps(teacher["id"], ["phi", "familiar", "cell_x", "cell_y"]))
    assert list(maps) == ["source", "familiar", "unfamiliar"]
    assert counts["familiar"] + counts["unfamiliar"] == len(steps) == 512 and counts["source"] == 512
    assert counts["familiar"] > 0 and counts["unfamiliar"] > 0
    for grid in maps.values():
        assert grid.shape == (9, 9)
        assert np.isnan(grid[0]).all() and np.isnan(grid[:, 0]).all() and np.isnan(grid[4, 4])  # walls
        assert np.nanmin(grid) >= 0.0 and np.nanmax(grid) <= 1.0


def test_heatmap_for_run_refuses_runs_it_cannot_draw(db, tmp_path):
    with Store.open(db, readonly=True) as store:
        with pytest.raises(ValueError, match=r"^run \d+ has no teacher"):
            heatmap_for_run(store, "heat-teacher", tmp_path / "x.png")
    # a run recorded before 0003: its cell columns are NULL
    path = db.removeprefix("sqlite:///")
    copy = tmp_path / "old.db"
    src, dst = sa.create_engine(f"sqlite:///{path}"), sa.create_engine(f"sqlite:///{copy}")
    with src.connect() as a:
        a.exec_driver_sql(f"VACUUM INTO '{copy}'")
    from step_blocks_edit import edit_step_blocks, set_null
    with dst.begin() as conn:
        edit_step_blocks(conn, set_null("cell_x", "cell_y", "facing"))
    src.dispose(), dst.dispose()
    with Store.open(str(copy), readonly=True) as store:
        rid = store.resolve_run("heat-ebtl")
        with pytest.raises(ValueError) as ei:
            heatmap_for_run(store, "heat-ebtl", tmp_path / "y.png")
    msg = str(ei.value)
    assert msg == f"run {rid} was recorded without agent cells (before ebtl 0.2); rerun it to draw heatmaps"
    assert not (tmp_path / "y.png").exists()
