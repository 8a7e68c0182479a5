"""The shared harness of the scripts in ``benchmarks/``: timing, phase timers, ebtl runs in a scratch
store, the Stable-Baselines3 peer, command-line options and reports.

The scripts import it as ``import harness`` (``python benchmarks/<script>.py`` puts this folder on
``sys.path``); importing it puts the repository root first on ``sys.path``, so the ebtl of this
working tree is the one measured. No script imports another script.

torch, SQLAlchemy and Stable-Baselines3 are imported inside the functions that need them: the
env-only benchmarks (``overcooked_env.py``, ``fourrooms_env.py``) import numpy and ebtl's env alone.
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import hashlib
import os
import platform
import sqlite3
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: ebtl files on the measured path of a MiniGrid training run (``conditions.code_sha256``).
TRAINING_CODE_FILES = ("ebtl_core/ppo.py", "ebtl_core/rollout.py", "ebtl_core/runner.py", "ebtl_core/nets.py",
                       "ebtl_core/energy.py", "ebtl_core/envs/fourrooms/reference.py",
                       "ebtl_core/envs/fourrooms/native.py", "ebtl_core/envs/fourrooms/geometry.py",
                       "ebtl_core/envs/fourrooms/draws.py", "ebtl_core/store/store.py", "ebtl_core/store/records.py",
                       "ebtl_core/store/convert.py")
#: the Overcooked modules a training step runs through
OVERCOOKED_CODE_FILES = tuple(f"ebtl_core/envs/overcooked/{m}.py" for m in ("engine", "rules", "layouts", "config"))


# --------------------------------------------------------------------------------------------------
# timing and the machine
# --------------------------------------------------------------------------------------------------


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """Best wall-clock seconds of ``repeats`` calls of ``fn`` (on a shared machine the best is the least
    disturbed)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def loadavg() -> float | None:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def code_hashes(files: Iterable[str]) -> dict[str, str]:
    """Short sha256 of the ebtl files on the measured path, read when the benchmark starts (the tree
    has no fixed revision while others edit it)."""
    out = {}
    for rel in files:
        path = ROOT / rel
        out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path.is_file() else "missing"
    return out


def versions(*modules: str) -> dict[str, str]:
    """``__version__`` of each importable module among ``modules``."""
    out = {}
    for mod in modules:
        try:
            out[mod] = __import__(mod).__version__
        except ImportError:
            pass
    return out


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

    def time(self, stack: contextlib.ExitStack, obj, attr: str, name: str, **kw) -> None:
        """Replace ``obj.attr`` by its timed wrapper until ``stack`` closes."""
        stack.enter_context(patched(obj, attr, self.wrap(name, getattr(obj, attr), **kw)))


@contextlib.contextmanager
def patched(obj, attr: str, value):
    old = getattr(obj, attr)
    setattr(obj, attr, value)
    try:
        yield
    finally:
        setattr(obj, attr, old)


def timer_cost(n: int = 20_000) -> float:
    """Seconds one wrapped call costs over a bare call (best of 5), to size the per-step timers' overhead."""
    def f():
        return None
    g = Phases().wrap("x", f)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        bare = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(n):
            g()
        best = min(best, (time.perf_counter() - t0 - bare) / n)
    return max(best, 0.0)


def timed_call(fn: Callable[[], object]) -> tuple[object, float, float]:
    """``fn()``, its wall-clock and its CPU seconds."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


# --------------------------------------------------------------------------------------------------
# ebtl runs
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


def load(recipe_path: Path, overrides: list[str] | None = None):
    """The validated recipe at ``recipe_path`` with ``overrides``."""
    _, _, load_recipe, _ = import_ebtl()
    return load_recipe(recipe_path, overrides) if overrides is not None else load_recipe(recipe_path)


@contextlib.contextmanager
def artifacts_env(path: Path):
    old = os.environ.get("EBTL_ARTIFACTS")
    os.environ["EBTL_ARTIFACTS"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("EBTL_ARTIFACTS", None)
        else:
            os.environ["EBTL_ARTIFACTS"] = old


def count_rows(store, table: str, run_id: int) -> int:
    """Rows a run recorded in ``table`` ("steps": its step rows, counted from their blocks)."""
    if table == "steps":
        return store.guidance_counts(run_id)["steps"]
    import sqlalchemy as sa
    with store.engine.connect() as conn:
        return int(conn.execute(sa.text(f"SELECT COUNT(*) FROM {table} WHERE run_id = :r"), {"r": run_id}).scalar())


def copy_db(src: Path, dst: Path) -> None:
    """A consistent copy of a (WAL-mode) SQLite database, via SQLite's online backup."""
    with contextlib.closing(sqlite3.connect(src)) as a, contextlib.closing(sqlite3.connect(dst)) as b:
        a.backup(b)


def create_run(runner_mod, store, recipe, name: str, recipe_path: Path, **kw) -> int:
    """``ebtl_core.runs.create_run`` without its git-revision lookup (it runs `git rev-parse`; the
    benchmarks record the code version in ``conditions["code_sha256"]`` instead and run no git)."""
    from ebtl_core import runs
    with patched(runs, "git_revision", lambda: None), patched(runs, "git_dirty", lambda: None):
        return runs.create_run(store, recipe, name=name, recipe_path=str(recipe_path), command=None, **kw)


#: the runner's per-update phases, as (phase, where) with where "module" (ebtl_core.runner), "Runner",
#: "Collector" (the rollout, ``Collector.run`` since the runner drives a Collector),
#: "env" (the batched env class; training rollouts only, evaluation steps its own env) or "store"
RUNNER_PHASES = (("rollout", "Collector", "run"), ("update", "module", "ppo_update"), ("gae", "module", "gae"),
                 ("env_step", "env", "step"), ("store_write", "Runner", "_write"), ("step_rows", "store", "add_steps"),
                 ("eval", "Runner", "_evaluate"), ("checkpoint", "Runner", "_checkpoint"),
                 ("finish_teacher", "Runner", "_finish_teacher"))


def time_runner(stack: contextlib.ExitStack, phases: Phases, runner_mod, store, env_cls, names: Iterable[str],
                profiles: dict[str, cProfile.Profile] | None = None) -> None:
    """Wrap the named :data:`RUNNER_PHASES` in ``phases``' timers until ``stack`` closes; a phase in
    ``profiles`` also switches its profiler on while it runs."""
    owners = {"module": runner_mod, "Runner": runner_mod.Runner, "Collector": runner_mod.Collector, "env": env_cls,
              "store": store}
    names = set(names)
    for name, where, attr in RUNNER_PHASES:
        if name in names:
            kw = {"unless": ("eval",)} if where == "env" else {}
            phases.time(stack, owners[where], attr, name, profiler=(profiles or {}).get(name), **kw)


def run_ebtl(recipe, recipe_path: Path, name: str, *, env_cls: type, phase_names: Iterable[str],
             prefix: str = "ebtl-bench-", teacher=None, db_from: Path | None = None,
             profiles: dict[str, cProfile.Profile] | None = None,
             more_timers: Callable[[contextlib.ExitStack, Phases], None] | None = None,
             measure: Callable[[object, int, object], dict] | None = None):
    """One timed ``create_run`` + ``Runner.run`` in a fresh temporary SQLite store and artifacts
    directory (``db_from``: start from a copy of that database).

    ``phase_names`` picks the :data:`RUNNER_PHASES` to time (``env_cls``: the batched env class whose
    ``step`` is "env_step"); ``more_timers`` adds the script's own timers; ``measure(store, run_id,
    runner)`` reads what the script reports before the store closes. Returns ``(summary, phases,
    wall, cpu, measured)``; wall and CPU seconds are those of ``Runner.run`` (the runner is built
    before the clock starts).
    """
    runner_mod, _, _, Store = import_ebtl()
    phases = Phases()
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        tmp_path = Path(tmp)
        if db_from is not None:
            copy_db(db_from, tmp_path / "bench.db")
        art = tmp_path / "artifacts"
        with artifacts_env(art), Store.open(f"sqlite:///{tmp_path / 'bench.db'}") as store:
            extra = {"teacher": teacher} if teacher is not None else {}
            run_id = create_run(runner_mod, store, recipe, name, recipe_path, **extra)
            runner = runner_mod.Runner(recipe, store, run_id, art, **extra)
            with contextlib.ExitStack() as stack:
                time_runner(stack, phases, runner_mod, store, env_cls, phase_names, profiles)
                if more_timers is not None:
                    more_timers(stack, phases)
                summary, wall, cpu = timed_call(runner.run)
            measured = measure(store, run_id, runner) if measure is not None else {}
    return summary, phases, wall, cpu, measured


def run_result(summary: dict, phases: Phases, wall: float, cpu: float,
               required: tuple[str, ...] = ("rollout", "update", "env_step"), **extra) -> dict:
    """One timed ebtl run as the benchmarks report it: throughput end-to-end (the runner's own clock,
    from after the build to the end), excluding evaluation, per CPU-second, and the phase breakdown;
    ``extra`` adds the script's own fields. Warns when a phase timer in ``required`` saw no calls."""
    import torch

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


def ppo_hparams(recipe) -> dict:
    """A recipe's PPO hyperparameters as the reports list them (the script adds its env's own)."""
    p = recipe.ppo
    return {"num_envs": recipe.env.num_envs, "batch_size": p.batch_size, "minibatch_size": p.minibatch_size,
            "epochs": p.epochs, "lr": p.lr, "gamma": p.gamma, "gae_lambda": p.gae_lambda,
            "clip_epsilon": p.clip_epsilon, "vf_clip_ebtl": p.vf_clip, "vf_coef": p.vf_coef,
            "entropy_coef": p.entropy_coef, "normalize_advantage": p.normalize_advantage,
            "max_grad_norm_ebtl": p.max_grad_norm, "hidden": recipe.model.hidden}


# --------------------------------------------------------------------------------------------------
# Stable-Baselines3 peer
# --------------------------------------------------------------------------------------------------


def sb3_ppo(policy: str, venv, hp: dict, seed: int, **policy_kwargs):
    """SB3 ``PPO`` with ebtl's hyperparameters ``hp`` (:func:`ppo_hparams`): ``n_steps`` = batch / envs,
    ``clip_range_vf=None`` (ebtl's vf_clip never binds here), ``max_grad_norm=1e12`` (ebtl does not
    clip; SB3 always computes the norm), 64-wide Tanh heads ``hp["hidden"]``, ``ortho_init=False``
    (ebtl uses PyTorch's default init); ``policy_kwargs`` add the features extractor."""
    from stable_baselines3 import PPO
    from torch import nn

    return PPO(
        policy, venv,
        n_steps=hp["batch_size"] // hp["num_envs"], batch_size=hp["minibatch_size"], n_epochs=hp["epochs"],
        learning_rate=hp["lr"], gamma=hp["gamma"], gae_lambda=hp["gae_lambda"], clip_range=hp["clip_epsilon"],
        clip_range_vf=None, ent_coef=hp["entropy_coef"], vf_coef=hp["vf_coef"],
        normalize_advantage=hp["normalize_advantage"], max_grad_norm=1e12,
        policy_kwargs=dict(
            **policy_kwargs,
            net_arch=dict(pi=[hp["hidden"]], vf=[hp["hidden"]]), activation_fn=nn.Tanh,
            ortho_init=False,  # ebtl uses PyTorch's default init
        ),
        seed=seed, device="cpu", verbose=0,
    )


def run_sb3(model, steps: int, collect=None, **extra) -> dict:
    """Time SB3's ``learn`` for ``steps`` env steps with the phase timers (``collect`` replaces
    ``collect_rollouts``, e.g. to change a setting inside it); ``extra`` adds fields to the result."""
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    phases = Phases()
    with contextlib.ExitStack() as stack:
        stack.enter_context(patched(model, "collect_rollouts",
                                    phases.wrap("rollout", collect or model.collect_rollouts)))
        phases.time(stack, model, "train", "update")
        phases.time(stack, DummyVecEnv, "step_wait", "env_step")
        _, seconds, cpu = timed_call(lambda: model.learn(total_timesteps=steps))
    done = int(model.num_timesteps)
    model.get_env().close()
    return {"steps": done, "seconds": seconds, "steps_per_s": done / seconds, "steps_per_s_excl_eval": done / seconds,
            "cpu_seconds": cpu, "steps_per_cpu_s_excl_eval": done / cpu, **extra,
            "phases": dict(phases.seconds), "phase_calls": dict(phases.calls), "threads": torch.get_num_threads()}


# --------------------------------------------------------------------------------------------------
# the pure-PyTorch bound
# --------------------------------------------------------------------------------------------------


def env_class(recipe) -> type:
    """The batched env class a recipe's runs step (its ``step`` is the "env_step" phase; the class
    depends on the recipe, e.g. ``env.engine`` of the MiniGrid family)."""
    from ebtl_core.envs import make_env

    env = make_env(recipe.env, 0)
    try:
        return type(env)
    finally:
        env.close()


def recipe_network(recipe) -> tuple[tuple[int, ...], int, str]:
    """A recipe's observation shape, action count and ``model.arch`` (asked of its env, never stepped)."""
    from ebtl_core.envs import family, make_env

    env = make_env(recipe.env, 0)
    try:
        arch = family(recipe.env).default_arch if recipe.model.arch == "auto" else recipe.model.arch
        return tuple(env.obs_shape), int(env.num_actions), arch
    finally:
        env.close()


def bound_run(recipe, steps: int, seed: int = 0, adam: str = "foreach") -> dict:
    """:func:`torch_bound` with a recipe's network and PPO hyperparameters."""
    shape, actions, arch = recipe_network(recipe)
    return torch_bound(steps, ppo_hparams(recipe), shape, actions, seed, arch, adam)


def torch_bound(steps: int, hp: dict, obs_shape: tuple[int, ...], num_actions: int, seed: int = 0,
                arch: str = "grid_conv", adam: str = "foreach", obs_high: int = 11) -> dict:
    """The network's own work of a PPO run, in plain PyTorch: no env, no TorchRL, no store, no
    masking, one thread. Per batch of ``hp["batch_size"]`` env steps: ``batch / num_envs`` rollout
    forwards at ``num_envs`` copies (no grad, oneDNN off below 16 copies as ebtl's rollout) with
    log-softmax + multinomial sampling, one bootstrap forward, GAE as a backward loop over time, then
    ``epochs`` x shuffled minibatches of forward + clipped-PPO loss (ratio clip, value clip, entropy)
    + backward + Adam (``adam``: single, foreach or fused), and one ``.item()`` per update.
    Observations are random integer codes in [0, ``obs_high``) (the grid encoding's range), drawn
    up front; rewards and terminations are drawn too, so GAE does its usual work. Stops at the first
    whole batch past ``steps``, as ebtl and SB3 do. Returns the result fields of :func:`run_result`
    (phases: rollout, update)."""
    import torch

    from ebtl_core.nets import build_actor_critic
    from ebtl_core.rollout import ONEDNN_MIN_BATCH, onednn

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    n, batch, mbs, epochs = hp["num_envs"], hp["batch_size"], hp["minibatch_size"], hp["epochs"]
    horizon = batch // n
    updates = -(-steps // batch)
    net = build_actor_critic(arch, tuple(obs_shape), num_actions, hp["hidden"])
    params = [p for p in net.parameters() if p.requires_grad]
    adam_kw = {"single": {"foreach": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}[adam]
    opt = torch.optim.Adam(params, lr=hp["lr"], **adam_kw)
    pool = torch.randint(0, obs_high, (4 * horizon + 1, n, *obs_shape), dtype=torch.uint8, generator=gen)
    rewards = (torch.rand(4 * horizon, n, generator=gen) < 0.02).float()
    dones = torch.rand(4 * horizon, n, generator=gen) < 0.03
    gamma, lam, eps, vclip = hp["gamma"], hp["gae_lambda"], hp["clip_epsilon"], hp.get("vf_clip_ebtl") or 10.0
    phases = Phases()

    def rollout(u: int):
        off = (u % 4) * horizon
        obs_b = pool[off:off + horizon]
        act_b = torch.empty(horizon, n, dtype=torch.long)
        logp_b, val_b = torch.empty(horizon, n), torch.empty(horizon + 1, n)
        with torch.no_grad(), onednn(n >= ONEDNN_MIN_BATCH):
            for t in range(horizon):
                logits, value = net(obs_b[t])
                logp = torch.log_softmax(logits, -1)
                a = torch.multinomial(logp.exp(), 1, generator=gen).squeeze(-1)
                act_b[t], logp_b[t], val_b[t] = a, logp.gather(-1, a[:, None]).squeeze(-1), value
            val_b[horizon] = net(pool[off + horizon])[1]
            rew, done = rewards[off:off + horizon], dones[off:off + horizon]
            adv = torch.empty(horizon, n)
            last = torch.zeros(n)
            for t in range(horizon - 1, -1, -1):
                keep = (~done[t]).float()
                delta = rew[t] + gamma * val_b[t + 1] * keep - val_b[t]
                last = delta + gamma * lam * keep * last
                adv[t] = last
        return (obs_b.flatten(0, 1), act_b.flatten(), logp_b.flatten(), adv.flatten(),
                (adv + val_b[:horizon]).flatten(), val_b[:horizon].flatten())

    def update(data):
        obs, act, old_logp, adv, target, old_v = data
        stats = []
        for _ in range(epochs):
            perm = torch.randperm(batch, generator=gen)
            for start in range(0, batch, mbs):
                idx = perm[start:start + mbs]
                logits, value = net(obs[idx])
                logp_all = torch.log_softmax(logits, -1)
                logp = logp_all.gather(-1, act[idx, None]).squeeze(-1)
                ratio = (logp - old_logp[idx]).exp()
                a = adv[idx]
                pg = -torch.min(ratio * a, ratio.clamp(1 - eps, 1 + eps) * a).mean()
                v_clipped = old_v[idx] + (value - old_v[idx]).clamp(-vclip, vclip)
                vl = torch.max((value - target[idx]) ** 2, (v_clipped - target[idx]) ** 2).mean()
                ent = -(logp_all.exp() * logp_all).sum(-1).mean()
                loss = pg + hp["vf_coef"] * vl - hp["entropy_coef"] * ent
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                stats.append(loss.detach())
        return torch.stack(stats).mean().item()

    timed_rollout, timed_update = phases.wrap("rollout", rollout), phases.wrap("update", update)
    t0, c0 = time.perf_counter(), time.process_time()
    for u in range(updates):
        timed_update(timed_rollout(u))
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    done = updates * batch
    return {"steps": done, "seconds": seconds, "steps_per_s": done / seconds, "steps_per_s_excl_eval": done / seconds,
            "cpu_seconds": cpu, "steps_per_cpu_s_excl_eval": done / cpu, "adam": adam,
            "params": sum(p.numel() for p in params),
            "phases": dict(phases.seconds), "phase_calls": dict(phases.calls), "threads": torch.get_num_threads()}


# --------------------------------------------------------------------------------------------------
# command line and the interleaved loop
# --------------------------------------------------------------------------------------------------


def training_parser(doc: str, configs: Iterable[str], steps: int, steps_help: str,
                    repeats_help: str = "repeats per config; the best is reported (default 2)",
                    markdown_help: str = "write the result tables as markdown") -> argparse.ArgumentParser:
    """The options every training benchmark takes: --steps --repeats --seed --only --no-warmup --json
    --markdown (the script adds its own)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=steps, help=steps_help)
    ap.add_argument("--repeats", type=int, default=2, help=repeats_help)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=tuple(configs), action="append", help="run only these configs (repeatable)")
    ap.add_argument("--no-warmup", action="store_true", help="skip the short untimed warm-up run of each config")
    ap.add_argument("--json", type=Path, help="write all runs, best, ratios and conditions as JSON")
    ap.add_argument("--markdown", type=Path, help=markdown_help)
    return ap


def start_line(args, loads: list | None = None) -> str:
    import torch
    line = (f"CPU: {cpu_model()} ({os.cpu_count()} logical), torch {torch.__version__}, 1 thread; "
            f"{args.steps} steps x {args.repeats} repeats, interleaved")
    return line + (f"; load average {loads[0]}" if loads is not None else "")


def interleave(configs: list[str], repeats: int, one: Callable[[str], dict], widths: tuple[int, int, int],
               loads: list | None = None) -> dict[str, list[dict]]:
    """``repeats`` rounds of ``one(cfg)`` over ``configs``, printing a line per run (config, steps and
    seconds in ``widths``); with ``loads`` each run also records and prints the load average after it."""
    wc, ws, wt = widths
    results: dict[str, list[dict]] = {k: [] for k in configs}
    for rep in range(repeats):
        for cfg in configs:
            res = one(cfg)
            results[cfg].append(res)
            ev = res["phases"].get("eval", 0.0)
            line = (f"  repeat {rep + 1} {cfg:{wc}s} {res['steps']:>{ws},} steps {res['seconds']:{wt}.2f} s  "
                    f"{res['steps_per_s']:7,.0f} steps/s end-to-end  {res['steps_per_s_excl_eval']:7,.0f} excl. eval ")
            if loads is None:
                print(line + f"(eval {ev:.2f} s)", flush=True)
                continue
            res["load_average_after"] = loadavg()
            loads.append(res["load_average_after"])
            print(line + f"{res['steps_per_cpu_s_excl_eval']:7,.0f} per CPU-s (eval {ev:.2f} s, "
                  f"{res['step_rows']:,} step rows, load {res['load_average_after']})", flush=True)
    return results


# --------------------------------------------------------------------------------------------------
# reports
# --------------------------------------------------------------------------------------------------


def pct_extra(fast: float, slow: float) -> float:
    """Extra time per step of the slower configuration, in %."""
    return 100.0 * (fast / slow - 1.0)


def conditions(args, loads: list | None = None, **extra) -> dict:
    """What a report says about how it was measured; ``loads`` (1-minute load averages taken during
    the run) are summarised."""
    import torch

    out = {"cpu": cpu_model(), "logical_cpus": os.cpu_count(), "torch_threads": 1,
           "python": platform.python_version(), "torch": torch.__version__,
           "steps_requested": args.steps, "repeats": args.repeats, "seed": args.seed,
           "best_of": "per config, the repeat with the highest steps/s excl. eval (wall clock)",
           "note": "interleaved repeats; the machine may be shared with other processes", **extra}
    if loads is not None:
        loads = [x for x in loads if x is not None]
        out["load_average_1min"] = {"start": loads[0] if loads else None, "end": loads[-1] if loads else None,
                                    "min": min(loads) if loads else None, "max": max(loads) if loads else None,
                                    "mean": float(np.mean(loads)) if loads else None}
    out["code_sha256"] = args.code_hashes
    return out


def best_runs(results: dict[str, list[dict]], phase_row: Callable[[dict], dict], fields: tuple[str, ...] = (),
              more: Callable[[dict], dict] | None = None) -> dict[str, dict]:
    """Per config the repeat with the highest steps/s excl. eval, with the medians over repeats, the
    best steps per CPU-second, ``fields`` copied from the best repeat, ``more(best repeat)`` and its
    phase row."""
    out = {}
    for k, v in results.items():
        if not v:
            continue
        r = max(v, key=lambda x: x["steps_per_s_excl_eval"])
        out[k] = {"steps": r["steps"], "seconds": r["seconds"], "steps_per_s": r["steps_per_s"],
                  "steps_per_s_excl_eval": r["steps_per_s_excl_eval"],
                  "median_steps_per_s_excl_eval": float(np.median([x["steps_per_s_excl_eval"] for x in v])),
                  "best_steps_per_cpu_s_excl_eval": max(x["steps_per_cpu_s_excl_eval"] for x in v),
                  "median_steps_per_cpu_s_excl_eval": float(np.median([x["steps_per_cpu_s_excl_eval"] for x in v])),
                  **{f: r[f] for f in fields}, **(more(r) if more is not None else {}), "phases": phase_row(r)}
    return out


def paired(results: dict[str, list[dict]], key: str, ratios: Callable[[dict], dict]) -> dict[str, float]:
    """Median over repeats of the per-repeat ratios (each repeat's configs ran back to back)."""
    n = min(len(v) for v in results.values())
    per = [ratios({k: v[i][key] for k, v in results.items()}) for i in range(n)]
    return {k: float(np.median([p[k] for p in per])) for k in per[0]} if per else {}


def ratio_sets(best: dict[str, dict], ratios: Callable[[dict], dict],
               results: dict[str, list[dict]] | None = None) -> dict[str, dict]:
    """``ratios`` of the best and median throughputs (wall clock and CPU time, excl. eval, and wall
    clock end-to-end); with ``results`` also the paired medians."""
    def of(key):
        return ratios({k: v[key] for k, v in best.items()})

    out = {"best_wall": of("steps_per_s_excl_eval"), "median_wall": of("median_steps_per_s_excl_eval")}
    if results is not None:
        out["paired_median_wall"] = paired(results, "steps_per_s_excl_eval", ratios)
    out["best_cpu_time"] = of("best_steps_per_cpu_s_excl_eval")
    if results is not None:
        out["paired_median_cpu_time"] = paired(results, "steps_per_cpu_s_excl_eval", ratios)
    out["best_wall_end_to_end"] = of("steps_per_s")
    return out


def summary(results: dict[str, list[dict]], best: dict[str, dict], ratios: Callable[[dict], dict],
            conditions: dict, paired_ratios: bool = True, **sections) -> dict:
    """The report as JSON: conditions, the script's own ``sections``, every run, the best of each
    config and the ratios (:func:`ratio_sets`, with the paired medians unless ``paired_ratios`` is off)."""
    return {"conditions": conditions, **sections, "runs": results, "best": best,
            "ratios": ratio_sets(best, ratios, results if paired_ratios else None)}


#: headings of :func:`throughput_cells` (``{n}``: the number of repeats)
THROUGHPUT_HEADINGS = ["steps/s excl. eval (best of {n})", "median excl. eval", "steps per CPU-s (best)",
                       "median per CPU-s"]


def throughput_cells(r: dict) -> list[str]:
    """Markdown cells of a best run: steps/s excl. eval (bold), its median, best and median per CPU-s."""
    return [f"**{r['steps_per_s_excl_eval']:,.0f}**", f"{r['median_steps_per_s_excl_eval']:,.0f}",
            f"{r['best_steps_per_cpu_s_excl_eval']:,.0f}", f"{r['median_steps_per_cpu_s_excl_eval']:,.0f}"]


def best_table(summary: dict, configs: Iterable[str], headings: list[str],
               cells: Callable[[str, dict], list[str]]) -> list[str]:
    """Markdown: a row of ``cells(config, best run)`` per config that ran, under ``headings`` (``{n}``
    in a heading: the number of repeats)."""
    n = summary["conditions"]["repeats"]
    lines = ["| config | " + " | ".join(x.format(n=n) for x in headings) + " |", "|---|" + "---:|" * len(headings)]
    for k in configs:
        if k in summary["best"]:
            lines.append(f"| {k} | " + " | ".join(cells(k, summary["best"][k])) + " |")
    return lines


def ratio_table(summary: dict, title: str) -> list[str]:
    """Markdown: one row per ratio, one column per basis of :func:`ratio_sets`."""
    lines = ["", title, ""]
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
    return lines


def phase_table(summary: dict, configs: Iterable[str], columns: dict[str, str]) -> list[str]:
    """Markdown: the phase seconds of the best repeat of each config (``columns``: key -> heading)."""
    return ["", "Where the time goes (seconds, best repeat of each):", ""] + best_table(
        summary, configs, list(columns.values()), lambda k, r: [f"{r['phases'][c]:.2f}" for c in columns])


def load_note(c: dict) -> str:
    la = c["load_average_1min"]
    return (f"load average (1 min) {la['start']:.2f} at start, {la['min']:.2f}-{la['max']:.2f} during, "
            f"{la['end']:.2f} at end")


def report(args, summary: dict, text: str, head: str) -> None:
    """Print the tables; write the JSON (``--json``) and the markdown with its ``head`` (``--markdown``)."""
    import json

    print()
    print(text)
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2, default=float))
    if args.markdown:
        args.markdown.write_text(head + "\n\n" + text + "\n")
