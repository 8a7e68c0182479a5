"""`ebtl export`: tables of the results database as CSV / Parquet files, read back with pandas and
checked against the store."""
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store

ROOT = Path(__file__).resolve().parents[1]
PER_RUN = ("evaluations", "episodes", "steps", "metrics")
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A tiny study (a teacher, a `none` and an `ebtl` transfer; 512 steps each) and one bare run
    outside it."""
    d = tmp_path_factory.mktemp("export")
    os.environ["EBTL_ARTIFACTS"] = str(d / "artifacts")
    db = f"sqlite:///{d / 'e.db'}"
    study = d / "tiny.yaml"
    study.write_text(f"""
name: ex
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'}, seed: 0,
          set: {{train.steps: 512, train.eval_episodes: 4, train.eval_every: 256}}}}
set: {{train.steps: 512, train.eval_episodes: 4, train.eval_every: 256}}
grids:
  - {{transfer.method: [none, ebtl], seed: [0]}}
""")
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db) as store:
        store.create_run(kind="teacher", name="loose", env="minigrid-alt_goal-source", seed=3, recipe_text="x: 1\n",
                         recipe_hash="h", total_steps=100)
    yield {"db": db, "study": study, "dir": d}
    os.environ.pop("EBTL_ARTIFACTS", None)


def _store_rows(db, table, runs=None):
    with Store.open(db, readonly=True) as store:
        chosen = store.list_runs()
        if runs is not None:
            chosen = chosen[chosen["name"].isin(runs)]
        return {r["name"]: len(getattr(store, table)(r["id"])) for r in chosen.to_dict("records")}


def test_runs_table_and_filters(setup, tmp_path):
    out = tmp_path / "runs.csv"
    res = ebtl("export", "runs", "--out", out, "--db", setup["db"])
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and "4 rows of runs from 4 runs" in res.output
    df = pd.read_csv(out)
    with Store.open(setup["db"], readonly=True) as store:
        stored = store.list_runs()
    assert list(df["name"]) == list(stored["name"]) and list(df.columns) == list(stored.columns)
    assert df.loc[df["name"] == "ex/teacher", "recipe_text"].iloc[0] == stored.loc[stored["name"] == "ex/teacher", "recipe_text"].iloc[0]
    # filters as `ebtl list runs`; they combine
    res = ebtl("export", "runs", "--kind", "teacher", "--out", tmp_path / "t.csv", "--db", setup["db"])
    assert res.exit_code == 0, res.output
    assert sorted(pd.read_csv(tmp_path / "t.csv")["name"]) == ["ex/teacher", "loose"]
    res = ebtl("export", "runs", "--kind", "teacher", "--status", "finished", "--out", tmp_path / "tf.csv", "--db", setup["db"])
    assert list(pd.read_csv(tmp_path / "tf.csv")["name"]) == ["ex/teacher"]
    res = ebtl("export", "runs", "--method", "ebtl", "--out", tmp_path / "m.csv", "--db", setup["db"])
    assert list(pd.read_csv(tmp_path / "m.csv")["method"]) == ["ebtl"]
    res = ebtl("export", "runs", "--run", "loose", "--run", "1", "--out", tmp_path / "r.csv", "--db", setup["db"])
    assert sorted(pd.read_csv(tmp_path / "r.csv")["name"]) == sorted(["loose", stored.loc[stored["id"] == 1, "name"].iloc[0]])
    res = ebtl("export", "runs", "--env", "*target", "--out", tmp_path / "e.csv", "--db", setup["db"])
    assert sorted(pd.read_csv(tmp_path / "e.csv")["method"]) == ["ebtl", "none"]


def test_study_selection_adds_items_and_axes(setup, tmp_path):
    out = tmp_path / "s.csv"
    res = ebtl("export", "runs", "--study", setup["study"], "--out", out, "--db", setup["db"])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out)
    assert "loose" not in set(df["name"]) and len(df) == 3  # the study's finished runs only
    assert "item" in df.columns and "axis:transfer.method" in df.columns
    res = ebtl("export", "runs", "--study", setup["study"], "--kind", "transfer", "--out", tmp_path / "st.csv", "--db", setup["db"])
    assert sorted(pd.read_csv(tmp_path / "st.csv")["axis:transfer.method"]) == ["ebtl", "none"]


@pytest.mark.parametrize("table", PER_RUN)
def test_per_run_tables_match_the_store(setup, tmp_path, table):
    out = tmp_path / f"{table}.csv"
    res = ebtl("export", table, "--out", out, "--db", setup["db"])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out)
    counts = _store_rows(setup["db"], table)
    assert len(df) == sum(counts.values()) and len(df) > 0
    assert list(df.columns[:2]) == ["run_id", "run"]
    assert df.groupby("run").size().to_dict() == {k: v for k, v in counts.items() if v}
    with Store.open(setup["db"], readonly=True) as store:
        run = store.get_run("ex/ebtl-s0" if table == "steps" else "ex/teacher")
        stored = getattr(store, table)(run["id"])
    mine = df[df["run_id"] == run["id"]].reset_index(drop=True)
    assert (mine["run"] == run["name"]).all()
    col = {"evaluations": "mean_return", "episodes": "ret", "steps": "reward", "metrics": "value"}[table]
    pd.testing.assert_series_equal(mine[col], stored[col].astype(float), check_dtype=False)  # floats round-trip exactly


def test_steps_are_streamed_in_windows_with_the_same_file(setup, tmp_path, monkeypatch):
    import ebtl_cli.export as export
    whole = tmp_path / "whole.csv"
    assert ebtl("export", "steps", "--out", whole, "--db", setup["db"]).exit_code == 0
    reads = []
    from ebtl_core.store import store as store_module
    real = store_module.Store.steps

    def spy(self, run_id, columns=None, *, start=None, stop=None):
        frame = real(self, run_id, columns, start=start, stop=stop)
        reads.append(len(frame))
        return frame

    monkeypatch.setattr(export, "STEP_WINDOW", 100)
    monkeypatch.setattr(store_module.Store, "steps", spy)
    chunked = tmp_path / "chunked.csv"
    res = ebtl("export", "steps", "--out", chunked, "--db", setup["db"])
    assert res.exit_code == 0, res.output
    assert chunked.read_bytes() == whole.read_bytes()
    assert max(reads) <= 100 + 8 and sum(reads) == len(pd.read_csv(whole)) and len(reads) > 10


def test_existing_out_is_refused_unless_force_and_no_temp_file_is_left(setup, tmp_path):
    out = tmp_path / "x.csv"
    out.write_text("keep me\n")
    res = ebtl("export", "runs", "--out", out, "--db", setup["db"])
    assert res.exit_code == 1 and "exists; pass --force" in res.output and len(res.output.strip().splitlines()) == 1
    assert out.read_text() == "keep me\n"
    res = ebtl("export", "runs", "--out", out, "--force", "--db", setup["db"])
    assert res.exit_code == 0, res.output
    assert len(pd.read_csv(out)) == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]  # the temporary file was renamed
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    # no run matches: one line, nothing written
    res = ebtl("export", "runs", "--method", "jsrl", "--out", tmp_path / "none.csv", "--db", setup["db"])
    assert res.exit_code == 1 and "no runs match" in res.output and not (tmp_path / "none.csv").exists()
    res = ebtl("export", "runs", "--run", "nope", "--out", tmp_path / "none.csv", "--db", setup["db"])
    assert res.exit_code == 1 and "no run 'nope'" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]


def test_a_failed_write_leaves_neither_file_nor_temp(setup, tmp_path, monkeypatch):
    import ebtl_cli.export as export

    def boom(frames, path):
        Path(path).write_text("partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(export, "_write_csv", boom)
    res = ebtl("export", "runs", "--out", tmp_path / "y.csv", "--db", setup["db"])
    assert res.exit_code == 130 and res.output.strip() == f"interrupted: {tmp_path / 'y.csv'} was not written"
    assert list(tmp_path.iterdir()) == []


def test_parquet_round_trip(setup, tmp_path):
    pytest.importorskip("pyarrow")
    for table in ("runs", *PER_RUN):
        out = tmp_path / f"{table}.parquet"  # the format follows the suffix
        res = ebtl("export", table, "--out", out, "--db", setup["db"])
        assert res.exit_code == 0, res.output
        pq = pd.read_parquet(out)
        res = ebtl("export", table, "--format", "csv", "--out", tmp_path / f"{table}.csv", "--db", setup["db"])
        csv = pd.read_csv(tmp_path / f"{table}.csv")
        assert list(pq.columns) == list(csv.columns) and len(pq) == len(csv)
    steps = pd.read_parquet(tmp_path / "steps.parquet")
    with Store.open(setup["db"], readonly=True) as store:
        run = store.get_run("ex/ebtl-s0")
        stored = store.steps(run["id"])
    mine = steps[steps["run_id"] == run["id"]].drop(columns=["run_id", "run"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(mine, stored, check_dtype=False)
    assert str(steps["guided"].dtype) in ("boolean", "bool")  # booleans stay booleans
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert str(runs["created_at"].dtype).startswith("datetime64") and runs["created_at"].dt.tz is not None
    # --format beats the suffix
    res = ebtl("export", "metrics", "--format", "parquet", "--out", tmp_path / "m.data", "--db", setup["db"])
    assert res.exit_code == 0 and len(pd.read_parquet(tmp_path / "m.data")) == len(pd.read_csv(tmp_path / "metrics.csv"))


def test_parquet_without_pyarrow_is_one_line(setup, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    res = ebtl("export", "runs", "--format", "parquet", "--out", tmp_path / "r.parquet", "--db", setup["db"])
    assert res.exit_code == 1 and res.output.strip() == ("error: --format parquet needs pyarrow: pip install 'ebtl[parquet]' "
                                                         "(in a checkout: .venv/bin/pip install -c constraints.txt -e '.[parquet]')")
    assert list(tmp_path.iterdir()) == []


def test_export_imports_no_torch(setup, tmp_path):
    for table in ("runs", "steps"):
        out = subprocess.run([sys.executable, "-X", "importtime", "-m", "ebtl_cli.main", "export", table, "--kind", "transfer",
                              "--out", str(tmp_path / f"{table}.csv"), "--db", setup["db"]],
                             capture_output=True, text=True, timeout=120, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert out.returncode == 0, out.stderr[-2000:]
        names = {line.split("|")[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}
        heavy = {n for n in names if n.split(".")[0] == "torch" or n.startswith(
            ("ebtl_core.runner", "ebtl_core.nets", "ebtl_core.rollout", "ebtl_core.envs"))}
        assert not heavy, sorted(heavy)[:10]
