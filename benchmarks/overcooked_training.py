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

Shares ``Phases``, ``patched``, ``import_ebtl``, ``code_hashes`` and ``cpu_model`` with
``benchmarks/teacher_throughput.py`` and ``artifacts_env``, ``loadavg``, ``count_rows`` with
``benchmarks/transfer_throughput.py``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

import teacher_throughput as tt  # noqa: E402  (Phases, patched, import_ebtl, code_hashes, cpu_model)
from teacher_throughput import Phases, patched  # noqa: E402
from transfer_throughput import artifacts_env, count_rows, loadavg  # noqa: E402

RECIPE = ROOT / "recipes" / "overcooked" / "simple" / "teacher_o.yaml"
# config -> (model.arch, record_steps); None arch = the SB3 peer
SPECS = {
    "ebtl-oc-norecord": ("overcooked", False),
    "ebtl-oc-record": ("overcooked", True),
    "ebtl-mlp-norecord": ("mlp", False),
    "ebtl-mlp-record": ("mlp", True),
    "sb3-mlp": (None, False),
}
CONFIGS = tuple(SPECS)
EXTRA_CODE_FILES = ("ebtl_core/envs/overcooked.py", "ebtl_core/recipe.py")


# --------------------------------------------------------------------------------------------------
# ebtl
# --------------------------------------------------------------------------------------------------


def run_ebtl(cfg: str, steps: int, seed: int) -> dict:
    runner_mod, _, load_recipe, Store = tt.import_ebtl()
    from ebtl_core.envs.overcooked import OvercookedBatched

    arch, record = SPECS[cfg]
    overrides = [f"train.steps={steps}", f"train.record_steps={'true' if record else 'false'}",
                 f"model.arch={arch}", "train.eval_every=1000000000", "train.threads=1", f"seed={seed}"]
    recipe = load_recipe(RECIPE, overrides)
    phases = Phases()
    with tempfile.TemporaryDirectory(prefix="ebtl-ocbench-") as tmp:
        tmp_path = Path(tmp)
        art = tmp_path / "artifacts"
        with artifacts_env(art), Store.open(f"sqlite:///{tmp_path / 'bench.db'}") as store:
            # create_run records the git revision by running `git rev-parse`; not needed here (no git run)
            with patched(runner_mod, "git_revision", lambda: None):
                run_id = runner_mod.create_run(store, recipe, name=f"bench-{cfg}", recipe_path=str(RECIPE),
                                               command=None)
            runner = runner_mod.Runner(recipe, store, run_id, art)
            R, B = runner_mod.Runner, OvercookedBatched
            with contextlib.ExitStack() as stack:
                enter = stack.enter_context
                enter(patched(runner_mod, "collect", phases.wrap("rollout", runner_mod.collect)))
                enter(patched(runner_mod, "ppo_update", phases.wrap("update", runner_mod.ppo_update)))
                enter(patched(runner_mod, "gae", phases.wrap("gae", runner_mod.gae)))
                # env stepping inside training rollouts only (evaluation steps its own env)
                enter(patched(B, "step", phases.wrap("env_step", B.step, unless=("eval",))))
                enter(patched(R, "_write", phases.wrap("store_write", R._write)))
                enter(patched(store, "add_steps", phases.wrap("step_rows", store.add_steps)))
                enter(patched(R, "_evaluate", phases.wrap("eval", R._evaluate)))
                enter(patched(R, "_checkpoint", phases.wrap("checkpoint", R._checkpoint)))
                enter(patched(R, "_finish_teacher", phases.wrap("finish_teacher", R._finish_teacher)))
                t0, c0 = time.perf_counter(), time.process_time()
                summary = runner.run()
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            rows = count_rows(store, "steps", run_id)
            episodes = count_rows(store, "episodes", run_id)
            params = sum(p.numel() for p in runner.net.parameters())
    last_eval = summary.get("last_eval") or {}
    return tt.run_result(summary, phases, wall, cpu, step_rows=rows, episode_rows=episodes, parameters=params,
                         final_mean_return=last_eval.get("mean_return"))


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
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ebtl_core.envs.overcooked import OvercookedGymEnv

    _, _, load_recipe, _ = tt.import_ebtl()
    env_cfg = load_recipe(RECIPE).env

    def maker(i: int):
        return lambda: Monitor(OvercookedGymEnv(env_cfg, seed=seed, copy_index=i))

    venv = DummyVecEnv([maker(i) for i in range(hp["num_envs"])])
    return PPO(
        "MlpPolicy", venv,
        n_steps=hp["batch_size"] // hp["num_envs"], batch_size=hp["minibatch_size"], n_epochs=hp["epochs"],
        learning_rate=hp["lr"], gamma=hp["gamma"], gae_lambda=hp["gae_lambda"], clip_range=hp["clip_epsilon"],
        clip_range_vf=None, ent_coef=hp["entropy_coef"], vf_coef=hp["vf_coef"],
        normalize_advantage=hp["normalize_advantage"], max_grad_norm=1e12,
        policy_kwargs=dict(
            features_extractor_class=sb3_extractor_class(),
            features_extractor_kwargs=dict(hidden=tuple(hp["trunk_hidden"])),
            share_features_extractor=True,
            net_arch=dict(pi=[hp["hidden"]], vf=[hp["hidden"]]), activation_fn=nn.Tanh,
            ortho_init=False,  # ebtl uses PyTorch's default init
        ),
        seed=seed, device="cpu", verbose=0,
    )


def run_sb3(steps: int, seed: int, hp: dict) -> dict:
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(1)
    model = sb3_model(seed, hp)
    params = sum(p.numel() for p in model.policy.parameters())
    phases = Phases()
    with contextlib.ExitStack() as stack:
        stack.enter_context(patched(model, "collect_rollouts", phases.wrap("rollout", model.collect_rollouts)))
        stack.enter_context(patched(model, "train", phases.wrap("update", model.train)))
        stack.enter_context(patched(DummyVecEnv, "step_wait", phases.wrap("env_step", DummyVecEnv.step_wait)))
        t0, c0 = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=steps)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    done = int(model.num_timesteps)
    model.get_env().close()
    return {"steps": done, "seconds": seconds, "steps_per_s": done / seconds, "steps_per_s_excl_eval": done / seconds,
            "cpu_seconds": cpu, "steps_per_cpu_s_excl_eval": done / cpu, "step_rows": 0, "parameters": params,
            "phases": dict(phases.seconds), "phase_calls": dict(phases.calls), "threads": torch.get_num_threads()}


def recipe_hparams() -> dict:
    _, _, load_recipe, _ = tt.import_ebtl()
    r = load_recipe(RECIPE)
    p = r.ppo
    return {"num_envs": r.env.num_envs, "batch_size": p.batch_size, "minibatch_size": p.minibatch_size,
            "epochs": p.epochs, "lr": p.lr, "gamma": p.gamma, "gae_lambda": p.gae_lambda,
            "clip_epsilon": p.clip_epsilon, "vf_clip_ebtl": p.vf_clip, "vf_coef": p.vf_coef,
            "entropy_coef": p.entropy_coef, "normalize_advantage": p.normalize_advantage,
            "max_grad_norm_ebtl": p.max_grad_norm, "hidden": r.model.hidden,
            "trunk_hidden": list(r.model.trunk_hidden), "arch_default": r.model.arch,
            "record_steps_default": r.train.record_steps, "eval_episodes": r.train.eval_episodes,
            "episode_length": r.env.episode_length, "layout": r.env.layout}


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


def _pct_extra(fast: float, slow: float) -> float:
    """Extra time per step of the slower configuration, in %."""
    return 100.0 * (fast / slow - 1.0)


def _ratios(rate: dict[str, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    for arch in ("mlp", "oc"):
        on, off = rate.get(f"ebtl-{arch}-record"), rate.get(f"ebtl-{arch}-norecord")
        if on and off:
            out[f"{arch} record/norecord"] = on / off
            out[f"{arch}_record_overhead_pct"] = _pct_extra(off, on)
    if "sb3-mlp" in rate:
        for k in ("ebtl-mlp-norecord", "ebtl-mlp-record", "ebtl-oc-norecord", "ebtl-oc-record"):
            if k in rate:
                out[f"{k}/sb3-mlp"] = rate[k] / rate["sb3-mlp"]
    if "ebtl-oc-norecord" in rate and "ebtl-mlp-norecord" in rate:
        out["oc/mlp (norecord)"] = rate["ebtl-oc-norecord"] / rate["ebtl-mlp-norecord"]
    return out


def _paired(results: dict[str, list[dict]], key: str) -> dict[str, float]:
    """Median over repeats of the per-repeat ratios (each repeat's configs ran back to back)."""
    n = min(len(v) for v in results.values())
    per = [_ratios({k: v[i][key] for k, v in results.items()}) for i in range(n)]
    return {k: float(np.median([p[k] for p in per])) for k in per[0]} if per else {}


def summarise(results: dict[str, list[dict]], args, hp: dict, loads: list[float]) -> dict:
    best = {k: max(v, key=lambda r: r["steps_per_s_excl_eval"]) for k, v in results.items() if v}
    loads = [x for x in loads if x is not None]
    out = {
        "conditions": {
            "cpu": tt.cpu_model(), "logical_cpus": os.cpu_count(), "torch_threads": 1,
            "python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
            "steps_requested": args.steps, "repeats": args.repeats, "seed": args.seed,
            "best_of": "per config, the repeat with the highest steps/s excl. eval (wall clock)",
            "note": "interleaved repeats; the machine may be shared with other processes",
            "load_average_1min": {"start": loads[0] if loads else None, "end": loads[-1] if loads else None,
                                  "min": min(loads) if loads else None, "max": max(loads) if loads else None,
                                  "mean": float(np.mean(loads)) if loads else None},
            "code_sha256": args.code_hashes,
        },
        "hyperparameters": hp,
        "runs": results,
        "best": {k: {"steps": r["steps"], "seconds": r["seconds"], "steps_per_s": r["steps_per_s"],
                     "steps_per_s_excl_eval": r["steps_per_s_excl_eval"],
                     "median_steps_per_s_excl_eval": float(np.median([x["steps_per_s_excl_eval"] for x in results[k]])),
                     "best_steps_per_cpu_s_excl_eval": max(x["steps_per_cpu_s_excl_eval"] for x in results[k]),
                     "median_steps_per_cpu_s_excl_eval": float(np.median([x["steps_per_cpu_s_excl_eval"] for x in results[k]])),
                     "step_rows": r["step_rows"], "parameters": r["parameters"],
                     "phases": phase_row(r)} for k, r in best.items()},
    }
    for mod in ("stable_baselines3", "torchrl", "sqlalchemy"):
        try:
            out["conditions"][mod] = __import__(mod).__version__
        except ImportError:
            pass
    b = out["best"]
    out["ratios"] = {
        "best_wall": _ratios({k: v["steps_per_s_excl_eval"] for k, v in b.items()}),
        "median_wall": _ratios({k: v["median_steps_per_s_excl_eval"] for k, v in b.items()}),
        "paired_median_wall": _paired(results, "steps_per_s_excl_eval"),
        "best_cpu_time": _ratios({k: v["best_steps_per_cpu_s_excl_eval"] for k, v in b.items()}),
        "paired_median_cpu_time": _paired(results, "steps_per_cpu_s_excl_eval"),
        "best_wall_end_to_end": _ratios({k: v["steps_per_s"] for k, v in b.items()}),
    }
    return out


def table(summary: dict) -> str:
    b = summary["best"]
    n = summary["conditions"]["repeats"]
    lines = [f"| config | params | steps | step rows | steps/s end-to-end | steps/s excl. eval (best of {n}) "
             "| median excl. eval | steps per CPU-s (best) | median per CPU-s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k in CONFIGS:
        if k not in b:
            continue
        r = b[k]
        e2e = f"{r['steps_per_s']:,.0f}" + (" (no eval)" if k.startswith("sb3") else "")
        lines.append(f"| {k} | {r['parameters']:,} | {r['steps']:,} | {r['step_rows']:,} | {e2e} | "
                     f"**{r['steps_per_s_excl_eval']:,.0f}** | {r['median_steps_per_s_excl_eval']:,.0f} | "
                     f"{r['best_steps_per_cpu_s_excl_eval']:,.0f} | {r['median_steps_per_cpu_s_excl_eval']:,.0f} |")
    lines += ["", "Ratios (excl. eval unless named; overhead = extra time per step of the slower config):", ""]
    bases = [k for k, v in summary["ratios"].items() if v]
    names = list(summary["ratios"][bases[0]]) if bases else []
    lines.append("| ratio | " + " | ".join(x.replace("_", " ") for x in bases) + " |")
    lines.append("|---|" + "---:|" * len(bases))
    for name in names:
        cells = []
        for basis in bases:
            v = summary["ratios"][basis].get(name)
            cells.append("-" if v is None else (f"{v:+.1f}%" if name.endswith("_pct") else f"{v:.3f}x"))
        lines.append(f"| {name.replace('_', ' ')} | " + " | ".join(cells) + " |")
    lines += ["", "Where the time goes (seconds, best repeat of each):", "",
              "| config | env step | rest of rollout | PPO update | step rows | other writes | eval | other | total |",
              "|---|" + "---:|" * 8]
    for k in CONFIGS:
        if k not in b:
            continue
        p = b[k]["phases"]
        lines.append(f"| {k} | " + " | ".join(f"{p[c]:.2f}" for c in (
            "env_step", "rollout_rest", "update", "step_rows", "other_writes", "eval", "other", "total")) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=96_000, help="env steps per run (default 96000 = 10 updates)")
    ap.add_argument("--repeats", type=int, default=2, help="repeats per config; the best is reported (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=CONFIGS, action="append", help="run only these configs (repeatable)")
    ap.add_argument("--no-warmup", action="store_true", help="skip the short untimed warm-up run of each config")
    ap.add_argument("--json", type=Path, help="write all runs, best, ratios and conditions as JSON")
    ap.add_argument("--markdown", type=Path, help="write the result tables as markdown")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")

    torch.set_num_threads(1)
    with patched(tt, "CODE_FILES", tt.CODE_FILES + EXTRA_CODE_FILES):
        args.code_hashes = tt.code_hashes()
    configs = args.only or list(CONFIGS)
    hp = recipe_hparams()
    loads = [loadavg()]
    print(f"CPU: {tt.cpu_model()} ({os.cpu_count()} logical), torch {torch.__version__}, 1 thread; "
          f"{args.steps} steps x {args.repeats} repeats, interleaved; load average {loads[0]}", flush=True)

    def one(cfg: str, steps: int) -> dict:
        if cfg.startswith("sb3"):
            return run_sb3(steps, args.seed, hp)
        return run_ebtl(cfg, steps, args.seed)

    if not args.no_warmup:
        for cfg in configs:  # one update each: torch / TorchRL lazy initialisation out of the timed runs
            one(cfg, hp["batch_size"])
    results: dict[str, list[dict]] = {k: [] for k in configs}
    for rep in range(args.repeats):
        for cfg in configs:
            res = one(cfg, args.steps)
            res["load_average_after"] = loadavg()
            loads.append(res["load_average_after"])
            results[cfg].append(res)
            ev = res["phases"].get("eval", 0.0)
            print(f"  repeat {rep + 1} {cfg:18s} {res['steps']:>8,} steps {res['seconds']:7.2f} s  "
                  f"{res['steps_per_s']:7,.0f} steps/s end-to-end  {res['steps_per_s_excl_eval']:7,.0f} excl. eval "
                  f"{res['steps_per_cpu_s_excl_eval']:7,.0f} per CPU-s (eval {ev:.2f} s, {res['step_rows']:,} step rows, "
                  f"load {res['load_average_after']})", flush=True)
    summary = summarise(results, args, hp, loads)
    text = table(summary)
    print()
    print(text)
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2, default=float))
    if args.markdown:
        c = summary["conditions"]
        la = c["load_average_1min"]
        head = (f"CPU {c['cpu']} ({c['logical_cpus']} logical CPUs), 1 torch thread, {c['steps_requested']} steps "
                f"requested, best of {c['repeats']} interleaved repeats, load average (1 min) {la['start']:.2f} at "
                f"start, {la['min']:.2f}-{la['max']:.2f} during, {la['end']:.2f} at end.\n\n")
        args.markdown.write_text(head + text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
