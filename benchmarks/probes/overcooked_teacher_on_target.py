"""Probe (not a benchmark): how does each Overcooked teacher act on its students' target task?

For each finished teacher named, evaluate its final checkpoint alone (sampled and greedy actions) on
its source task and on the target task of a student run, one episode in each of --episodes copies,
on the shaping clock of --step, and print the correct and wrong deliveries per episode. A teacher
that never delivers a wrong soup also never changes the active recipe (a new one is drawn after each
delivery, right or wrong), so on the target task it can sit on an unfamiliar recipe for the whole
episode. Reads the database only.

    python benchmarks/probes/overcooked_teacher_on_target.py --db runs/overcooked.db \
        --student overcooked-simple-recipe-1to3-quarter/none-s0 TEACHER [TEACHER ...]
"""
from __future__ import annotations

import argparse
import sys

import torch

from ebtl_core.errors import RunError
from ebtl_core.evaluation import evaluate
from ebtl_core.runs import lookup_run, stored_recipe, teacher_checkpoint
from ebtl_core.store import Store, StoreError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("teachers", nargs="+", help="finished Overcooked teacher runs (id or name)")
    parser.add_argument("--db", required=True, help="results database (SQLAlchemy URL or SQLite path)")
    parser.add_argument("--student", required=True, help="a transfer run whose target task to act on")
    parser.add_argument("--episodes", type=int, default=48, help="episodes per evaluation (default 48)")
    parser.add_argument("--seed", type=int, default=12345, help="evaluation seed (default 12345)")
    parser.add_argument("--step", type=int, default=25_000_000,
                        help="the shaping clock (default 25M: shaping decayed, the sparse reward alone)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    url = args.db if "://" in args.db else f"sqlite:///{args.db}"
    try:
        with Store.open(url, readonly=True) as store:
            target = stored_recipe(lookup_run(store, args.student)).env
            print(f"{'teacher':58s} {'task':6s} {'actions':7s} {'correct':>8s} {'wrong':>6s}")
            for ref in args.teachers:
                ck = teacher_checkpoint(store, ref)
                for task, cfg in (("source", ck.recipe.env), ("target", target)):
                    for actions in ("sample", "greedy"):
                        extra = evaluate(ck.net, cfg, args.episodes, args.seed, torch.device("cpu"), args.step,
                                         actions=actions)["extra"]
                        print(f"{ck.run['name']:58s} {task:6s} {actions:7s} {extra['correct_deliveries']:8.2f} "
                              f"{extra.get('wrong_deliveries', float('nan')):6.2f}")
    except (RunError, StoreError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
