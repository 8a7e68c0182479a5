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
repeats) and their ratio. ``--vmap-update`` adds a third side, the population with its update's
forward vmapped as before (the rollout's forward is vmapped on every population side).

``--micro`` times the update's forward + backward alone (P members x 128-row minibatches of the
grid_conv net, one summed backward, interleaved, median): vmapped (grouped convs), member by member
on unbound slices of the stacked parameters (what the population does), member by member on
indexed slices, and P separate nets, each with oneDNN on and off, plus channels-first input.

    .venv/bin/python benchmarks/population.py --micro --sizes 4 16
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


def measure(p: int, steps: int, population: bool, vmap_update: bool = False) -> float:
    """Aggregate env steps/s of P seeds trained as a population (or one after another)."""
    from ebtl_core.population import Population, StackedNets
    from ebtl_core.runner import Runner
    from ebtl_core.runs import create_run
    from ebtl_core.store import Store
    with tempfile.TemporaryDirectory() as tmp, Store.open(f"sqlite:///{Path(tmp) / 'b.db'}") as store:
        runners = [Runner(r, store, create_run(store, r, name=f"b{r.seed}", recipe_path=None, command=None),
                          Path(tmp) / "art") for r in _recipes(p, steps)]
        t0 = time.perf_counter()
        if population:
            own = StackedNets.member_outputs
            if vmap_update:  # the update's forward as one vmapped call, as before
                StackedNets.member_outputs = lambda self, obs: list(zip(*self(torch.stack(obs))))
            try:
                Population(runners).run()
            finally:
                StackedNets.member_outputs = own
        else:
            for runner in runners:
                runner.run()
        return p * steps / (time.perf_counter() - t0)


def micro(p: int, reps: int, batch: int = 128) -> dict[str, float]:
    """Median seconds of one update forward + backward of P members, per variant (see the docstring)."""
    import copy
    import statistics

    from torch.func import functional_call, stack_module_state, vmap

    from ebtl_core.nets import build_actor_critic
    torch.manual_seed(0)
    nets = [build_actor_critic("grid_conv", (9, 9, 3), 7) for _ in range(p)]
    base = copy.deepcopy(nets[0]).to("meta")
    params, _ = stack_module_state(nets)
    obs = torch.randint(0, 10, (p, batch, 9, 9, 3))

    def loss_of(logits, value):
        return logits.logsumexp(-1).mean() + (value ** 2).mean()

    vf = vmap(lambda ps, o: functional_call(base, ps, (o,)))

    def vmapped():
        logits, value = vf(params, obs)
        sum(loss_of(logits[i], value[i]) for i in range(p)).backward()

    def members(unbind: bool, nchw: bool = False):
        def run():
            parts = {k: v.unbind(0) for k, v in params.items()} if unbind else params
            total = 0
            for i in range(p):
                ps = {k: v[i] for k, v in parts.items()}
                if nchw:  # a contiguous channels-first input (the trunk's permute gives channels-last)
                    x = obs[i].float().permute(0, 3, 1, 2).contiguous()
                    h = base.trunk.convs  # modules on meta, parameters passed in
                    h = functional_call(h, {k[12:]: v for k, v in ps.items() if k.startswith("trunk.convs.")}, (x,))
                    logits = functional_call(base.policy_head, {k[12:]: v for k, v in ps.items() if k.startswith("policy_head.")}, (h,))
                    value = functional_call(base.value_head, {k[11:]: v for k, v in ps.items() if k.startswith("value_head.")}, (h,)).squeeze(-1)
                else:
                    logits, value = functional_call(base, ps, (obs[i],))
                total = total + loss_of(logits, value)
            total.backward()
        return run

    def separate():
        for i in range(p):
            loss_of(*nets[i](obs[i])).backward()

    kinds = {"vmap": vmapped, "members (unbind)": members(True), "members (index)": members(False),
             "members (unbind, NCHW)": members(True, True), "separate nets": separate}
    variants = {(k, flag): f for k, f in kinds.items() for flag in (True, False)}
    times: dict = {v: [] for v in variants}
    before = torch.backends.mkldnn.enabled
    try:
        for r in range(reps + 2):
            for (k, flag), f in variants.items():
                for t in [*params.values(), *(q for n in nets for q in n.parameters())]:
                    t.grad = None
                torch.backends.mkldnn.enabled = flag
                t0 = time.perf_counter()
                f()
                if r >= 2:  # two warm-up rounds
                    times[k, flag].append(time.perf_counter() - t0)
    finally:
        torch.backends.mkldnn.enabled = before
    return {f"{k}, {'oneDNN' if flag else 'native'}": statistics.median(v) for (k, flag), v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--steps", type=int, default=8192, help="env steps per member (a multiple of 256)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--vmap-update", action="store_true", help="also the population with its update vmapped (before)")
    ap.add_argument("--micro", action="store_true", help="time the update's forward + backward alone")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.micro:
        for p in args.sizes:
            res = micro(p, max(5, 10 * args.repeats))
            ref = res["separate nets, oneDNN"]
            print(f"P={p}: update forward + backward of {p} x 128 rows (median ms; separate nets oneDNN / variant)")
            for k, v in res.items():
                print(f"  {k:32s} {v * 1e3:8.1f}  {ref / v:5.2f}x", flush=True)
        return
    best: dict[tuple[int, str], float] = {}
    for rep in range(args.repeats):
        for p in args.sizes:
            sides = ["population", "separate"] + (["population-vmap"] if args.vmap_update else [])
            if rep % 2:
                sides.reverse()
            for side in sides:
                rate = measure(p, args.steps, side.startswith("population"), side == "population-vmap")
                best[p, side] = max(best.get((p, side), 0.0), rate)
                print(f"repeat {rep + 1}  P={p:<3d} {side:10s} {rate:8,.0f} steps/s", flush=True)
    extra = f" {'vmap update':>12} {'ratio':>7}" if args.vmap_update else ""
    print(f"\n{'P':>4} {'population':>12} {'separate':>12} {'ratio':>7}{extra}   ({args.steps:,} steps per member, "
          f"best of {args.repeats}, 1 torch thread, records on)")
    rows = []
    for p in args.sizes:
        a, b = best[p, "population"], best[p, "separate"]
        row = {"P": p, "population_steps_per_s": a, "separate_steps_per_s": b, "ratio": a / b}
        line = f"{p:>4} {a:>12,.0f} {b:>12,.0f} {a / b:>6.2f}x"
        if args.vmap_update:
            c = best[p, "population-vmap"]
            row.update(population_vmap_update_steps_per_s=c, vmap_update_ratio=c / b)
            line += f" {c:>12,.0f} {c / b:>6.2f}x"
        rows.append(row)
        print(line)
    if args.json:
        args.json.write_text(json.dumps({"steps_per_member": args.steps, "repeats": args.repeats, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
