"""Transfer-training throughput on the MiniGrid Alternating Goal target task.

First trains a small teacher (``recipes/minigrid/alt_goal/teacher.yaml``, 20k steps by default) into
a temporary SQLite database through the real ``create_run`` + ``Runner.run`` path, loads it with
``load_teacher`` once, and then measures, in ONE process and interleaved repeat by repeat (so a busy
neighbour on a shared machine hits all of them alike), env steps per second of transfer runs of
``recipes/minigrid/alt_goal/transfer.yaml`` for

* ``ebtl-record``   -- ``transfer.method=ebtl`` with the teacher, per-step rows written to the store
  (``train.record_steps=true``, the default);
* ``ebtl-norecord`` -- the same with ``train.record_steps=false`` (the issue's acceptance criterion:
  recording keeps the run within 10% of this throughput);
* ``aa-record``     -- ``transfer.method=aa`` (action advising: the teacher may act in every state);
* ``none-record``   -- ``transfer.method=none`` with NO teacher (plain PPO on the target task), the
  no-teacher reference: ebtl-record vs none-record is what the teacher costs.

All on CPU with one torch thread, the same seed for every run. Every transfer run gets a fresh copy of
the teacher's database (so it starts from the same store: the teacher's run row, FK target of the
student's ``teacher_run_id``) and a fresh artifacts directory. As in ``teacher_throughput.py``,
``train.eval_every`` lies past the budget but the runner still evaluates at step 0 and at the end;
that time is measured and throughput is reported both end-to-end and excluding evaluation.

Each run gets a phase breakdown from timers wrapped around the runner's own functions: per update
(rollout, PPO update, store writes, of which the per-step rows, evaluation, checkpoint) and per
rollout step (env stepping, the teacher's forward pass, the energy score, the method's guidance
decision, action sampling). The per-step timers are a few thousand calls per run; their own cost is
measured at start and reported (``timer_overhead_s``); ``--coarse`` leaves them out.

    .venv/bin/python benchmarks/transfer_throughput.py                      # 20k steps, best of 2
    .venv/bin/python benchmarks/transfer_throughput.py --repeats 3 --json out.json --markdown out.md

Shares ``Phases``, ``patched``, ``import_ebtl``, ``code_hashes`` and ``cpu_model`` with
``benchmarks/teacher_throughput.py``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sqlite3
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

import teacher_throughput as tt  # noqa: E402  (Phases, patched, import_ebtl, code_hashes, cpu_model)
from teacher_throughput import Phases, patched  # noqa: E402

TEACHER_RECIPE = ROOT / "recipes" / "minigrid" / "alt_goal" / "teacher.yaml"
TRANSFER_RECIPE = ROOT / "recipes" / "minigrid" / "alt_goal" / "transfer.yaml"
# config -> (transfer.method, record_steps, uses the teacher)
SPECS = {
    "ebtl-record": ("ebtl", True, True),
    "ebtl-norecord": ("ebtl", False, True),
    "aa-record": ("aa", True, True),
    "none-record": ("none", True, False),
}
CONFIGS = tuple(SPECS)
EXTRA_CODE_FILES = ("ebtl_core/methods/base.py", "ebtl_core/methods/ebtl.py", "ebtl_core/methods/aa.py",
                    "ebtl_core/recipe.py")
FINE = ("env_step", "teacher_net", "energy", "decide", "sample")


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


def loadavg() -> float | None:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def count_rows(store, table: str, run_id: int) -> int:
    import sqlalchemy as sa
    with store.engine.connect() as conn:
        return int(conn.execute(sa.text(f"SELECT COUNT(*) FROM {table} WHERE run_id = :r"), {"r": run_id}).scalar())


# --------------------------------------------------------------------------------------------------
# teacher
# --------------------------------------------------------------------------------------------------


def train_teacher(tmp: Path, steps: int, seed: int) -> dict:
    """Train the teacher into ``tmp/teacher.db`` (checkpoints under ``tmp/teacher-artifacts``) and load
    it back with ``load_teacher``, as ``ebtl transfer --teacher RUN`` would."""
    runner_mod, _, load_recipe, Store = tt.import_ebtl()
    recipe = load_recipe(TEACHER_RECIPE, [f"train.steps={steps}", "train.threads=1", f"seed={seed}"])
    db = tmp / "teacher.db"
    art = tmp / "teacher-artifacts"
    with artifacts_env(art), Store.open(f"sqlite:///{db}") as store:
        # create_run records the git revision by running `git rev-parse`; not needed here (no git run)
        with patched(runner_mod, "git_revision", lambda: None):
            run_id = runner_mod.create_run(store, recipe, name="bench-teacher", recipe_path=str(TEACHER_RECIPE),
                                           command=None)
        t0 = time.perf_counter()
        summary = runner_mod.Runner(recipe, store, run_id, art).run()
        seconds = time.perf_counter() - t0
    target = load_recipe(TRANSFER_RECIPE).env
    with Store.open(f"sqlite:///{db}") as store:
        teacher = runner_mod.load_teacher(store, run_id, None, target, torch.device("cpu"))
    return {"db": db, "run_id": run_id, "teacher": teacher, "steps": int(summary["steps"]), "seconds": seconds,
            "success_rate": (summary.get("last_eval") or {}).get("success_rate"),
            "scores": int(len(teacher.scores))}


def copy_db(src: Path, dst: Path) -> None:
    """A consistent copy of a (WAL-mode) SQLite database, via SQLite's online backup."""
    with contextlib.closing(sqlite3.connect(src)) as a, contextlib.closing(sqlite3.connect(dst)) as b:
        a.backup(b)


# --------------------------------------------------------------------------------------------------
# transfer runs
# --------------------------------------------------------------------------------------------------


def run_transfer(cfg: str, steps: int, seed: int, t: dict, fine: bool = True) -> dict:
    runner_mod, fourrooms, load_recipe, Store = tt.import_ebtl()
    from ebtl_core import rollout as rollout_mod
    from ebtl_core.methods.ebtl import EBTL

    method, record, uses_teacher = SPECS[cfg]
    teacher = t["teacher"] if uses_teacher else None
    overrides = [f"train.steps={steps}", "train.eval_every=1000000", f"transfer.method={method}",
                 f"train.record_steps={'true' if record else 'false'}", "train.threads=1", f"seed={seed}"]
    recipe = load_recipe(TRANSFER_RECIPE, overrides)
    phases = Phases()
    with tempfile.TemporaryDirectory(prefix="ebtl-tbench-") as tmp:
        tmp_path = Path(tmp)
        copy_db(t["db"], tmp_path / "bench.db")
        art = tmp_path / "artifacts"
        with artifacts_env(art), Store.open(f"sqlite:///{tmp_path / 'bench.db'}") as store:
            with patched(runner_mod, "git_revision", lambda: None):
                run_id = runner_mod.create_run(store, recipe, name=f"bench-{cfg}", recipe_path=str(TRANSFER_RECIPE),
                                               command=None, teacher=teacher)
            runner = runner_mod.Runner(recipe, store, run_id, art, teacher=teacher)
            R, B = runner_mod.Runner, fourrooms.FourRoomsBatched
            with contextlib.ExitStack() as stack:
                enter = stack.enter_context
                enter(patched(runner_mod, "collect", phases.wrap("rollout", runner_mod.collect)))
                enter(patched(runner_mod, "ppo_update", phases.wrap("update", runner_mod.ppo_update)))
                enter(patched(R, "_write", phases.wrap("store_write", R._write)))
                enter(patched(store, "add_steps", phases.wrap("step_rows", store.add_steps)))
                enter(patched(R, "_evaluate", phases.wrap("eval", R._evaluate)))
                enter(patched(R, "_checkpoint", phases.wrap("checkpoint", R._checkpoint)))
                if fine:
                    enter(patched(B, "step", phases.wrap("env_step", B.step, unless=("eval",))))
                    enter(patched(rollout_mod, "energy_score", phases.wrap("energy", rollout_mod.energy_score)))
                    enter(patched(rollout_mod, "sample", phases.wrap("sample", rollout_mod.sample)))
                    enter(patched(EBTL, "teacher_acts", phases.wrap("decide", EBTL.teacher_acts)))  # aa inherits it
                    if teacher is not None:  # an instance attribute shadows the bound method
                        teacher.net.logits = phases.wrap("teacher_net", type(teacher.net).logits.__get__(teacher.net))
                        stack.callback(lambda: teacher.net.__dict__.pop("logits", None))
                t0, c0 = time.perf_counter(), time.process_time()
                summary = runner.run()
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            rows = count_rows(store, "steps", run_id)
            episodes = count_rows(store, "episodes", run_id)
            gf = store.metrics(run_id, "guided_fraction")
            guided = float(gf["value"].mean()) if len(gf) else None
    last_eval = summary.get("last_eval") or {}
    return tt.run_result(summary, phases, wall, cpu, ("rollout", "update") + (("env_step",) if fine else ()),
                         step_rows=rows, episode_rows=episodes, guided_fraction=guided,
                         final_success_rate=last_eval.get("success_rate"),
                         final_mean_return=last_eval.get("mean_return"))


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


# --------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------


def phase_row(res: dict) -> dict[str, float]:
    ph, total = res["phases"], res["seconds"]
    fine = {k: ph.get(k, 0.0) for k in FINE}
    rollout = ph.get("rollout", 0.0)
    write = ph.get("store_write", 0.0)
    named = ("rollout", "update", "store_write", "eval")  # gae, checkpoint, metrics, heartbeats -> other
    return {**fine, "rollout_rest": rollout - sum(fine.values()), "rollout": rollout, "update": ph.get("update", 0.0),
            "step_rows": ph.get("step_rows", 0.0), "other_writes": write - ph.get("step_rows", 0.0),
            "eval": ph.get("eval", 0.0), "other": total - sum(ph.get(k, 0.0) for k in named), "total": total}


def _pct_extra(fast: float, slow: float) -> float:
    """Extra time per step of the slower configuration, in %."""
    return 100.0 * (fast / slow - 1.0)


def _ratios(rate: dict[str, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    if "ebtl-record" in rate and "ebtl-norecord" in rate:
        out["ebtl record/norecord"] = rate["ebtl-record"] / rate["ebtl-norecord"]
        out["record_overhead_pct"] = _pct_extra(rate["ebtl-norecord"], rate["ebtl-record"])
    for k in ("ebtl-record", "aa-record"):
        if k in rate and "none-record" in rate:
            out[f"{k}/none-record"] = rate[k] / rate["none-record"]
            out[f"{k.split('-')[0]}_teacher_cost_pct"] = _pct_extra(rate["none-record"], rate[k])
    if "aa-record" in rate and "ebtl-record" in rate:
        out["aa-record/ebtl-record"] = rate["aa-record"] / rate["ebtl-record"]
    return out


def _paired(results: dict[str, list[dict]], key: str) -> dict[str, float]:
    """Median over repeats of the per-repeat ratios (each repeat's configs ran back to back)."""
    n = min(len(v) for v in results.values())
    per = [_ratios({k: v[i][key] for k, v in results.items()}) for i in range(n)]
    return {k: float(np.median([p[k] for p in per])) for k in per[0]} if per else {}


def summarise(results: dict[str, list[dict]], args, teacher: dict, loads: list[float]) -> dict:
    best = {k: max(v, key=lambda r: r["steps_per_s_excl_eval"]) for k, v in results.items() if v}
    try:
        import torchrl
        torchrl_v = torchrl.__version__
    except ImportError:
        torchrl_v = None
    loads = [x for x in loads if x is not None]
    out = {
        "conditions": {
            "cpu": tt.cpu_model(), "logical_cpus": os.cpu_count(), "torch_threads": 1,
            "python": platform.python_version(), "torch": torch.__version__, "torchrl": torchrl_v,
            "steps_requested": args.steps, "teacher_steps": args.teacher_steps, "repeats": args.repeats,
            "seed": args.seed, "fine_timers": not args.coarse, "timer_cost_us_per_call": 1e6 * args.timer_cost,
            "best_of": "per config, the repeat with the highest steps/s excl. eval (wall clock)",
            "note": "interleaved repeats; the machine may be shared with other processes",
            "load_average_1min": {"start": loads[0] if loads else None, "end": loads[-1] if loads else None,
                                  "min": min(loads) if loads else None, "max": max(loads) if loads else None,
                                  "mean": float(np.mean(loads)) if loads else None},
            "code_sha256": args.code_hashes,
        },
        "teacher": {k: v for k, v in teacher.items() if k in ("run_id", "steps", "seconds", "success_rate", "scores")},
        "runs": results,
        "best": {k: {"steps": r["steps"], "seconds": r["seconds"], "steps_per_s": r["steps_per_s"],
                     "steps_per_s_excl_eval": r["steps_per_s_excl_eval"],
                     "median_steps_per_s_excl_eval": float(np.median([x["steps_per_s_excl_eval"] for x in results[k]])),
                     "best_steps_per_cpu_s_excl_eval": max(x["steps_per_cpu_s_excl_eval"] for x in results[k]),
                     "median_steps_per_cpu_s_excl_eval": float(np.median([x["steps_per_cpu_s_excl_eval"] for x in results[k]])),
                     "step_rows": r["step_rows"], "episode_rows": r["episode_rows"],
                     "guided_fraction": r["guided_fraction"], "final_success_rate": r["final_success_rate"],
                     "timer_overhead_s": args.timer_cost * sum(r["phase_calls"].get(p, 0) for p in FINE),
                     "phases": phase_row(r)} for k, r in best.items()},
    }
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
    lines = [f"| config | steps | step rows | steps/s end-to-end | steps/s excl. eval (best of {n}) | median excl. eval "
             "| steps per CPU-s (best) | median per CPU-s | guided fraction | final success |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k in CONFIGS:
        if k not in b:
            continue
        r = b[k]
        g = "-" if r["guided_fraction"] is None else f"{r['guided_fraction']:.3f}"
        s = "-" if r["final_success_rate"] is None else f"{100 * r['final_success_rate']:.1f}%"
        lines.append(f"| {k} | {r['steps']:,} | {r['step_rows']:,} | {r['steps_per_s']:,.0f} | "
                     f"**{r['steps_per_s_excl_eval']:,.0f}** | {r['median_steps_per_s_excl_eval']:,.0f} | "
                     f"{r['best_steps_per_cpu_s_excl_eval']:,.0f} | {r['median_steps_per_cpu_s_excl_eval']:,.0f} | {g} | {s} |")
    lines += ["", "Ratios (excl. eval unless named; overhead/cost = extra time per step of the slower config):", ""]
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
              "| config | env step | teacher forward | energy score | guidance decision | sampling | rest of rollout "
              "| PPO update | step rows | other writes | eval | other | total |",
              "|---|" + "---:|" * 12]
    for k in CONFIGS:
        if k not in b:
            continue
        p = b[k]["phases"]
        lines.append(f"| {k} | " + " | ".join(f"{p[c]:.2f}" for c in (
            "env_step", "teacher_net", "energy", "decide", "sample", "rollout_rest", "update", "step_rows",
            "other_writes", "eval", "other", "total")) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per transfer run (default 20000)")
    ap.add_argument("--teacher-steps", type=int, default=20_000, help="env steps of the teacher (default 20000)")
    ap.add_argument("--repeats", type=int, default=2, help="repeats per config; the best is reported (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=CONFIGS, action="append", help="run only these configs (repeatable)")
    ap.add_argument("--no-warmup", action="store_true", help="skip the short untimed warm-up run of each config")
    ap.add_argument("--coarse", action="store_true", help="no per-step phase timers (per-update timers only)")
    ap.add_argument("--json", type=Path, help="write all runs, best, ratios and conditions as JSON")
    ap.add_argument("--markdown", type=Path, help="write the result tables as markdown")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")

    torch.set_num_threads(1)
    with patched(tt, "CODE_FILES", tt.CODE_FILES + EXTRA_CODE_FILES):
        args.code_hashes = tt.code_hashes()
    args.timer_cost = 0.0 if args.coarse else timer_cost()
    configs = args.only or list(CONFIGS)
    loads = [loadavg()]
    print(f"CPU: {tt.cpu_model()} ({os.cpu_count()} logical), torch {torch.__version__}, 1 thread; "
          f"{args.steps} steps x {args.repeats} repeats, interleaved; load average {loads[0]}", flush=True)
    with tempfile.TemporaryDirectory(prefix="ebtl-tbench-teacher-") as tmp:
        t = train_teacher(Path(tmp), args.teacher_steps, args.seed)
        loads.append(loadavg())
        print(f"teacher: run {t['run_id']}, {t['steps']:,} steps in {t['seconds']:.1f} s, final success "
              f"{t['success_rate']}, {t['scores']:,} energy scores", flush=True)
        batch = 256
        if not args.no_warmup:
            for cfg in configs:
                run_transfer(cfg, 2 * batch, args.seed, t, fine=not args.coarse)
        results: dict[str, list[dict]] = {k: [] for k in configs}
        for rep in range(args.repeats):
            for cfg in configs:
                res = run_transfer(cfg, args.steps, args.seed, t, fine=not args.coarse)
                res["load_average_after"] = loadavg()
                loads.append(res["load_average_after"])
                results[cfg].append(res)
                ev = res["phases"].get("eval", 0.0)
                print(f"  repeat {rep + 1} {cfg:14s} {res['steps']:>7,} steps {res['seconds']:6.2f} s  "
                      f"{res['steps_per_s']:7,.0f} steps/s end-to-end  {res['steps_per_s_excl_eval']:7,.0f} excl. eval "
                      f"{res['steps_per_cpu_s_excl_eval']:7,.0f} per CPU-s (eval {ev:.2f} s, {res['step_rows']:,} step rows, "
                      f"load {res['load_average_after']})", flush=True)
    summary = summarise(results, args, t, loads)
    text = table(summary)
    print()
    print(text)
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2, default=float))
    if args.markdown:
        c = summary["conditions"]
        la = c["load_average_1min"]
        head = (f"CPU {c['cpu']} ({c['logical_cpus']} logical CPUs), 1 torch thread, {c['steps_requested']} steps "
                f"requested, teacher {c['teacher_steps']} steps, best of {c['repeats']} interleaved repeats, load "
                f"average (1 min) {la['start']:.2f} at start, {la['min']:.2f}-{la['max']:.2f} during, {la['end']:.2f} "
                f"at end.\n\n")
        args.markdown.write_text(head + text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
