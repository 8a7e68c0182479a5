"""What step records cost in the database, and what a report pays to read them: ebtl's step blocks
(revision 0006, ebtl_core/store/blocks.py) against the row table they replaced (revision 0005).

1. Bytes per step. Trains, through the real CLI into a fresh SQLite database, a MiniGrid Alternating
   Goal teacher and an EBTL student on it, and an Overcooked Simple Room Recipe (O) teacher and an
   EBTL student on Recipe 1 -> 3 (``--mg-steps``, ``--oc-steps``); for each student: the database file
   growth over its training (checkpointed WAL, VACUUMed) divided by the steps it recorded. The peer:
   the same database downgraded to revision 0005 (every block written back as rows) and VACUUMed.
2. Read speed. A 1M-row run (``--rows``) made of the MiniGrid student's real blocks repeated with
   shifted global steps; times, interleaved repeat by repeat, ``Store.steps(run, ["phi", "familiar"])``
   on the blocks against ``pandas.read_sql_query`` of the same columns from the 0005 row table (the
   peer: what the old store ran no faster than), and ``Store.guidance_counts`` on both layouts.

    .venv/bin/python benchmarks/step_blocks.py                  # ~3 min on one core
    .venv/bin/python benchmarks/step_blocks.py --rows 200000 --repeats 3
"""
from __future__ import annotations

import argparse
import os
import shutil
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness as h  # noqa: F401 - puts this working tree first on sys.path

ROOT = Path(__file__).resolve().parents[1]


def _ebtl(db: Path, *args) -> None:
    subprocess.run([sys.executable, "-m", "ebtl_cli.main", *map(str, args), "--db", f"sqlite:///{db}"], check=True,
                   capture_output=True, env={**os.environ, "EBTL_ARTIFACTS": str(db.parent / "art")})


def _sql(db: Path, *statements, params=()) -> None:
    conn = sqlite3.connect(db, isolation_level=None)  # autocommit: VACUUM runs outside a transaction
    try:
        for statement in statements:
            conn.execute(statement, params if "?" in statement else ())
    finally:
        conn.close()


def _size(db: Path) -> int:
    _sql(db, "PRAGMA wal_checkpoint(TRUNCATE)", "VACUUM", "PRAGMA wal_checkpoint(TRUNCATE)")
    return db.stat().st_size


def _downgrade(src: Path, dst: Path, revision: str = "0005") -> None:
    import sqlalchemy as sa
    from alembic import command

    from ebtl_core.store import alembic_config
    shutil.copy(src, dst)
    engine = sa.create_engine(f"sqlite:///{dst}")
    with engine.begin() as conn:
        command.downgrade(alembic_config(conn), revision)
    engine.dispose()


def _without(db: Path, name: str, table: str) -> int:
    """The VACUUMed size of a copy of ``db`` without run ``name``'s rows in ``table``."""
    copy = db.with_name(db.stem + "-without.db")
    shutil.copy(db, copy)
    _sql(copy, f"DELETE FROM {table} WHERE run_id = (SELECT id FROM runs WHERE name = ?)", params=(name,))
    size = _size(copy)
    copy.unlink()
    return size


def _without_run(db: Path, name: str) -> int:
    """The VACUUMed size of a copy of ``db`` without run ``name`` and everything it recorded."""
    copy = db.with_name(db.stem + "-norun.db")
    shutil.copy(db, copy)
    _sql(copy, "PRAGMA foreign_keys=ON", "DELETE FROM runs WHERE name = ?", params=(name,))
    size = _size(copy)
    copy.unlink()
    return size


def bytes_per_step(work: Path, mg_steps: int, oc_steps: int) -> list[dict]:
    mg, oc = ROOT / "recipes/minigrid/alt_goal", ROOT / "recipes/overcooked/simple"
    out = []
    for label, teacher, student, steps, extra in [
        ("MiniGrid Alternating Goal, EBTL", [mg / "teacher.yaml", "--steps", 20480], [mg / "transfer.yaml"], mg_steps, []),
        ("Overcooked Simple Recipe 1->3, EBTL", [oc / "teacher_o.yaml", "--steps", 19200], [oc / "recipe_1to3.yaml"], oc_steps,
         ["--set", "train.eval_every=100000"]),
    ]:
        db = work / f"{label.split()[0].lower()}.db"
        _ebtl(db, "teacher", "train", *teacher, "--name", "T")
        _ebtl(db, "transfer", *student, "--method", "ebtl", "--teacher", "T", "--steps", steps, "--name", "S", *extra)
        from ebtl_core.store import Store
        with Store.open(str(db), readonly=True) as store:
            rows = store.guidance_counts(store.resolve_run("S"))["steps"]
        old = work / f"{db.stem}-0005.db"
        _downgrade(db, old)
        # what the student's step records take: the database with them minus the same without them
        out.append({"run": label, "steps": rows, "blocks_bytes": _size(db) - _without(db, "S", "step_blocks"),
                    "rows_bytes": _size(old) - _without(old, "S", "steps"),
                    "growth_bytes": _size(db) - _without_run(db, "S")})
    return out


def read_speed(work: Path, rows: int, repeats: int) -> dict:
    import numpy as np
    import pandas as pd

    from ebtl_core.store import Store, models

    src = work / "minigrid.db"
    db = work / "reads.db"
    with Store.open(str(src), readonly=True) as s:
        base = s.steps(s.resolve_run("S"))
    with Store.open(str(db)) as store:
        rid = store.create_run(kind="transfer", name="reads", env="bench", seed=0, recipe_text="", recipe_hash="",
                               total_steps=rows)
        cols = {c: base[c].to_numpy(dtype=object if str(base[c].dtype) in ("boolean", "Int64") else None)
                for c in models.STEP_COLUMNS}
        for c, v in cols.items():  # pandas NA -> None for the object columns
            if v.dtype == object:
                cols[c] = np.where(pd.isna(v), None, v)
        span = int(base["global_step"].max()) + 8
        done = 0
        while done < rows:
            offset = (done // len(base)) * span
            chunk = {c: v for c, v in cols.items()}
            chunk["global_step"] = base["global_step"].to_numpy() + offset
            for i in range(0, len(base), 8192):
                piece = {c: v[i:i + 8192] for c, v in chunk.items()}
                store.add_steps(rid, piece)
            done += len(base)
    old = work / "reads-0005.db"
    _downgrade(db, old)
    n = Store.open(str(db), readonly=True).guidance_counts(rid)["steps"]
    new_store = Store.open(str(db), readonly=True)
    old_store = Store.open(str(old), readonly=True)
    raw = sqlite3.connect(f"file:{old}?mode=ro", uri=True)
    query = "SELECT global_step, env_index, phi, familiar FROM steps WHERE run_id = ? ORDER BY global_step, env_index"
    cases = {
        "blocks: Store.steps(phi, familiar)": lambda: new_store.steps(rid, ["phi", "familiar"]),
        "rows (0005): pandas.read_sql_query": lambda: pd.read_sql_query(query, raw, params=(rid,)).astype({"familiar": "boolean"}),
        "blocks: Store.guidance_counts": lambda: new_store.guidance_counts(rid),
        "rows (0005): Store.guidance_counts": lambda: old_store.guidance_counts(rid),
    }
    times = {k: [] for k in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    a = new_store.steps(rid, ["phi", "familiar"])
    b = old_store.steps(rid, ["phi", "familiar"])
    assert a.equals(b), "the two layouts read different frames"
    return {"rows": n, "times": times}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mg-steps", type=int, default=40960)
    ap.add_argument("--oc-steps", type=int, default=38400)
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print("bytes on disk per recorded step (the database with the student's records minus without them, VACUUMed):")
        for r in bytes_per_step(work, args.mg_steps, args.oc_steps):
            print(f"  {r['run']}: {r['steps']:,} steps; step records: blocks {r['blocks_bytes'] / r['steps']:.2f} B/step, "
                  f"rows (0005) {r['rows_bytes'] / r['steps']:.1f} B/step ({r['rows_bytes'] / r['blocks_bytes']:.1f}x); "
                  f"the whole run (steps, episodes, metrics, evaluations, ...) {r['growth_bytes'] / r['steps']:.2f} B/step")
        res = read_speed(work, args.rows, args.repeats)
        print(f"reading a {res['rows']:,}-row run, {args.repeats} interleaved repeats (median / best seconds, rows/s at the median):")
        med = {k: statistics.median(v) for k, v in res["times"].items()}
        for k, v in res["times"].items():
            print(f"  {k:40s} {med[k]:.4f} / {min(v):.4f} s  {res['rows'] / med[k] / 1e6:8.2f} M rows/s")
        keys = list(med)
        print(f"  ratio rows/blocks: steps {med[keys[1]] / med[keys[0]]:.0f}x, guidance counts {med[keys[3]] / med[keys[2]]:.0f}x")


if __name__ == "__main__":
    main()
