"""Throughput of the batched MiniGrid four-room env, both engines, under random valid actions (one thread).

    .venv/bin/python benchmarks/fourrooms_env.py                      # alt_goal target, full grid, 8/64/512/4096 copies
    .venv/bin/python benchmarks/fourrooms_env.py 64 512 --engine native
    .venv/bin/python benchmarks/fourrooms_env.py --all 8              # every task x variant x observation
    .venv/bin/python benchmarks/fourrooms_env.py --observation agent_view --steps 20000

Each setting steps the engine(s) for ``--steps`` env steps (batched steps x copies) with actions
drawn uniformly among the valid ones (``argmax(random * action_mask)``, numpy, inside the timed loop:
what a random policy costs), ``--repeats`` times; the best run is reported (the machine is shared:
the best is the least disturbed). With ``--engine both`` the two engines' runs alternate, so both
see the same load, and the ratio native / minigrid is printed. numpy's element-wise ops on these
arrays are single-threaded; torch is not imported.
"""
from __future__ import annotations

import argparse
import os
import platform

import numpy as np

import harness as h

from ebtl_core.envs.fourrooms import FourRoomsConfig, make_batched  # noqa: E402  (after harness: sys.path)

ENGINES = ("minigrid", "native")


def make_run(engine: str, task: str, variant: str, num_envs: int, steps: int, observation: str, seed: int = 0):
    """A timed-run callable for one setting and its number of env steps."""
    cfg = FourRoomsConfig(task=task, variant=variant, num_envs=num_envs, observation=observation, engine=engine)
    env = make_batched(cfg, seed)
    rng = np.random.default_rng(seed)
    _, info = env.reset()
    n_batched = max(1, steps // num_envs)

    def run() -> None:
        nonlocal info
        for _ in range(n_batched):
            mask = info["action_mask"]
            actions = np.argmax(rng.random(mask.shape) * mask, axis=1)
            _, _, _, _, info = env.step(actions)

    for _ in range(min(n_batched, 20)):  # warm-up: first resets, caches, the allocator
        mask = info["action_mask"]
        _, _, _, _, info = env.step(np.argmax(rng.random(mask.shape) * mask, axis=1))
    return run, n_batched * num_envs


def bench(task: str = "alt_goal", variant: str = "target", num_envs: int = 8, steps: int = 100_000,
          observation: str = "full", engines: tuple[str, ...] = ENGINES, repeats: int = 3) -> dict[str, float]:
    """Best env steps/s of each engine; the engines' runs alternate so that they share the load."""
    runs = {e: make_run(e, task, variant, num_envs, steps, observation) for e in engines}
    best = {e: float("inf") for e in engines}
    for _ in range(repeats):
        for e, (run, _) in runs.items():
            best[e] = min(best[e], h.best_time(run, 1))
    return {e: runs[e][1] / best[e] for e in engines}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("copies", type=int, nargs="*", default=[8, 64, 512, 4096], help="copy counts (default 8 64 512 4096)")
    p.add_argument("--engine", choices=[*ENGINES, "both"], default="both")
    p.add_argument("--task", choices=["alt_goal", "locked_room"], default="alt_goal")
    p.add_argument("--variant", choices=["source", "target"], default="target")
    p.add_argument("--observation", choices=["full", "agent_view"], default="full")
    p.add_argument("--all", action="store_true", help="every task x variant x observation")
    p.add_argument("--steps", type=int, default=100_000, help="env steps per timed run (default 100,000)")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    if any(n < 1 for n in args.copies) or args.steps < 1 or args.repeats < 1:
        p.error("copies, --steps and --repeats must be positive")
    engines = ENGINES if args.engine == "both" else (args.engine,)
    settings = ([(t, v, o) for t in ("alt_goal", "locked_room") for v in ("source", "target") for o in ("full", "agent_view")]
                if args.all else [(args.task, args.variant, args.observation)])
    load = h.loadavg()
    print(f"python {platform.python_version()}, numpy {np.__version__}, {h.cpu_model()}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, load average "
          + ("unknown" if load is None else f"{load:.2f}"))
    print(f"random valid actions, {args.steps:,} env steps per run, best of {args.repeats}")
    head = "".join(f"{e + ' steps/s':>18}" for e in engines) + (f"{'native/minigrid':>17}" if len(engines) == 2 else "")
    print(f"{'task':<12}{'variant':<8}{'observation':<12}{'copies':>7}{head}")
    for task, variant, observation in settings:
        for n in args.copies:
            sps = bench(task, variant, n, args.steps, observation, engines, args.repeats)
            row = "".join(f"{sps[e]:>18,.0f}" for e in engines)
            if len(engines) == 2:
                row += f"{sps['native'] / sps['minigrid']:>16.2f}x"
            print(f"{task:<12}{variant:<8}{observation:<12}{n:>7}{row}", flush=True)


if __name__ == "__main__":
    main()
