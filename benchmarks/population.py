"""Population throughput: P seeds of the Alternating Goal teacher trained as one population
(``train.population``, ``ebtl_core.population``) against the same P seeds trained as P separate
single runs one after another, in ONE process on the same cores (the per-core comparison).

Both sides go through the real paths (``create_run`` + ``Population.run`` / ``Runner.run``): per-step
rows recorded (``train.record_steps=true``, the recipe's default), one torch thread, a fresh
temporary SQLite database per measurement. ``train.eval_every`` and ``train.checkpoint_every`` are
set past the budget, so each run evaluates at step 0 and at the end (32 episodes each) and writes its
final checkpoint and energy scores: the same work on both sides. Population sizes and the two sides
alternate repeat by repeat (the side that goes first swaps), so a busy neighbour hits both alike.

    .venv/bin/python benchmarks/population.py                            # P = 1 4 16, 8192 steps each
    .venv/bin/python benchmarks/population.py --sizes 1 4 16 64 --steps 20000 --repeats 2 --json out.json

Printed per P: aggregate env steps/s of the population and of the separate runs (best of the
repeats) and their ratio.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes/minigrid/alt_goal/teacher.yaml"


def _recipes(p: int, steps: int):
    from ebtl_core.recipe import load_recipe
    past = steps + 1
    return [load_recipe(RECIPE, [f"train.steps={steps}", f"train.eval_every={past}", f"train.checkpoint_every={past}",
                                 "train.threads=1", "train.record_steps=true", f"seed={s}", f"train.population={p}"])
            for s in range(p)]


def measure(p: int, steps: int, population: bool) -> float:
    """Aggregate env steps/s of P seeds trained as a population (or one after another)."""
    from ebtl_core.population import Population
    from ebtl_core.runner import Runner
    from ebtl_core.runs import create_run
    from ebtl_core.store import Store
    with tempfile.TemporaryDirectory() as tmp, Store.open(f"sqlite:///{Path(tmp) / 'b.db'}") as store:
        runners = [Runner(r, store, create_run(store, r, name=f"b{r.seed}", recipe_path=None, command=None),
                          Path(tmp) / "art") for r in _recipes(p, steps)]
        t0 = time.perf_counter()
        if population:
            Population(runners).run()
        else:
            for runner in runners:
                runner.run()
        return p * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--steps", type=int, default=8192, help="env steps per member (a multiple of 256)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(1)
    best: dict[tuple[int, str], float] = {}
    for rep in range(args.repeats):
        for p in args.sizes:
            sides = ["population", "separate"] if rep % 2 == 0 else ["separate", "population"]
            for side in sides:
                rate = measure(p, args.steps, side == "population")
                best[p, side] = max(best.get((p, side), 0.0), rate)
                print(f"repeat {rep + 1}  P={p:<3d} {side:10s} {rate:8,.0f} steps/s", flush=True)
    print(f"\n{'P':>4} {'population':>12} {'separate':>12} {'ratio':>7}   ({args.steps:,} steps per member, "
          f"best of {args.repeats}, 1 torch thread, records on)")
    rows = []
    for p in args.sizes:
        a, b = best[p, "population"], best[p, "separate"]
        rows.append({"P": p, "population_steps_per_s": a, "separate_steps_per_s": b, "ratio": a / b})
        print(f"{p:>4} {a:>12,.0f} {b:>12,.0f} {a / b:>6.2f}x")
    if args.json:
        args.json.write_text(json.dumps({"steps_per_member": args.steps, "repeats": args.repeats, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
