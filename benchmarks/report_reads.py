"""What a report pays to read one run's step rows: ebtl's store against pandas, and the guidance
summary counted in SQL against the same summary of the rows.

Builds a scratch SQLite database (the store's defaults: WAL, every column set as an EBTL run writes
them) with one run of ``--rows`` step rows (default 1,000,192: a 1M-step Locked Room student), then
times, interleaved repeat by repeat (a busy neighbour hits all alike):

* ``store-rows``   -- ``Store.steps(run, ["phi", "familiar"])``: what the energy item reads;
* ``pandas-rows``  -- the peer: ``pandas.read_sql_query`` of the same columns on a plain ``sqlite3``
  connection, same order, the same typed frame after (``familiar`` as pandas 'boolean');
* ``guidance-rows``   -- ``guidance_summary(Store.steps(run, ["guided", "familiar"]))``: the old path;
* ``guidance-counts`` -- ``guidance_summary_of_counts(Store.guidance_counts(run))``: the reports' path.

Prints the median and best seconds of each, and the ratios; both guidance paths must agree.

    .venv/bin/python benchmarks/report_reads.py                  # 1,000,192 rows, 5 repeats
    .venv/bin/python benchmarks/report_reads.py --rows 200192 --repeats 9
"""
from __future__ import annotations

import argparse
import os
import sqlite3
import statistics
import tempfile
import time

import harness as h  # noqa: F401 - puts this working tree first on sys.path


def build(path: str, rows: int, batch: int = 8192) -> int:
    from ebtl_core.store import Store
    from ebtl_core.store.bench import make_batch

    with Store.open(path) as store:
        run_id = store.create_run(kind="transfer", name="bench-reads", env="bench", seed=0, recipe_text="",
                                  recipe_hash="", total_steps=rows)
        for first in range(0, rows // 8, batch // 8):
            store.add_steps(run_id, make_batch(min(batch, rows - first * 8), first))
    return run_id


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", type=int, default=1_000_192, help="step rows of the run (a multiple of 8)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    import pandas as pd

    from ebtl_core.analysis.metrics import guidance_summary, guidance_summary_of_counts
    from ebtl_core.store import Store

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "reads.db")
        run_id = build(path, args.rows)
        store = Store.open(path, readonly=True)
        raw = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        query = "SELECT global_step, env_index, phi, familiar FROM steps WHERE run_id = ? ORDER BY global_step, env_index"

        def pandas_rows():
            frame = pd.read_sql_query(query, raw, params=(run_id,))
            frame["familiar"] = frame["familiar"].astype("boolean")
            return frame

        cases = {
            "store-rows": lambda: store.steps(run_id, ["phi", "familiar"]),
            "pandas-rows": pandas_rows,
            "guidance-rows": lambda: guidance_summary(store.steps(run_id, ["guided", "familiar"])),
            "guidance-counts": lambda: guidance_summary_of_counts(store.guidance_counts(run_id)),
        }
        times: dict[str, list[float]] = {name: [] for name in cases}
        results = {}
        for _ in range(args.repeats):
            for name, fn in cases.items():
                t0 = time.perf_counter()
                results[name] = fn()
                times[name].append(time.perf_counter() - t0)
        assert len(results["store-rows"]) == len(results["pandas-rows"]) == args.rows
        assert results["guidance-rows"] == results["guidance-counts"], "the two guidance paths disagree"
        store.close()
        raw.close()

    load = os.getloadavg()[0]
    print(f"{args.rows:,} step rows, {args.repeats} repeats, load average {load:.2f} at the end")
    print(f"{'case':<16} {'median s':>9} {'best s':>8} {'rows/s (median)':>16}")
    med = {name: statistics.median(t) for name, t in times.items()}
    for name, t in times.items():
        print(f"{name:<16} {med[name]:>9.3f} {min(t):>8.3f} {args.rows / med[name]:>16,.0f}")
    print(f"store-rows / pandas-rows: {med['store-rows'] / med['pandas-rows']:.2f} (median time ratio; < 1: ebtl faster)")
    print(f"guidance-rows / guidance-counts: {med['guidance-rows'] / med['guidance-counts']:.2f}")


if __name__ == "__main__":
    main()
