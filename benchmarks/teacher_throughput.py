"""Teacher-training throughput on the MiniGrid Alternating Goal source task.

Measures, in ONE process and interleaved repeat by repeat (so a busy neighbour on a shared machine
hits all of them alike), env steps per second of

* ``ebtl-record``   -- ebtl's PPO teacher run (``recipes/minigrid/alt_goal/teacher.yaml``) with the
  per-step rows written to the store (``train.record_steps=true``, the default);
* ``ebtl-norecord`` -- the same with ``train.record_steps=false``;
* ``sb3``           -- Stable-Baselines3 PPO on the same env and hyperparameters (the peer);
* ``torch-bound``   -- the pure-PyTorch bound: the same network's work per 256 steps (32 rollout
  forwards at 8 copies with sampling, the update's minibatch forward / backward / Adam steps) in
  plain PyTorch, no env, no TorchRL, no store (``harness.torch_bound``; ``benchmarks/torch_bound.py``
  runs it alone);
* ``sb3-nodnn``     -- opt-in (``--only sb3-nodnn`` or ``--with-sb3-nodnn``): the same SB3 run with oneDNN
  convolutions switched off inside ``collect_rollouts``, the setting ebtl's rollout uses below 16 env
  copies (``ebtl_core.rollout.ONEDNN_MIN_BATCH``), so the two rollouts run the same kernels.

All on CPU with one torch thread. Each ebtl run gets a fresh temporary SQLite database and artifacts
directory and goes through the real ``create_run`` + ``Runner.run`` path (store writes, the final
checkpoint, the final energy scoring of the teacher's states). ``train.eval_every`` is set past the
budget, but the runner still evaluates once at step 0 and once at the end (32 episodes each); that
time is measured separately and reported both ways ("end-to-end" and "excl. eval"). SB3's ``learn``
does no evaluation, so the fair ratio is the "excl. eval" one.

Each run also gets a phase breakdown (rollout, of which env stepping; PPO update; store writes;
evaluation; other) from timers wrapped around the runner's / SB3's own functions (a few dozen calls
per run, no measurable overhead). ``--profile`` additionally runs one ebtl run under cProfile and
prints the top functions inside the rollout and inside the update.

    .venv/bin/python benchmarks/teacher_throughput.py                      # 20k steps, best of 2
    .venv/bin/python benchmarks/teacher_throughput.py --steps 50000 --repeats 3 \
        --json bench.json --markdown bench.md --profile

SB3 peer, differences that remain (documented in docs/benchmarks.md): SB3 PPO has no action masking
(ebtl samples from masked logits: one masked_fill + log_softmax per step more); SB3 always computes
the gradient norm (max_grad_norm is set huge so it never clips; ebtl has no clipping);
clip_range_vf=None in SB3 while ebtl's recipe has vf_clip=10 (with returns in [0, 1] it never binds,
but ebtl's loss still computes it); SB3 transposes the (9, 9, 3) observation to channels-first in a
VecTransposeImage wrapper, ebtl permutes inside the network; Monitor wraps each SB3 env (episode
statistics, as ebtl records them).
"""
from __future__ import annotations

import cProfile
import os
import pstats

import torch
from torch import nn

import harness as h

RECIPE = h.ROOT / "recipes" / "minigrid" / "alt_goal" / "teacher.yaml"
CONFIGS = ("ebtl-record", "ebtl-norecord", "sb3", "torch-bound", "sb3-nodnn")
DEFAULT_CONFIGS = CONFIGS[:4]
PEERS = ("sb3", "sb3-nodnn", "torch-bound")
CODE_FILES = h.TRAINING_CODE_FILES


# --------------------------------------------------------------------------------------------------
# ebtl
# --------------------------------------------------------------------------------------------------


def run_ebtl(steps: int, record: bool, seed: int, profiles: dict[str, cProfile.Profile] | None = None) -> dict:
    overrides = [f"train.steps={steps}", f"train.record_steps={'true' if record else 'false'}",
                 "train.eval_every=1000000000", "train.threads=1", f"seed={seed}"]
    recipe = h.load(RECIPE, overrides)

    def measure(store, run_id, runner) -> dict:
        return {"step_rows": h.count_rows(store, "steps", run_id) if record else 0}

    summary, phases, wall, cpu, measured = h.run_ebtl(
        recipe, RECIPE, f"bench-{'rec' if record else 'norec'}", env_cls=h.env_class(recipe), profiles=profiles,
        phase_names=("rollout", "update", "gae", "env_step", "store_write", "eval", "checkpoint", "finish_teacher"),
        measure=measure)
    last_eval = summary.get("last_eval") or {}
    return h.run_result(summary, phases, wall, cpu, **measured, final_success_rate=last_eval.get("success_rate"))


# --------------------------------------------------------------------------------------------------
# Stable-Baselines3 peer
# --------------------------------------------------------------------------------------------------


def sb3_extractor_class():
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class GridConvExtractor(BaseFeaturesExtractor):
        """ebtl's GridConvTrunk (nets.py): Conv2d(3,16,2) ReLU MaxPool2d(2) Conv2d(16,32,2) ReLU
        Conv2d(32,64,2) ReLU Flatten. SB3 hands it channels-first observations (VecTransposeImage,
        (H, W, C) -> (C, H, W), the same permutation ebtl does inside its trunk); it also accepts
        channels-last and permutes as ebtl does."""

        def __init__(self, observation_space):
            shape = tuple(observation_space.shape)
            self.channels_last = shape[-1] in (1, 3, 4) and shape[0] not in (1, 3, 4)
            c, hh, w = (shape[2], shape[0], shape[1]) if self.channels_last else shape
            features = 64 * (((hh - 1) // 2) - 2) * (((w - 1) // 2) - 2)
            super().__init__(observation_space, features)
            self.convs = nn.Sequential(
                nn.Conv2d(c, 16, 2), nn.ReLU(), nn.MaxPool2d(2),
                nn.Conv2d(16, 32, 2), nn.ReLU(),
                nn.Conv2d(32, 64, 2), nn.ReLU(),
                nn.Flatten(),
            )

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            if self.channels_last:
                obs = obs.permute(0, 3, 1, 2)
            return self.convs(obs.float())

    return GridConvExtractor


def sb3_model(seed: int, hp: dict):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ebtl_core.envs.fourrooms import FourRoomsEnv

    def make():
        return Monitor(FourRoomsEnv(task="alt_goal", variant="source"))

    venv = DummyVecEnv([make for _ in range(hp["num_envs"])])
    return h.sb3_ppo("CnnPolicy", venv, hp, seed, features_extractor_class=sb3_extractor_class(),
                     normalize_images=False)


def run_sb3(steps: int, seed: int, hp: dict, rollout_onednn: bool = True) -> dict:
    """SB3's ``learn``; ``rollout_onednn=False`` switches oneDNN convolutions off inside
    ``collect_rollouts`` only (as ebtl's rollout does below 16 env copies), the update keeps them."""
    from ebtl_core.rollout import onednn

    torch.set_num_threads(1)
    model = sb3_model(seed, hp)
    inner = model.collect_rollouts

    def collect_without_onednn(*args, **kwargs):
        with onednn(False):
            return inner(*args, **kwargs)

    return h.run_sb3(model, steps, collect=None if rollout_onednn else collect_without_onednn)


def recipe_hparams() -> dict:
    r = h.load(RECIPE)
    return {**h.ppo_hparams(r), "eval_episodes": r.train.eval_episodes, "max_steps": r.env.max_steps,
            "room_size": r.env.room_size}


# --------------------------------------------------------------------------------------------------
# profile
# --------------------------------------------------------------------------------------------------


def profile_ebtl(steps: int, seed: int, top: int) -> str:
    """One ebtl-record run with a separate cProfile profiler switched on inside each phase, so the
    top functions of the rollout, the update and the store writes are listed apart."""
    import io

    profiles = {name: cProfile.Profile() for name in ("rollout", "update", "store_write")}
    res = run_ebtl(steps, record=True, seed=seed, profiles=profiles)
    out = [f"cProfile of one ebtl-record run ({res['steps']:,} steps, {res['steps_per_s']:,.0f} steps/s under the "
           f"profiler; cProfile inflates Python-call-heavy code, so read shares, not absolute times)"]
    for name, prof in profiles.items():
        s = io.StringIO()
        st = pstats.Stats(prof, stream=s)
        total = sum(v[2] for v in st.stats.values())
        for key in ("cumulative", "tottime"):
            s.seek(0); s.truncate()
            st.sort_stats(key).print_stats(top)
            body = s.getvalue()
            body = body[body.find("   ncalls"):] if "   ncalls" in body else body
            out.append(f"\n=== {name}: {total:.2f} s profiled, top {top} by {key} ===\n{body.rstrip()}")
    return "\n".join(out)


# --------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------


def phase_row(res: dict) -> dict[str, float]:
    ph, total = res["phases"], res["seconds"]
    rollout = ph.get("rollout", 0.0)
    env = ph.get("env_step", 0.0)
    named = ("rollout", "update", "store_write", "eval")  # gae, checkpoint, final scoring -> other
    other = total - sum(ph.get(k, 0.0) for k in named)
    return {"env_step": env, "rollout_policy_etc": rollout - env, "update": ph.get("update", 0.0),
            "store_write": ph.get("store_write", 0.0), "eval": ph.get("eval", 0.0),
            "other": other}


def _ratios(rate: dict[str, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    if "ebtl-record" in rate and "ebtl-norecord" in rate:
        out["record_overhead_pct"] = h.pct_extra(rate["ebtl-norecord"], rate["ebtl-record"])
    for peer in PEERS:
        if peer in rate:
            for k in ("ebtl-record", "ebtl-norecord"):
                if k in rate:
                    out[f"{k}/{peer}"] = rate[k] / rate[peer]
    if "sb3" in rate and "sb3-nodnn" in rate:
        out["sb3-nodnn/sb3"] = rate["sb3-nodnn"] / rate["sb3"]
    if "sb3" in rate and "torch-bound" in rate:
        out["sb3/torch-bound"] = rate["sb3"] / rate["torch-bound"]
    return out


def summarise(results: dict[str, list[dict]], args, hp: dict) -> dict:
    conditions = h.conditions(args, load_average_at_end=os.getloadavg() if hasattr(os, "getloadavg") else None,
                              **h.versions("stable_baselines3", "torchrl"))
    return h.summary(results, h.best_runs(results, phase_row), _ratios, conditions, paired_ratios=False,
                     hyperparameters=hp)


def table(summary: dict) -> str:
    def cells(k: str, r: dict) -> list[str]:
        p = r["phases"]
        e2e = f"{r['steps_per_s']:,.0f}" if k not in PEERS else f"{r['steps_per_s']:,.0f} (no eval)"
        return [f"{r['steps']:,}", e2e, f"{r['steps_per_s_excl_eval']:,.0f}", f"{r['median_steps_per_s_excl_eval']:,.0f}",
                f"{r['best_steps_per_cpu_s_excl_eval']:,.0f}",
                *(f"{p[c]:.2f}" for c in ("env_step", "rollout_policy_etc", "update", "store_write", "eval", "other"))]

    lines = h.best_table(summary, CONFIGS, [
        "steps", "steps/s end-to-end", "steps/s excl. eval", "median excl. eval", "steps per CPU-s", "env step s",
        "rest of rollout s", "PPO update s", "store write s", "eval s", "other s"], cells)
    lines.append("")
    lines.append("Phase seconds are those of the best repeat. Ratios (excl. eval unless named):")
    for basis, rat in summary["ratios"].items():
        if not rat:
            continue
        parts = [f"{k} {v:+.1f}%" if k.endswith("_pct") else f"{k} {v:.2f}x" for k, v in rat.items()]
        lines.append(f"- {basis}: " + ", ".join(parts))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = h.training_parser(__doc__, CONFIGS, 20_000, "env steps per run (default 20000)",
                           repeats_help="repeats per config; the best is reported (default 2; 0 with --profile: "
                                        "profile only)",
                           markdown_help="write the result table as markdown")
    ap.add_argument("--with-sb3-nodnn", action="store_true",
                    help="add the opt-in sb3-nodnn config (SB3 with oneDNN off in its rollout) to the default ones")
    ap.add_argument("--profile", action="store_true", help="also profile one ebtl-record run with cProfile")
    ap.add_argument("--profile-top", type=int, default=25)
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    args.code_hashes = h.code_hashes(CODE_FILES)
    configs = args.only or list(DEFAULT_CONFIGS) + (["sb3-nodnn"] if args.with_sb3_nodnn else [])
    hp = recipe_hparams()
    print(h.start_line(args), flush=True)

    bound_recipe = h.load(RECIPE)

    def one(cfg: str, steps: int) -> dict:
        if cfg == "torch-bound":
            return h.bound_run(bound_recipe, steps, args.seed)
        if cfg.startswith("sb3"):
            return run_sb3(steps, args.seed, hp, rollout_onednn=(cfg == "sb3"))
        return run_ebtl(steps, record=(cfg == "ebtl-record"), seed=args.seed)

    if not args.no_warmup and args.repeats > 0:
        for cfg in configs:
            one(cfg, 2 * hp["batch_size"])
    results = h.interleave(configs, args.repeats, lambda cfg: one(cfg, args.steps), widths=(14, 7, 6))
    if args.repeats <= 0:
        if args.profile:
            print(profile_ebtl(args.steps, args.seed, args.profile_top))
        return 0
    summary = summarise(results, args, hp)
    c = summary["conditions"]
    h.report(args, summary, table(summary),
             head=f"CPU {c['cpu']} ({c['logical_cpus']} logical CPUs), 1 torch thread, {c['steps_requested']} steps "
                  f"requested, best of {c['repeats']} interleaved repeats.")
    if args.profile:
        print()
        print(profile_ebtl(args.steps, args.seed, args.profile_top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
