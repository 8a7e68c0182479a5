"""Teacher-training throughput on the MiniGrid Alternating Goal source task.

Measures, in ONE process and interleaved repeat by repeat (so a busy neighbour on a shared machine
hits all of them alike), env steps per second of

* ``ebtl-record``   -- ebtl's PPO teacher run (``recipes/minigrid/alt_goal/teacher.yaml``) with the
  per-step rows written to the store (``train.record_steps=true``, the default);
* ``ebtl-norecord`` -- the same with ``train.record_steps=false``;
* ``sb3``           -- Stable-Baselines3 PPO on the same env and hyperparameters (the peer);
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
but ClipPPOLoss still computes it); SB3 transposes the (9, 9, 3) observation to channels-first in a
VecTransposeImage wrapper, ebtl permutes inside the network; Monitor wraps each SB3 env (episode
statistics, as ebtl records them).
"""
from __future__ import annotations

import argparse
import cProfile
import contextlib
import json
import os
import platform
import pstats
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

RECIPE = ROOT / "recipes" / "minigrid" / "alt_goal" / "teacher.yaml"
CONFIGS = ("ebtl-record", "ebtl-norecord", "sb3", "sb3-nodnn")
DEFAULT_CONFIGS = CONFIGS[:3]


# --------------------------------------------------------------------------------------------------
# phase timers
# --------------------------------------------------------------------------------------------------


class Phases:
    """Accumulated seconds per named phase; ``wrap`` times a callable, skipping nested re-entry of
    the same phase and optionally not counting while another phase is active (``unless``)."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.active: set[str] = set()

    def wrap(self, name: str, fn, unless: tuple[str, ...] = (), profiler: cProfile.Profile | None = None):
        phases = self

        def timed(*args, **kwargs):
            if name in phases.active or phases.active.intersection(unless):
                return fn(*args, **kwargs)
            phases.active.add(name)
            t0, c0 = time.perf_counter(), time.process_time()
            if profiler is not None:
                profiler.enable()
            try:
                return fn(*args, **kwargs)
            finally:
                if profiler is not None:
                    profiler.disable()
                phases.seconds[name] += time.perf_counter() - t0
                phases.cpu[name] += time.process_time() - c0
                phases.calls[name] += 1
                phases.active.discard(name)

        return timed


@contextlib.contextmanager
def patched(obj, attr: str, value):
    old = getattr(obj, attr)
    setattr(obj, attr, value)
    try:
        yield
    finally:
        setattr(obj, attr, old)


def run_result(summary: dict, phases: "Phases", wall: float, cpu: float,
               required: tuple[str, ...] = ("rollout", "update", "env_step"), **extra) -> dict:
    """One timed ebtl run as the benchmarks report it: throughput end-to-end (the runner's own clock,
    from after the build to the end), excluding evaluation, per CPU-second, and the phase breakdown;
    ``extra`` adds the script's own fields. Warns when a phase timer in ``required`` saw no calls."""
    missing = [k for k in required if not phases.calls.get(k)]
    if missing:  # the runner no longer calls what the timers wrap: the breakdown would read 0
        print(f"warning: phase timers saw no {', '.join(missing)} calls; ebtl_core's structure changed and the "
              f"phase breakdown is incomplete (throughput figures are unaffected)", file=sys.stderr)
    done, seconds = int(summary["steps"]), float(summary["seconds"])
    ev = phases.seconds.get("eval", 0.0)
    return {
        "steps": done, "seconds": seconds, "wall_incl_build": wall, "cpu_seconds_incl_build": cpu,
        "steps_per_s": done / seconds, "steps_per_s_excl_eval": done / max(seconds - ev, 1e-9),
        "steps_per_cpu_s_excl_eval": done / max(cpu - phases.cpu.get("eval", 0.0), 1e-9),
        "phases": dict(phases.seconds), "phase_calls": dict(phases.calls),
        **extra, "threads": torch.get_num_threads(),
    }


# --------------------------------------------------------------------------------------------------
# ebtl
# --------------------------------------------------------------------------------------------------


def import_ebtl():
    """Import ebtl's pieces, with a clear message if the tree is mid-edit."""
    try:
        from ebtl_core import runner as runner_mod
        from ebtl_core.envs import fourrooms
        from ebtl_core.recipe import load_recipe
        from ebtl_core.store import Store
    except ImportError as exc:  # pragma: no cover - depends on the tree's state
        raise SystemExit(f"cannot import ebtl_core ({exc}); is the tree complete?") from None
    return runner_mod, fourrooms, load_recipe, Store


def run_ebtl(steps: int, record: bool, seed: int, profiles: dict[str, cProfile.Profile] | None = None) -> dict:
    runner_mod, fourrooms, load_recipe, Store = import_ebtl()
    overrides = [f"train.steps={steps}", f"train.record_steps={'true' if record else 'false'}",
                 "train.eval_every=1000000000", "train.threads=1", f"seed={seed}"]
    recipe = load_recipe(RECIPE, overrides)
    phases = Phases()
    prof = (profiles or {}).get
    with tempfile.TemporaryDirectory(prefix="ebtl-bench-") as tmp:
        tmp_path = Path(tmp)
        old_art = os.environ.get("EBTL_ARTIFACTS")
        os.environ["EBTL_ARTIFACTS"] = str(tmp_path / "artifacts")
        try:
            with Store.open(f"sqlite:///{tmp_path / 'bench.db'}") as store:
                # create_run records the git revision by running `git rev-parse`; the benchmark does not
                # need it (and runs no git): the code version is in conditions["code_sha256"].
                with patched(runner_mod, "git_revision", lambda: None):
                    run_id = runner_mod.create_run(store, recipe, name=f"bench-{'rec' if record else 'norec'}",
                                                   recipe_path=str(RECIPE), command=None)
                runner = runner_mod.Runner(recipe, store, run_id, tmp_path / "artifacts")
                R, B = runner_mod.Runner, fourrooms.FourRoomsBatched
                with contextlib.ExitStack() as stack:
                    stack.enter_context(patched(runner_mod, "collect", phases.wrap("rollout", runner_mod.collect, profiler=prof("rollout"))))
                    stack.enter_context(patched(runner_mod, "ppo_update", phases.wrap("update", runner_mod.ppo_update, profiler=prof("update"))))
                    stack.enter_context(patched(runner_mod, "gae", phases.wrap("gae", runner_mod.gae)))
                    # env stepping inside training rollouts only (evaluation steps its own env)
                    stack.enter_context(patched(B, "step", phases.wrap("env_step", B.step, unless=("eval",))))
                    stack.enter_context(patched(R, "_write", phases.wrap("store_write", R._write, profiler=prof("store_write"))))
                    stack.enter_context(patched(R, "_evaluate", phases.wrap("eval", R._evaluate)))
                    stack.enter_context(patched(R, "_checkpoint", phases.wrap("checkpoint", R._checkpoint)))
                    stack.enter_context(patched(R, "_finish_teacher", phases.wrap("finish_teacher", R._finish_teacher)))
                    t0, c0 = time.perf_counter(), time.process_time()
                    summary = runner.run()
                    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                rows = 0
                if record:
                    import sqlalchemy as sa
                    with store.engine.connect() as conn:
                        rows = conn.execute(sa.text("SELECT COUNT(*) FROM steps WHERE run_id = :r"), {"r": run_id}).scalar()
        finally:
            if old_art is None:
                os.environ.pop("EBTL_ARTIFACTS", None)
            else:
                os.environ["EBTL_ARTIFACTS"] = old_art
    last_eval = summary.get("last_eval") or {}
    return run_result(summary, phases, wall, cpu, step_rows=rows, final_success_rate=last_eval.get("success_rate"))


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
            c, h, w = (shape[2], shape[0], shape[1]) if self.channels_last else shape
            features = 64 * (((h - 1) // 2) - 2) * (((w - 1) // 2) - 2)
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
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ebtl_core.envs.fourrooms import FourRoomsEnv

    def make():
        return Monitor(FourRoomsEnv(task="alt_goal", variant="source"))

    venv = DummyVecEnv([make for _ in range(hp["num_envs"])])
    return PPO(
        "CnnPolicy", venv,
        n_steps=hp["batch_size"] // hp["num_envs"], batch_size=hp["minibatch_size"], n_epochs=hp["epochs"],
        learning_rate=hp["lr"], gamma=hp["gamma"], gae_lambda=hp["gae_lambda"], clip_range=hp["clip_epsilon"],
        clip_range_vf=None, ent_coef=hp["entropy_coef"], vf_coef=hp["vf_coef"],
        normalize_advantage=hp["normalize_advantage"], max_grad_norm=1e12,
        policy_kwargs=dict(
            features_extractor_class=sb3_extractor_class(), normalize_images=False,
            net_arch=dict(pi=[hp["hidden"]], vf=[hp["hidden"]]), activation_fn=nn.Tanh,
            ortho_init=False,  # ebtl uses PyTorch's default init
        ),
        seed=seed, device="cpu", verbose=0,
    )


def run_sb3(steps: int, seed: int, hp: dict, rollout_onednn: bool = True) -> dict:
    """SB3's ``learn``; ``rollout_onednn=False`` switches oneDNN convolutions off inside
    ``collect_rollouts`` only (as ebtl's rollout does below 16 env copies), the update keeps them."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ebtl_core.rollout import onednn

    torch.set_num_threads(1)
    model = sb3_model(seed, hp)
    phases = Phases()
    inner = model.collect_rollouts

    def collect_without_onednn(*args, **kwargs):
        with onednn(False):
            return inner(*args, **kwargs)

    collect = inner if rollout_onednn else collect_without_onednn
    with contextlib.ExitStack() as stack:
        stack.enter_context(patched(model, "collect_rollouts", phases.wrap("rollout", collect)))
        stack.enter_context(patched(model, "train", phases.wrap("update", model.train)))
        stack.enter_context(patched(DummyVecEnv, "step_wait", phases.wrap("env_step", DummyVecEnv.step_wait)))
        t0, c0 = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=steps)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    done = int(model.num_timesteps)
    model.get_env().close()
    return {"steps": done, "seconds": seconds, "steps_per_s": done / seconds, "steps_per_s_excl_eval": done / seconds,
            "cpu_seconds": cpu, "steps_per_cpu_s_excl_eval": done / cpu,
            "phases": dict(phases.seconds), "phase_calls": dict(phases.calls), "threads": torch.get_num_threads()}


def recipe_hparams() -> dict:
    _, _, load_recipe, _ = import_ebtl()
    r = load_recipe(RECIPE)
    p = r.ppo
    return {"num_envs": r.env.num_envs, "batch_size": p.batch_size, "minibatch_size": p.minibatch_size,
            "epochs": p.epochs, "lr": p.lr, "gamma": p.gamma, "gae_lambda": p.gae_lambda,
            "clip_epsilon": p.clip_epsilon, "vf_clip_ebtl": p.vf_clip, "vf_coef": p.vf_coef,
            "entropy_coef": p.entropy_coef, "normalize_advantage": p.normalize_advantage,
            "max_grad_norm_ebtl": p.max_grad_norm, "hidden": r.model.hidden,
            "eval_episodes": r.train.eval_episodes, "max_steps": r.env.max_steps, "room_size": r.env.room_size}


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


CODE_FILES = ("ebtl_core/ppo.py", "ebtl_core/rollout.py", "ebtl_core/runner.py", "ebtl_core/nets.py",
              "ebtl_core/energy.py", "ebtl_core/envs/fourrooms.py", "ebtl_core/store/store.py")


def code_hashes() -> dict[str, str]:
    """Short sha256 of the ebtl files on the measured path, read when the benchmark starts (the tree
    has no fixed revision while others edit it)."""
    import hashlib
    out = {}
    for rel in CODE_FILES:
        path = ROOT / rel
        out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path.is_file() else "missing"
    return out


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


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
        on, off = rate["ebtl-record"], rate["ebtl-norecord"]
        out["record_overhead_pct"] = 100.0 * (off / on - 1.0)  # extra time per step when recording
    for peer in ("sb3", "sb3-nodnn"):
        if peer in rate:
            for k in ("ebtl-record", "ebtl-norecord"):
                if k in rate:
                    out[f"{k}/{peer}"] = rate[k] / rate[peer]
    if "sb3" in rate and "sb3-nodnn" in rate:
        out["sb3-nodnn/sb3"] = rate["sb3-nodnn"] / rate["sb3"]
    return out


def summarise(results: dict[str, list[dict]], args, hp: dict) -> dict:
    best = {k: max(v, key=lambda r: r["steps_per_s_excl_eval"]) for k, v in results.items() if v}
    out = {
        "conditions": {
            "cpu": cpu_model(), "logical_cpus": os.cpu_count(), "torch_threads": 1,
            "python": platform.python_version(), "torch": torch.__version__,
            "steps_requested": args.steps, "repeats": args.repeats, "seed": args.seed,
            "best_of": "per config, the repeat with the highest steps/s excl. eval (wall clock)",
            "note": "interleaved repeats; the machine may be shared with other processes",
            "load_average_at_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "code_sha256": args.code_hashes,
        },
        "hyperparameters": hp,
        "runs": results,
        "best": {k: {"steps": r["steps"], "seconds": r["seconds"], "steps_per_s": r["steps_per_s"],
                     "steps_per_s_excl_eval": r["steps_per_s_excl_eval"],
                     "median_steps_per_s_excl_eval": float(np.median([x["steps_per_s_excl_eval"] for x in results[k]])),
                     "best_steps_per_cpu_s_excl_eval": max(x["steps_per_cpu_s_excl_eval"] for x in results[k]),
                     "phases": phase_row(r)} for k, r in best.items()},
    }
    try:
        import stable_baselines3
        import torchrl
        out["conditions"]["stable_baselines3"] = stable_baselines3.__version__
        out["conditions"]["torchrl"] = torchrl.__version__
    except ImportError:
        pass
    b = out["best"]
    out["ratios"] = {
        "best_wall": _ratios({k: v["steps_per_s_excl_eval"] for k, v in b.items()}),
        "median_wall": _ratios({k: v["median_steps_per_s_excl_eval"] for k, v in b.items()}),
        "best_cpu_time": _ratios({k: v["best_steps_per_cpu_s_excl_eval"] for k, v in b.items()}),
        "best_wall_end_to_end": _ratios({k: v["steps_per_s"] for k, v in b.items()}),
    }
    return out


def table(summary: dict) -> str:
    b = summary["best"]
    lines = ["| config | steps | steps/s end-to-end | steps/s excl. eval | median excl. eval | steps per CPU-s "
             "| env step s | rest of rollout s | PPO update s | store write s | eval s | other s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k in CONFIGS:
        if k not in b:
            continue
        r, p = b[k], b[k]["phases"]
        e2e = f"{r['steps_per_s']:,.0f}" if not k.startswith("sb3") else f"{r['steps_per_s']:,.0f} (no eval)"
        lines.append(f"| {k} | {r['steps']:,} | {e2e} | {r['steps_per_s_excl_eval']:,.0f} | "
                     f"{r['median_steps_per_s_excl_eval']:,.0f} | {r['best_steps_per_cpu_s_excl_eval']:,.0f} | "
                     f"{p['env_step']:.2f} | {p['rollout_policy_etc']:.2f} | {p['update']:.2f} | "
                     f"{p['store_write']:.2f} | {p['eval']:.2f} | {p['other']:.2f} |")
    lines.append("")
    lines.append("Phase seconds are those of the best repeat. Ratios (excl. eval unless named):")
    for basis, rat in summary["ratios"].items():
        if not rat:
            continue
        parts = [f"{k} {v:+.1f}%" if k.endswith("_pct") else f"{k} {v:.2f}x" for k, v in rat.items()]
        lines.append(f"- {basis}: " + ", ".join(parts))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per run (default 20000)")
    ap.add_argument("--repeats", type=int, default=2,
                    help="repeats per config; the best is reported (default 2; 0 with --profile: profile only)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=CONFIGS, action="append", help="run only these configs (repeatable)")
    ap.add_argument("--with-sb3-nodnn", action="store_true",
                    help="add the opt-in sb3-nodnn config (SB3 with oneDNN off in its rollout) to the default ones")
    ap.add_argument("--no-warmup", action="store_true", help="skip the short untimed warm-up run of each config")
    ap.add_argument("--json", type=Path, help="write all runs, best, ratios and conditions as JSON")
    ap.add_argument("--markdown", type=Path, help="write the result table as markdown")
    ap.add_argument("--profile", action="store_true", help="also profile one ebtl-record run with cProfile")
    ap.add_argument("--profile-top", type=int, default=25)
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    args.code_hashes = code_hashes()
    configs = args.only or list(DEFAULT_CONFIGS) + (["sb3-nodnn"] if args.with_sb3_nodnn else [])
    hp = recipe_hparams()
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical), torch {torch.__version__}, 1 thread; "
          f"{args.steps} steps x {args.repeats} repeats, interleaved", flush=True)

    def one(cfg: str, steps: int) -> dict:
        if cfg.startswith("sb3"):
            return run_sb3(steps, args.seed, hp, rollout_onednn=(cfg == "sb3"))
        return run_ebtl(steps, record=(cfg == "ebtl-record"), seed=args.seed)

    if not args.no_warmup and args.repeats > 0:
        for cfg in configs:
            one(cfg, 2 * hp["batch_size"])
    results: dict[str, list[dict]] = {k: [] for k in configs}
    for rep in range(args.repeats):
        for cfg in configs:
            res = one(cfg, args.steps)
            results[cfg].append(res)
            ev = res["phases"].get("eval", 0.0)
            print(f"  repeat {rep + 1} {cfg:14s} {res['steps']:>7,} steps {res['seconds']:6.2f} s  "
                  f"{res['steps_per_s']:7,.0f} steps/s end-to-end  {res['steps_per_s_excl_eval']:7,.0f} excl. eval "
                  f"(eval {ev:.2f} s)", flush=True)
    if args.repeats <= 0:
        if args.profile:
            print(profile_ebtl(args.steps, args.seed, args.profile_top))
        return 0
    summary = summarise(results, args, hp)
    text = table(summary)
    print()
    print(text)
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2, default=float))
    if args.markdown:
        c = summary["conditions"]
        head = (f"CPU {c['cpu']} ({c['logical_cpus']} logical CPUs), 1 torch thread, {c['steps_requested']} steps "
                f"requested, best of {c['repeats']} interleaved repeats.\n\n")
        args.markdown.write_text(head + text + "\n")
    if args.profile:
        print()
        print(profile_ebtl(args.steps, args.seed, args.profile_top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
