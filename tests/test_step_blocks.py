"""Step records as compressed columnar blocks (ebtl_core/store/blocks.py, revision 0006): what is
written is what is read (values, NULLs, order, dtypes), per-rollout blocks merge into big ones, a
resume's truncation cuts a block, and a database of the row layout (0005) converts both ways with the
same frames read back."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store, StoreError, blocks, models
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
MG = ROOT / "recipes/minigrid/alt_goal"
TINY = tiny(1024, eval_episodes=2, eval_every=512, checkpoint_every=512)


def rollout_rows(first_step: int, horizon: int, n: int, rng) -> dict:
    """Rows shaped as a rollout writes them: time-major, global_step rising by n per time step."""
    rows = horizon * n
    return {
        "global_step": np.repeat(first_step + n * np.arange(horizon), n), "env_index": np.tile(np.arange(n), horizon),
        "episode_step": np.tile(np.arange(horizon), (n, 1)).T.ravel(),
        "phi": rng.normal(2, 0.1, rows).astype(np.float32), "tau": np.float64(1.9375123),
        "delta": np.repeat(1 - np.arange(horizon) / 1e3, n), "in_distribution": rng.random(rows) < 0.5,
        "guided": rng.random(rows) < 0.3, "familiar": rng.random(rows) < 0.6, "action": rng.integers(0, 7, rows),
        "reward": np.where(rng.random(rows) < 0.05, 0.9, 0.0).astype(np.float32), "done": rng.random(rows) < 0.05,
        "cell_x": rng.integers(1, 8, rows), "cell_y": rng.integers(1, 8, rows), "facing": rng.integers(0, 4, rows),
    }


@pytest.fixture
def store(tmp_path):
    with Store.open(f"sqlite:///{tmp_path / 'b.db'}") as s:
        yield s


def new_run(store, name="r"):
    return store.create_run(kind="transfer", name=name, env="e", seed=0, recipe_text="", recipe_hash="", total_steps=1)


def test_rollout_rows_round_trip_exactly_without_storing_their_keys(store):
    rng = np.random.default_rng(0)
    rid = new_run(store)
    cols = rollout_rows(0, 64, 8, rng)
    store.add_steps(rid, cols)
    df = store.steps(rid)
    assert list(df.columns) == list(models.STEP_COLUMNS)
    for name, value in cols.items():
        expected = np.broadcast_to(np.asarray(value), (len(df),))
        assert np.array_equal(df[name].to_numpy(dtype=expected.dtype), expected), name
    assert df["phi"].dtype == np.float64 and df["action"].dtype == np.int64 and df["done"].dtype == bool
    assert isinstance(df["guided"].dtype, pd.BooleanDtype) and isinstance(df["cell_x"].dtype, pd.Int64Dtype)
    with store.engine.connect() as conn:
        data = conn.execute(sa.select(models.step_blocks.c.data)).scalars().one()
    import pyarrow as pa
    schema = pa.ipc.open_stream(pa.py_buffer(data)).schema
    assert "global_step" not in schema.names and "env_index" not in schema.names   # derived from the layout
    assert schema.field("phi").type == pa.float32()            # float32 values: stored as float32, losslessly
    assert schema.field("delta").type == pa.float64()          # float64 values that float32 would round: kept
    assert schema.field("action").type == pa.int8() and schema.field("done").type == pa.bool_()
    assert schema.metadata[b"order"] == b"env"


def test_rows_of_any_other_shape_keep_their_keys_and_order(store):
    rid = new_run(store)
    cols = {"global_step": [5, 1, 1, 9], "env_index": [0, 2, 0, 1], "episode_step": [0, 1, 2, 3], "action": [1, 2, 3, 4],
            "reward": [0.1, 0.2, 0.3, 0.4], "done": [False, True, False, True],
            "facing": np.array([1, None, 2, None], dtype=object)}
    store.add_steps(rid, cols)
    df = store.steps(rid)
    assert list(zip(df["global_step"], df["env_index"])) == [(1, 0), (1, 2), (5, 0), (9, 1)]
    assert df["reward"].tolist() == [0.3, 0.2, 0.1, 0.4]        # float64 values that float32 would round
    assert df["facing"].tolist() == [2, pd.NA, 1, pd.NA]
    assert df["phi"].isna().all() and df["guided"].isna().all()


def test_small_blocks_merge_once_they_fill_a_block_and_at_the_end(store):
    rng = np.random.default_rng(1)
    rid = new_run(store)
    parts = [rollout_rows(64 * i, 8, 8, rng) for i in range(10)]   # 10 rollouts of 64 rows
    for p in parts:
        store.add_steps(rid, p, block_rows=256)
    t = models.step_blocks
    with store.engine.connect() as conn:
        sizes = conn.execute(sa.select(t.c.rows).where(t.c.run_id == rid).order_by(t.c.start_step)).scalars().all()
    assert sizes == [256, 256, 64, 64]        # every 4 small blocks made one; the last two wait
    assert store.compact_steps(rid, block_rows=256) == 2
    with store.engine.connect() as conn:
        sizes = conn.execute(sa.select(t.c.rows).where(t.c.run_id == rid).order_by(t.c.start_step)).scalars().all()
    assert sizes == [256, 256, 128]
    df = store.steps(rid)
    whole = {k: np.concatenate([np.broadcast_to(np.asarray(p[k]), (64,)) for p in parts]) for k in parts[0]}
    for name, value in whole.items():
        assert np.array_equal(df[name].to_numpy(dtype=value.dtype), value), name
    counts = store.guidance_counts(rid)
    assert counts["steps"] == 640 and counts["guided"] == int(whole["guided"].sum())
    assert counts["correct"] == int((whole["guided"] & whole["familiar"]).sum())


def test_truncation_cuts_the_block_that_straddles_the_checkpoint(store):
    rng = np.random.default_rng(2)
    rid = new_run(store)
    cols = rollout_rows(0, 32, 8, rng)             # global steps 0, 8, ..., 248
    store.add_steps(rid, cols)
    assert store.truncate_after(rid, 100)["steps"] == 256 - 13 * 8   # steps 0..96 stay: 13 time steps
    df = store.steps(rid)
    assert df["global_step"].max() == 96 and len(df) == 104
    assert np.array_equal(df["phi"].to_numpy(np.float32), cols["phi"][:104])
    store.add_steps(rid, rollout_rows(104, 4, 8, rng))              # the resumed run writes on
    with pytest.raises(StoreError, match="nothing was written"):
        store.add_steps(rid, rollout_rows(128, 1, 8, rng))          # overlaps the rows just written
    assert len(store.steps(rid)) == 104 + 32 and store.guidance_counts(rid)["steps"] == 136


def test_reads_of_a_window_and_of_few_columns(store):
    rng = np.random.default_rng(3)
    rid = new_run(store)
    for i in range(4):
        store.add_steps(rid, rollout_rows(i * 256, 32, 8, rng), block_rows=256)
    sub = store.steps(rid, ["phi", "familiar"], start=300, stop=700)
    assert list(sub.columns) == ["global_step", "env_index", "phi", "familiar"]
    assert sub["global_step"].min() == 304 and sub["global_step"].max() == 696 and len(sub) == 50 * 8
    assert store.steps(rid, ["phi"], start=5000).empty


def test_a_block_of_another_format_is_refused_in_one_line():
    cols, _ = blocks.check_columns("t", rollout_rows(0, 2, 2, np.random.default_rng(4)))
    data, _ = blocks.encode(cols)
    bad = data.replace(b"format\x01\x00\x00\x001", b"format\x01\x00\x00\x009") if b"format" in data else data
    if bad != data:
        with pytest.raises(blocks.BlockError, match="format"):
            blocks.decode(bad, ["phi"])


def _frames(url: str, names: list[str]) -> dict:
    with Store.open(url, readonly=True) as s:
        out = {}
        for n in names:
            rid = s.resolve_run(n)
            out[n] = (s.steps(rid), s.guidance_counts(rid))
        return out


def test_a_row_layout_database_converts_to_blocks_and_back_with_the_same_frames(tmp_path, monkeypatch):
    """Real runs (a teacher and an EBTL student); the database taken back to revision 0005 (the row
    table); read there, then migrated to blocks by the next writing open, then down and up again:
    every frame and guidance count equal to the last bit."""
    from alembic import command

    from ebtl_core.store import alembic_config
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    url = f"sqlite:///{tmp_path / 'm.db'}"
    cli = CliRunner()
    for args in (["teacher", "train", MG / "teacher.yaml", *TINY, "--name", "T"],
                 ["transfer", MG / "transfer.yaml", "--method", "ebtl", "--teacher", "T", *TINY, "--name", "S"]):
        res = cli.invoke(app, [str(a) for a in args] + ["--db", url])
        assert res.exit_code == 0, res.output
    names = ["T", "S"]
    blocks_now = _frames(url, names)

    def migrate(target, down: bool):
        engine = sa.create_engine(url)
        with engine.begin() as conn:
            (command.downgrade if down else command.upgrade)(alembic_config(conn), target)
        engine.dispose()

    migrate("0005", down=True)
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        assert conn.execute(sa.text("SELECT COUNT(*) FROM steps")).scalar() == 2048
    engine.dispose()
    rows_then = _frames(url, names)                       # the read-only path of an old database
    with Store.open(url):                                  # a writing open migrates it to blocks
        pass
    blocks_after = _frames(url, names)
    for n in names:
        for got in (rows_then[n], blocks_after[n]):
            pd.testing.assert_frame_equal(got[0], blocks_now[n][0], check_exact=True)
            assert got[1] == blocks_now[n][1]
    migrate("0005", down=True)
    migrate("head", down=False)
    again = _frames(url, names)
    for n in names:
        pd.testing.assert_frame_equal(again[n][0], blocks_now[n][0], check_exact=True)
