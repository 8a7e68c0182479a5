"""The agent's cell and facing: what the envs report in info, what the rollout records row by row,
and the steps columns of migration 0003 (an older database upgrades and keeps its rows)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa
import torch

from ebtl_core.envs.fourrooms import FourRoomsConfig
from ebtl_core.envs.fourrooms import make_batched as make_minigrid
from ebtl_core.envs.overcooked.config import OvercookedConfig
from ebtl_core.envs.overcooked.engine import OvercookedBatched
from ebtl_core.methods import Method
from ebtl_core.nets import build_actor_critic
from ebtl_core.rollout import EnvCursor, collect
from ebtl_core.store import Store, models
from ebtl_core.store.migrate import script_info as _script_info

#: BatchedEnv facing codes of the direction names (0 right, 1 down, 2 left, 3 up)
DIR_CODE = {"right": 0, "down": 1, "left": 2, "up": 3}


def _check_minigrid_info(env, info):
    cell, facing = info["agent_cell"], info["agent_dir"]
    assert cell.dtype == np.int64 and cell.shape == (env.num_envs, 2)
    assert facing.dtype == np.int64 and facing.shape == (env.num_envs,)
    for i, e in enumerate(env.envs):
        assert tuple(cell[i]) == tuple(int(v) for v in e.agent_pos)  # (x, y) = (column, row)
        assert facing[i] == e.agent_dir


@pytest.mark.parametrize("task", ["alt_goal", "locked_room"])
def test_minigrid_agent_cell_is_agent_pos_and_dir_at_every_step(task):
    env = make_minigrid(FourRoomsConfig(task=task, variant="target", num_envs=5, max_steps=9), seed=3)
    obs, info = env.reset()
    _check_minigrid_info(env, info)
    rng = np.random.default_rng(0)
    dones = 0
    for _ in range(60):
        obs, _, term, trunc, info = env.step(rng.integers(0, 3, env.num_envs))  # left / right / forward
        _check_minigrid_info(env, info)  # after an autoreset: the new episode's start cell
        dones += int((term | trunc).sum())
        # the full-grid observation draws the agent at that cell (x-major encoding [x, y, channel])
        for i in range(env.num_envs):
            x, y = info["agent_cell"][i]
            assert obs[i, x, y, 0] == 10 and obs[i, x, y, 2] == info["agent_dir"][i]
    assert dones > 0


@pytest.mark.parametrize("layout", ["simple", "ring"])
def test_overcooked_agent_cell_is_the_engine_position_reversed(layout):
    env = OvercookedBatched(OvercookedConfig(layout=layout, ingredients=["onion", "tomato"], recipes=["onion"], num_envs=6,
                                               episode_length=7, shaping_horizon=1000), seed=1)
    rng = np.random.default_rng(0)
    _, info = env.reset()
    for t in range(25):  # three autoresets
        cell, facing = info["agent_cell"], info["agent_dir"]
        assert cell.dtype == np.int64 and cell.shape == (6, 2) and facing.dtype == np.int64 and facing.shape == (6,)
        for i in range(6):
            st = env.copy_state(i)
            row, col = st["agent"]
            assert tuple(cell[i]) == (col, row)
            assert facing[i] == DIR_CODE[st["facing"]]
        _, _, _, _, info = env.step(rng.integers(0, 6, 6))


def test_overcooked_cell_keys_change_no_observation_reward_or_draw():
    """The info keys are read-only views of the state: two envs, one whose info is never looked at,
    step identically (observations, rewards, generator states)."""
    cfg = OvercookedConfig(layout="simple", ingredients=["onion", "tomato"], recipes=["onion", "tomato"], num_envs=4,
                           episode_length=5, shaping_horizon=1000)
    a, b = OvercookedBatched(cfg, seed=7), OvercookedBatched(cfg, seed=7)
    oa, ia = a.reset()
    ob, _ = b.reset()
    rng = np.random.default_rng(1)
    for _ in range(20):
        ia["agent_cell"][:] = 0  # even scribbling on what info gave back changes nothing
        act = rng.integers(0, 6, 4)
        oa, ra, _, _, ia = a.step(act)
        ob, rb, _, _, _ = b.step(act)
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb)
    assert [g.bit_generator.state for g in a._gens] == [g.bit_generator.state for g in b._gens]


# --------------------------------------------------------------------------------------------------
# the rollout's records

N, HORIZON, FIRST = 4, 30, 500


def _rollout(env, drop_keys_at: set[int] = frozenset(), drop_all: bool = False):
    torch.manual_seed(0)
    student = build_actor_critic("grid_conv", env.obs_shape, env.num_actions)
    obs, info = env.reset()
    seen = []
    step_fn, t = env.step, [0]

    def strip(info):
        info = dict(info)
        if drop_all or t[0] in drop_keys_at:
            info.pop("agent_cell", None)
            info.pop("agent_dir", None)
        return info

    def spying_step(action):
        seen.append((cursor.info.get("agent_cell"), cursor.info.get("agent_dir")))
        out = step_fn(action)
        t[0] += 1
        return (*out[:4], strip(out[4]))

    env.step = spying_step
    cursor = EnvCursor(obs, strip(info))
    batch = collect(env, cursor, student, Method(None, None, total_steps=4000), None, HORIZON, FIRST, 4000,
                    torch.Generator().manual_seed(0), torch.device("cpu"), True)
    return batch.records, seen


def test_rollout_records_the_cell_the_env_reports_row_by_row():
    env = make_minigrid(FourRoomsConfig(task="alt_goal", variant="target", num_envs=N, max_steps=8), seed=0)
    rec, seen = _rollout(env)
    cells = np.concatenate([c for c, _ in seen])
    dirs = np.concatenate([d for _, d in seen])
    assert len(rec["cell_x"]) == N * HORIZON and rec["cell_x"].dtype == np.int64
    assert (rec["cell_x"] == cells[:, 0]).all() and (rec["cell_y"] == cells[:, 1]).all()
    assert (rec["facing"] == dirs).all()
    assert rec["done"].any()  # episodes end inside the window: rows after an autoreset hold the new start
    assert len(np.unique(cells, axis=0)) > 3


def test_rollout_without_the_keys_records_no_cells():
    env = make_minigrid(FourRoomsConfig(task="alt_goal", variant="target", num_envs=N, max_steps=8), seed=0)
    rec, _ = _rollout(env, drop_all=True)
    assert not {"cell_x", "cell_y", "facing"} & set(rec)


def test_rollout_cells_missing_at_one_step_are_null_there(tmp_path):
    """A cursor restored from a checkpoint written before the keys existed lacks them for its first step."""
    env = make_minigrid(FourRoomsConfig(task="alt_goal", variant="target", num_envs=N, max_steps=8), seed=0)
    rec, seen = _rollout(env, drop_keys_at={0})  # only the reset's info (the cursor of step 0) is stripped
    missing = np.array([c is None for c, _ in seen for _ in range(N)])
    assert missing[:N].all() and not missing[N:].any()
    assert all(v is None for v in rec["cell_x"][missing]) and all(v is None for v in rec["facing"][missing])
    with Store.open(f"sqlite:///{tmp_path / 'e.db'}") as store:
        rid = store.create_run(kind="teacher", name="t", env="minigrid-alt_goal-target", seed=0, recipe_text="a: 1\n",
                               recipe_hash="h", total_steps=10)
        store.add_steps(rid, rec)
        df = store.steps(rid, ["cell_x", "cell_y", "facing"])
    assert df["cell_x"].isna().to_numpy().tolist() == missing.tolist()
    assert (df["cell_x"][~missing].astype(int).to_numpy() == np.concatenate([c for c, _ in seen if c is not None])[:, 0]).all()


def test_runner_writes_cells_to_the_store(tmp_path, monkeypatch):
    """A real (tiny) teacher run: every recorded row holds a cell inside the grid and a facing."""
    from typer.testing import CliRunner

    from ebtl_cli.main import app

    root = Path(__file__).resolve().parents[1]
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    url = f"sqlite:///{tmp_path / 'r.db'}"
    res = CliRunner().invoke(app, ["teacher", "train", str(root / "recipes/minigrid/alt_goal/teacher.yaml"),
                                   "--steps", "256", "--set", "train.eval_episodes=1", "--name", "cells", "--db", url])
    assert res.exit_code == 0, res.output
    with Store.open(url, readonly=True) as store:
        df = store.steps(store.resolve_run("cells"), ["cell_x", "cell_y", "facing"])
    assert len(df) == 256 and not df.isna().any().any()
    assert df["cell_x"].between(1, 7).all() and df["cell_y"].between(1, 7).all() and df["facing"].between(0, 3).all()


# --------------------------------------------------------------------------------------------------
# migration 0003

def _upgrade_to(db_path: Path, revision: str) -> None:
    """Bring a SQLite file to ``revision`` with alembic (as an older ebtl would have left it)."""
    from alembic import command

    from ebtl_core.store import alembic_config, make_engine

    engine = make_engine(f"sqlite:///{db_path}")
    try:
        with engine.connect() as conn:
            conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
            with conn.begin():
                command.upgrade(alembic_config(conn), revision)
    finally:
        engine.dispose()


def _old_database(db_path: Path) -> None:
    """A database at 0002 with one run and two step rows."""
    _upgrade_to(db_path, "0002")
    engine = sa.create_engine(f"sqlite:///{db_path}")
    with engine.begin() as conn:
        conn.exec_driver_sql(
            "INSERT INTO runs (kind, name, status, env, seed, recipe_text, recipe_hash, total_steps, "
            "current_step, created_at, device) VALUES ('teacher', 'old', 'finished', "
            "'minigrid-alt_goal-source', 0, 'a: 1', 'h', 2, 2, '2026-01-01 00:00:00.000000', 'cpu')"
        )
        conn.exec_driver_sql(
            "INSERT INTO steps (run_id, global_step, env_index, episode_step, phi, action, reward, done) "
            "VALUES (1, 0, 0, 0, 1.5, 2, 0.0, 0), (1, 1, 0, 1, 2.5, 1, 1.0, 1)"
        )
        assert conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar() == "0002"
        assert "cell_x" not in {r[1] for r in conn.exec_driver_sql("PRAGMA table_info(steps)")}
    engine.dispose()


def test_database_at_0002_reads_read_only_with_null_cells(tmp_path):
    db = tmp_path / "old.db"
    _old_database(db)
    with Store.open(str(db), readonly=True) as s:
        assert "0002" in s.schema_note
        df = s.steps(1)
        assert list(df.columns) == ["global_step", "env_index", *[c for c in models.STEP_COLUMNS if c not in ("global_step", "env_index")]]
        assert df["phi"].tolist() == [1.5, 2.5]
        for c in ("cell_x", "cell_y", "facing"):
            assert df[c].isna().all() and isinstance(df[c].dtype, pd.Int64Dtype)
        assert s.steps(1, ["cell_x", "phi"])["cell_x"].isna().all()
    engine = sa.create_engine(f"sqlite:///{db}")
    with engine.connect() as conn:  # the read-only open did not migrate
        assert conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar() == "0002"
    engine.dispose()


def test_database_at_0002_migrates_to_0003_keeping_its_steps(tmp_path):
    db = tmp_path / "old.db"
    _old_database(db)
    with Store.open(str(db)) as s:
        df = s.steps(1)
        assert df["phi"].tolist() == [1.5, 2.5] and df["action"].tolist() == [2, 1]
        assert df[["cell_x", "cell_y", "facing"]].isna().all().all()
        s.add_steps(1, {"global_step": [2, 2], "env_index": [0, 1], "episode_step": [0, 0], "action": [0, 0],
                        "reward": [0.0, 0.0], "done": [False, False], "cell_x": [3, 4], "cell_y": [5, 6],
                        "facing": np.array([0, None], dtype=object)})
        new = s.steps(1, ["cell_x", "cell_y", "facing"], start=2)
        assert new["cell_x"].tolist() == [3, 4] and new["cell_y"].tolist() == [5, 6]
        assert new["facing"].tolist()[0] == 0 and pd.isna(new["facing"].tolist()[1])
        from alembic.autogenerate import compare_metadata
        from alembic.runtime.migration import MigrationContext

        with s.engine.connect() as conn:
            assert conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar() == _script_info()[0]
            assert compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), models.metadata) == []


def test_downgrade_0003_keeps_the_other_columns(tmp_path):
    from alembic import command

    from ebtl_core.store import alembic_config, make_engine

    db = tmp_path / "d.db"
    _old_database(db)
    Store.open(str(db)).close()  # to head (0003)
    engine = make_engine(f"sqlite:///{db}")
    try:
        with engine.connect() as conn:
            conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
            with conn.begin():
                command.downgrade(alembic_config(conn), "0002")
        with engine.connect() as conn:
            cols = {r[1] for r in conn.exec_driver_sql("PRAGMA table_info(steps)")}
            assert not {"cell_x", "cell_y", "facing"} & cols
            assert conn.exec_driver_sql("SELECT phi FROM steps ORDER BY global_step").scalars().all() == [1.5, 2.5]
    finally:
        engine.dispose()
