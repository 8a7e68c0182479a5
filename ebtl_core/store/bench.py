"""Write/read throughput of the steps table.

    python -m ebtl_core.store.bench                       # temp SQLite file, 200 batches of 2048 rows
    python -m ebtl_core.store.bench --db postgresql+psycopg://user@host/db --batches 50

Rows carry every steps column (the realistic case: an EBTL transfer run). The run it creates is deleted
at the end, so it can be pointed at a real database.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from .store import Store


def make_batch(rows: int, first_step: int, n_envs: int = 8, seed: int = 0) -> dict[str, np.ndarray]:
    """A batch of ``rows`` step rows (rows / n_envs env steps from ``first_step``), all columns set."""
    rng = np.random.default_rng(seed + first_step)
    steps = rows // n_envs
    n = steps * n_envs
    return {
        "global_step": np.repeat(np.arange(first_step, first_step + steps, dtype=np.int64), n_envs),
        "env_index": np.tile(np.arange(n_envs, dtype=np.int64), steps),
        "episode_step": rng.integers(0, 100, n),
        "phi": rng.normal(10.0, 2.0, n).astype(np.float32),
        "tau": np.float32(9.5),
        "delta": np.full(n, 0.8),
        "in_distribution": rng.random(n) < 0.5,
        "guided": rng.random(n) < 0.4,
        "familiar": rng.random(n) < 0.5,
        "correct": rng.random(n) < 0.4,
        "action": rng.integers(0, 7, n),
        "reward": (rng.random(n) < 0.01).astype(np.float32),
        "done": rng.random(n) < 0.01,
    }


def measure(db: str | None = None, batches: int = 200, rows: int = 2048, n_envs: int = 8) -> dict[str, float]:
    """Time ``batches`` add_steps calls of ``rows`` rows each, then one steps() read of them all."""
    tmp = None
    if db is None:
        tmp = tempfile.TemporaryDirectory()
        db = os.path.join(tmp.name, "bench.db")
    try:
        with Store.open(db) as store:
            run_id = store.create_run(
                kind="transfer",
                name=store.unique_name("bench-steps"),
                env="bench",
                seed=0,
                recipe_text="",
                recipe_hash="",
                total_steps=batches * rows,
            )
            data = [make_batch(rows, i * (rows // n_envs), n_envs) for i in range(batches)]
            t0, c0 = time.perf_counter(), time.process_time()
            for cols in data:
                store.add_steps(run_id, cols)
            write_s, write_cpu_s = time.perf_counter() - t0, time.process_time() - c0
            t0 = time.perf_counter()
            frame = store.steps(run_id)
            read_s = time.perf_counter() - t0
            total = sum(len(c["global_step"]) for c in data)
            assert len(frame) == total
            store.delete_run(run_id)
        return {
            "rows": total,
            "write_rows_per_s": total / write_s,
            "ms_per_batch": write_s / batches * 1e3,
            "write_rows_per_cpu_s": total / write_cpu_s,
            "read_rows_per_s": total / read_s,
        }
    finally:
        if tmp is not None:
            tmp.cleanup()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--db", default=None, help="database URL or SQLite path (default: a temp file)")
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--rows", type=int, default=2048, help="rows per add_steps call")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    for _ in range(args.repeat):
        r = measure(args.db, args.batches, args.rows)
        print(
            f"add_steps: {r['write_rows_per_s']:,.0f} rows/s ({r['ms_per_batch']:.2f} ms per {args.rows}-row "
            f"batch, {r['rows']:,} rows; {r['write_rows_per_cpu_s']:,.0f} rows per CPU-second); "
            f"steps(): {r['read_rows_per_s']:,.0f} rows/s"
        )


if __name__ == "__main__":
    main()
