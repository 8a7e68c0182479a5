"""Teacher-training throughput on Overcooked (Simple Room, Recipe (O) teacher), ebtl vs Stable-Baselines3.

Measures, in ONE process and interleaved repeat by repeat (so a busy neighbour on a shared machine
hits all configurations alike), env steps per second of teacher training with the paper's Overcooked
PPO (``recipes/overcooked/simple/teacher_o.yaml``: 24 envs, batch 9,600 = 400 steps x 24, minibatch
1,600, 8 epochs) for

* ``ebtl-oc-norecord`` -- ebtl's default Overcooked network (``model.arch: overcooked``: the flat
  observation plus 29 parameter-free relational features, dense 256-256 ReLU trunk, 64-wide Tanh
  heads) with per-step rows off (``train.record_steps=false``, the recipe's default for teachers);
* ``ebtl-oc-record``   -- the same with per-step rows written to the store;
* ``ebtl-mlp-norecord`` / ``ebtl-mlp-record`` -- ``model.arch: mlp`` (the plain 256-256 ReLU trunk on
  the 182-long observation, the same heads), record off / on;
* ``sb3-mlp``          -- Stable-Baselines3 PPO on the same env with the same hyperparameters and the
  same network as ``ebtl-mlp-*`` (the like-for-like peer; below).

All on CPU with one torch thread. Each ebtl run gets a fresh temporary SQLite database and
``EBTL_ARTIFACTS`` directory and goes through the real ``create_run`` + ``Runner.run`` path (store
writes, the final checkpoint, the final energy scoring of the teacher's 10,000 most recent states).
``train.eval_every`` is set past the budget, but the runner still evaluates at step 0 and at the end
(32 episodes of 400 steps each); that time is measured and throughput is reported both end-to-end
and excluding evaluation. SB3's ``learn`` evaluates nothing, so the ebtl/SB3 ratios use excl. eval.

SB3 peer: ``PPO("MlpPolicy", DummyVecEnv([Monitor(OvercookedGymEnv(cfg, seed, copy_index=i))
for i in range(24)]))`` with n_steps=400, batch_size=1600, n_epochs=8, gamma 0.99, gae_lambda 0.6,
clip 0.2, ent_coef 0.1, vf_coef 0.5, lr 0.001, normalize_advantage=False, clip_range_vf=None
(ebtl's recipe has vf_clip 10), max_grad_norm=1e12 (ebtl does not clip; SB3 always computes the
norm). The network: SB3's ``net_arch=dict(pi=[256, 256, 64], vf=[256, 256, 64])`` would be two
separate 256-256 trunks (twice the trunk work of ebtl's one shared trunk), so instead the shared
trunk is SB3's features extractor (``share_features_extractor=True``, the default): an MLP
Linear(182, 256) ReLU Linear(256, 256) ReLU, then ``net_arch=dict(pi=[64], vf=[64])`` with Tanh,
then SB3's action / value layers: exactly ebtl's ``arch: mlp`` ActorCritic, same parameter count
(``ortho_init=False``: ebtl uses PyTorch's default init).

    .venv/bin/python benchmarks/overcooked_training.py                     # 96k steps, best of 2
    .venv/bin/python benchmarks/overcooked_training.py --repeats 3 --json out.json --markdown out.md
    .venv/bin/python benchmarks/overcooked_training.py --update --repeats 5   # the PPO update alone

``ebtl-oc-energy-norecord`` is the energy-regularised teacher (``teacher_o_energy.yaml``: the energy
loss over 128 ID + 128 OOD states per minibatch, its OOD set built from 100 random episodes before
training, which the timed run includes).

``--update`` times the PPO update alone, in CPU seconds, on a real batch (the recipe's 9,600 steps,
collected by the runner) for the plain MLP, the ``overcooked`` network, the energy teacher and a
kickstarting student (``recipe_1to3.yaml --method ksrl``, its teacher an untrained net of the same
shape: the update's work does not depend on the teacher's weights), interleaved with its **GEMM
floor**: the matrix products the update cannot avoid (per minibatch and dense layer the forward
``addmm``, the weight gradient and, but for the first layer, the input gradient, at the minibatch's
shapes: the energy rows through the trunk and policy head, the minibatch alone through the value
head) run back to back as plain ``torch.addmm`` / ``mm`` calls: on hot operands (one set, reused:
in cache) and on cold ones (16 sets cycled, as the update's fresh activations come from memory).
floor / update is the share of this machine's sgemm rate for the update's own shapes that the
update reaches; the update's rate is also given against a 2048^3 sgemm in the same process.

The timing, the scratch stores, the SB3 set-up shared with the MiniGrid peer, the options and the
report tables are ``benchmarks/harness.py``'s.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

import harness as h

RECIPE = h.ROOT / "recipes" / "overcooked" / "simple" / "teacher_o.yaml"
ENERGY_RECIPE = RECIPE.with_name("teacher_o_energy.yaml")
KSRL_RECIPE = RECIPE.with_name("recipe_1to3.yaml")
# config -> (model.arch, record_steps); None arch = the SB3 peer
SPECS = {
    "ebtl-oc-norecord": ("overcooked", False),
    "ebtl-oc-energy-norecord": ("overcooked", False),
    "ebtl-oc-record": ("overcooked", True),
    "ebtl-mlp-norecord": ("mlp", False),
    "ebtl-mlp-record": ("mlp", True),
    "sb3-mlp": (None, False),
}
CONFIGS = tuple(SPECS)
CODE_FILES = h.TRAINING_CODE_FILES + h.OVERCOOKED_CODE_FILES + ("ebtl_core/recipe.py",)


# --------------------------------------------------------------------------------------------------
# ebtl
# --------------------------------------------------------------------------------------------------


def run_ebtl(cfg: str, steps: int, seed: int) -> dict:
    from ebtl_core.envs.overcooked import OvercookedBatched

    arch, record = SPECS[cfg]
    overrides = [f"train.steps={steps}", f"train.record_steps={'true' if record else 'false'}",
                 f"model.arch={arch}", "train.eval_every=1000000000", "train.threads=1", f"seed={seed}"]
    recipe = h.load(ENERGY_RECIPE if "energy" in cfg else RECIPE, overrides)

    def measure(store, run_id, runner) -> dict:
        return {"step_rows": h.count_rows(store, "steps", run_id), "episode_rows": h.count_rows(store, "episodes", run_id),
                "parameters": sum(p.numel() for p in runner.net.parameters())}

    summary, phases, wall, cpu, measured = h.run_ebtl(
        recipe, RECIPE, f"bench-{cfg}", env_cls=OvercookedBatched, prefix="ebtl-ocbench-",
        phase_names=("rollout", "update", "gae", "env_step", "store_write", "step_rows", "eval", "checkpoint",
                     "finish_teacher"),
        measure=measure)
    last_eval = summary.get("last_eval") or {}
    return h.run_result(summary, phases, wall, cpu, **measured, final_mean_return=last_eval.get("mean_return"))


# --------------------------------------------------------------------------------------------------
# Stable-Baselines3 peer
# --------------------------------------------------------------------------------------------------


def sb3_extractor_class():
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class MLPTrunkExtractor(BaseFeaturesExtractor):
        """ebtl's MLPTrunk (nets.py): Linear(obs, 256) ReLU Linear(256, 256) ReLU, shared by both heads."""

        def __init__(self, observation_space, hidden=(256, 256)):
            super().__init__(observation_space, hidden[-1])
            layers: list[nn.Module] = []
            last = int(np.prod(observation_space.shape))
            for width in hidden:
                layers += [nn.Linear(last, width), nn.ReLU()]
                last = width
            self.layers = nn.Sequential(*layers)

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.layers(obs.float())

    return MLPTrunkExtractor


def sb3_model(seed: int, hp: dict):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ebtl_core.envs.overcooked import OvercookedGymEnv

    env_cfg = h.load(RECIPE).env

    def maker(i: int):
        return lambda: Monitor(OvercookedGymEnv(env_cfg, seed=seed, copy_index=i))

    venv = DummyVecEnv([maker(i) for i in range(hp["num_envs"])])
    return h.sb3_ppo("MlpPolicy", venv, hp, seed, features_extractor_class=sb3_extractor_class(),
                     features_extractor_kwargs=dict(hidden=tuple(hp["trunk_hidden"])),
                     share_features_extractor=True)


def run_sb3(steps: int, seed: int, hp: dict) -> dict:
    torch.set_num_threads(1)
    model = sb3_model(seed, hp)
    params = sum(p.numel() for p in model.policy.parameters())
    return h.run_sb3(model, steps, step_rows=0, parameters=params)


def recipe_hparams() -> dict:
    r = h.load(RECIPE)
    return {**h.ppo_hparams(r), "trunk_hidden": list(r.model.trunk_hidden), "arch_default": r.model.arch,
            "record_steps_default": r.train.record_steps, "eval_episodes": r.train.eval_episodes,
            "episode_length": r.env.episode_length, "layout": r.env.layout}


# --------------------------------------------------------------------------------------------------
# the update alone, against its GEMM floor (--update)
# --------------------------------------------------------------------------------------------------

#: update config -> (recipe, model.arch, extra overrides)
UPDATE_CASES = {
    "mlp": (RECIPE, "mlp", []),
    "overcooked": (RECIPE, "overcooked", []),
    "overcooked-energy": (ENERGY_RECIPE, "overcooked", []),
    "overcooked-ksrl": (KSRL_RECIPE, "overcooked", ["transfer.method=ksrl"]),
}


def update_case(stack, name: str, seed: int):
    """A started Runner of the case and the flat batch of one real rollout (the recipe's 9,600 steps)."""
    import tempfile
    from pathlib import Path

    from ebtl_core.methods.base import Teacher
    from ebtl_core.runner import Runner, build_net
    from ebtl_core.store import Store

    path, arch, extra = UPDATE_CASES[name]
    recipe = h.load(path, [f"model.arch={arch}", "train.threads=1", "train.eval_every=1000000000", f"seed={seed}",
                           *extra])
    tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="ebtl-ocupdate-")))
    stack.enter_context(h.artifacts_env(tmp / "art"))
    store = stack.enter_context(Store.open(f"sqlite:///{tmp / 'b.db'}"))
    teacher = None
    if recipe.kind == "transfer":
        from ebtl_core.envs import make_env
        env = make_env(recipe.env, seed)
        teacher = Teacher(build_net(recipe, env.obs_shape, env.num_actions), np.zeros(16, np.float32))
    import ebtl_core.runner as runner_mod
    run_id = h.create_run(runner_mod, store, recipe, f"update-{name}", path, **({"teacher": teacher} if teacher else {}))
    runner = Runner(recipe, store, run_id, tmp / "art", teacher=teacher)
    runner.start(False)
    return runner, runner.update_batch(runner.collector().run(runner.net))


def gemm_floor(net, minibatch: int, extra_rows: int, minibatches: int, sets: int = 1):
    """(callable, GFLOP): the update's unavoidable matrix products as plain calls (see the docstring);
    ``sets`` > 1 cycles through that many distinct operand sets (cold: each minibatch's operands come
    from memory, as the update's fresh activations do, not from cache)."""
    layers = []
    for part, rows in ((net.trunk, minibatch + extra_rows), (net.policy_head, minibatch + extra_rows),
                       (net.value_head, minibatch)):
        for m in part.modules():
            if isinstance(m, nn.Linear):
                layers.append((rows, m.in_features, m.out_features, bool(layers)))  # no input grad for the first
    g = torch.Generator().manual_seed(0)
    flops = sum(2 * rows * k * n * (3 if input_grad else 2) for rows, k, n, input_grad in layers)
    ops = [[(torch.randn(rows, k, generator=g), torch.randn(n, k, generator=g), torch.randn(n, generator=g),
             torch.randn(rows, n, generator=g), input_grad) for rows, k, n, input_grad in layers] for _ in range(sets)]

    def run():
        for j in range(minibatches):
            for x, w, b, dy, input_grad in ops[j % sets]:
                torch.addmm(b, x, w.t())
                dy.t().mm(x)
                if input_grad:
                    dy.mm(w)
    return run, flops * minibatches / 1e9


def run_update_mode(args) -> int:
    import contextlib
    import time

    from ebtl_core.ppo import ppo_update

    torch.set_num_threads(1)
    loads = [h.loadavg()]
    print(f"CPU: {h.cpu_model()}, torch {torch.__version__}, 1 thread; the PPO update alone, {args.repeats} interleaved "
          f"repeats; load average {loads[0]}", flush=True)
    a = torch.randn(2048, 2048)
    a.mm(a)
    big = float("inf")
    for _ in range(3):  # CPU time, as everything here
        t0 = time.process_time()
        a.mm(a)
        big = min(big, time.process_time() - t0)
    big_rate = 2 * 2048 ** 3 / big / 1e9
    with contextlib.ExitStack() as stack:
        cases = {}
        for name in UPDATE_CASES:
            runner, flat = update_case(stack, name, args.seed)
            cfg = runner.recipe.ppo
            e = runner.recipe.energy
            extra = 2 * e.batch if (runner.recipe.kind == "teacher" and e.regularize) else 0
            minibatches = cfg.epochs * -(-cfg.batch_size // cfg.minibatch_size)
            floor, gflop = gemm_floor(runner.net, cfg.minibatch_size, extra, minibatches)
            cold, _ = gemm_floor(runner.net, cfg.minibatch_size, extra, minibatches, sets=16)

            def update(runner=runner, flat=flat):
                return ppo_update(runner.loss, runner.optimizer, runner.net, flat, runner.recipe.ppo, runner.generator,
                                  runner.terms, runner.step)
            update(), floor(), cold()  # warm-up
            cases[name] = {"update": update, "floor": floor, "cold": cold, "gflop": gflop, "u": [], "f": [], "c": []}
        for rep in range(args.repeats):
            for name, c in cases.items():
                for key, fn in (("u", c["update"]), ("f", c["floor"]), ("c", c["cold"])):
                    t0 = time.process_time()
                    fn()
                    c[key].append(time.process_time() - t0)
            loads.append(h.loadavg())
            print(f"  repeat {rep + 1}: " + "  ".join(f"{n} {c['u'][-1]:.3f}/{c['f'][-1]:.3f}/{c['c'][-1]:.3f} s"
                                                     for n, c in cases.items())
                  + f"  (update / hot floor / cold floor, CPU s; load {loads[-1]})", flush=True)
    rows = {}
    for name, c in cases.items():
        u, f, cf = min(c["u"]), min(c["f"]), min(c["c"])
        rows[name] = {"update_cpu_s_best": u, "update_cpu_s_median": float(np.median(c["u"])), "floor_cpu_s_best": f,
                      "cold_floor_cpu_s_best": cf, "gflop": c["gflop"], "update_gflops": c["gflop"] / u,
                      "floor_gflops": c["gflop"] / f, "cold_floor_gflops": c["gflop"] / cf, "floor_share": f / u,
                      "cold_floor_share": cf / u, "sgemm_2048_share": c["gflop"] / u / big_rate,
                      "floor_share_median": float(np.median([b / a for a, b in zip(c["u"], c["f"])]))}
    lines = [f"The update against its GEMM floor (CPU s per update of 9,600 steps x 8 epochs, best of {args.repeats}; "
             f"a 2048^3 sgemm ran at {big_rate:.1f} GFLOP/s; load average {min(loads):.2f}-{max(loads):.2f}):", "",
             "| update | GFLOP | update s (best) | median | GFLOP/s | hot floor s | GFLOP/s | cold floor s | GFLOP/s "
             "| hot floor / update | paired median | cold floor / update | update / 2048^3 sgemm |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['gflop']:.1f} | {r['update_cpu_s_best']:.3f} | {r['update_cpu_s_median']:.3f} | "
                     f"{r['update_gflops']:.1f} | {r['floor_cpu_s_best']:.3f} | {r['floor_gflops']:.1f} | "
                     f"{r['cold_floor_cpu_s_best']:.3f} | {r['cold_floor_gflops']:.1f} | {100 * r['floor_share']:.0f}% | "
                     f"{100 * r['floor_share_median']:.0f}% | {100 * r['cold_floor_share']:.0f}% | "
                     f"{100 * r['sgemm_2048_share']:.0f}% |")
    print("\n" + "\n".join(lines))
    if args.json:
        import json
        args.json.write_text(json.dumps({"cpu": h.cpu_model(), "loads": loads, "sgemm_2048_gflops": big_rate,
                                         "updates": rows, "code_sha256": h.code_hashes(CODE_FILES)}, indent=2))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")
    return 0


# --------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------


def phase_row(res: dict) -> dict[str, float]:
    ph, total = res["phases"], res["seconds"]
    rollout, env = ph.get("rollout", 0.0), ph.get("env_step", 0.0)
    write = ph.get("store_write", 0.0)
    named = ("rollout", "update", "store_write", "eval")  # gae, checkpoint, final scoring, metrics -> other
    return {"env_step": env, "rollout_rest": rollout - env, "update": ph.get("update", 0.0),
            "step_rows": ph.get("step_rows", 0.0), "other_writes": write - ph.get("step_rows", 0.0),
            "eval": ph.get("eval", 0.0), "other": total - sum(ph.get(k, 0.0) for k in named), "total": total}


def _ratios(rate: dict[str, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    for arch in ("mlp", "oc"):
        on, off = rate.get(f"ebtl-{arch}-record"), rate.get(f"ebtl-{arch}-norecord")
        if on and off:
            out[f"{arch} record/norecord"] = on / off
            out[f"{arch}_record_overhead_pct"] = h.pct_extra(off, on)
    if "sb3-mlp" in rate:
        for k in ("ebtl-mlp-norecord", "ebtl-mlp-record", "ebtl-oc-norecord", "ebtl-oc-record", "ebtl-oc-energy-norecord"):
            if k in rate:
                out[f"{k}/sb3-mlp"] = rate[k] / rate["sb3-mlp"]
    if "ebtl-oc-norecord" in rate and "ebtl-mlp-norecord" in rate:
        out["oc/mlp (norecord)"] = rate["ebtl-oc-norecord"] / rate["ebtl-mlp-norecord"]
    if "ebtl-oc-energy-norecord" in rate and "ebtl-oc-norecord" in rate:
        out["oc energy/plain teacher (norecord)"] = rate["ebtl-oc-energy-norecord"] / rate["ebtl-oc-norecord"]
    return out


def summarise(results: dict[str, list[dict]], args, hp: dict, loads: list[float]) -> dict:
    conditions = h.conditions(args, loads, numpy=np.__version__,
                              **h.versions("stable_baselines3", "torchrl", "sqlalchemy"))
    return h.summary(results, h.best_runs(results, phase_row, ("step_rows", "parameters")), _ratios, conditions,
                     hyperparameters=hp)


def table(summary: dict) -> str:
    def cells(k: str, r: dict) -> list[str]:
        e2e = f"{r['steps_per_s']:,.0f}" + (" (no eval)" if k.startswith("sb3") else "")
        return [f"{r['parameters']:,}", f"{r['steps']:,}", f"{r['step_rows']:,}", e2e, *h.throughput_cells(r)]

    lines = h.best_table(summary, CONFIGS, ["params", "steps", "step rows", "steps/s end-to-end",
                                            *h.THROUGHPUT_HEADINGS], cells)
    lines += h.ratio_table(summary, "Ratios (excl. eval unless named; overhead = extra time per step of the slower "
                                    "config):")
    lines += h.phase_table(summary, CONFIGS, {
        "env_step": "env step", "rollout_rest": "rest of rollout", "update": "PPO update", "step_rows": "step rows",
        "other_writes": "other writes", "eval": "eval", "other": "other", "total": "total"})
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = h.training_parser(__doc__, CONFIGS, 96_000, "env steps per run (default 96000 = 10 updates)")
    ap.add_argument("--update", action="store_true", help="time the PPO update alone against its GEMM floor")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    if args.update:
        if args.only:
            ap.error("--only picks training configs; --update times the four updates (mlp, overcooked, energy, "
                     "kickstarting) together")
        return run_update_mode(args)

    torch.set_num_threads(1)
    args.code_hashes = h.code_hashes(CODE_FILES)
    configs = args.only or list(CONFIGS)
    hp = recipe_hparams()
    loads = [h.loadavg()]
    print(h.start_line(args, loads), flush=True)

    def one(cfg: str, steps: int) -> dict:
        if cfg.startswith("sb3"):
            return run_sb3(steps, args.seed, hp)
        return run_ebtl(cfg, steps, args.seed)

    if not args.no_warmup:
        for cfg in configs:  # one update each: torch / TorchRL lazy initialisation out of the timed runs
            one(cfg, hp["batch_size"])
    results = h.interleave(configs, args.repeats, lambda cfg: one(cfg, args.steps), widths=(18, 8, 7), loads=loads)
    summary = summarise(results, args, hp, loads)
    c = summary["conditions"]
    h.report(args, summary, table(summary),
             head=f"CPU {c['cpu']} ({c['logical_cpus']} logical CPUs), 1 torch thread, {c['steps_requested']} steps "
                  f"requested, best of {c['repeats']} interleaved repeats, {h.load_note(c)}.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
