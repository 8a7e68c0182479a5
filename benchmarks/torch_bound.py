"""The pure-PyTorch bound of a MiniGrid PPO run: the network's own work, nothing else.

The same network as the MiniGrid recipes (``ebtl_core.nets``, ``model.arch`` of
``recipes/minigrid/_gridworld.yaml``: the grid conv actor-critic on the 9x9x3 full-grid
observation, 7 actions) and the same PPO hyperparameters (8 copies, 256 steps per update, minibatch
128, 4 epochs, lr, clip, value clip, coefficients). Per 256 env steps: 32 rollout forwards at 8
copies with sampling (+ one bootstrap forward and GAE), then the update's 8 minibatch
forward / backward / Adam steps. No env (random observation codes drawn up front), no TorchRL, no
store, no action mask, one torch thread (``harness.torch_bound`` does the work; the throughput
benchmarks run it beside ebtl and SB3 in the same process).

    .venv/bin/python benchmarks/torch_bound.py                   # 20k steps, best of 3
    .venv/bin/python benchmarks/torch_bound.py --adam fused --repeats 5 --json bound.json
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import harness as h

RECIPE = h.ROOT / "recipes" / "minigrid" / "alt_goal" / "teacher.yaml"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20_000, help="env steps (default 20000; whole batches)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs; the best is reported (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--adam", choices=("single", "foreach", "fused"), default="foreach",
                    help="Adam implementation (default foreach, as ebtl's update)")
    ap.add_argument("--json", type=Path, help="write every run and the conditions as JSON")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")

    recipe = h.load(RECIPE)
    hp = h.ppo_hparams(recipe)
    shape, actions, arch = h.recipe_network(recipe)
    print(f"CPU: {h.cpu_model()}, 1 thread; {arch} on {shape}, {hp['num_envs']} copies, batch {hp['batch_size']}, "
          f"minibatch {hp['minibatch_size']}, {hp['epochs']} epochs, Adam {args.adam}; load average {h.loadavg()}",
          flush=True)
    h.torch_bound(2 * hp["batch_size"], hp, shape, actions, args.seed, arch, args.adam)  # warm-up (lazy init)
    runs = []
    for rep in range(args.repeats):
        r = h.torch_bound(args.steps, hp, shape, actions, args.seed, arch, args.adam)
        runs.append(r)
        ph = r["phases"]
        print(f"  repeat {rep + 1}: {r['steps']:,} steps {r['seconds']:.2f} s  {r['steps_per_s']:,.0f} steps/s  "
              f"{r['steps_per_cpu_s_excl_eval']:,.0f} per CPU-s  (rollout {ph['rollout']:.2f} s, update "
              f"{ph['update']:.2f} s)", flush=True)
    best = max(runs, key=lambda r: r["steps_per_s"])
    print(f"bound: {best['steps_per_s']:,.0f} steps/s (best of {args.repeats}), "
          f"{max(r['steps_per_cpu_s_excl_eval'] for r in runs):,.0f} per CPU-s; {best['params']:,} parameters")
    if args.json:
        args.json.write_text(json.dumps({"hyperparameters": hp, "obs_shape": shape, "arch": arch, "runs": runs,
                                         "cpu": h.cpu_model(), "load_average_end": h.loadavg()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
