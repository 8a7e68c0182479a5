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
  no-teacher reference: ebtl-record vs none-record is what the teacher costs;
* ``torch-bound``   -- the pure-PyTorch bound of the student's own network work (``harness.torch_bound``:
  rollout forwards with sampling and the update's minibatch steps, no env, no TorchRL, no store, no
  teacher).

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

The timing, the scratch stores, the options and the report tables are ``benchmarks/harness.py``'s.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

import harness as h

TEACHER_RECIPE = h.ROOT / "recipes" / "minigrid" / "alt_goal" / "teacher.yaml"
TRANSFER_RECIPE = h.ROOT / "recipes" / "minigrid" / "alt_goal" / "transfer.yaml"
# config -> (transfer.method, record_steps, uses the teacher)
SPECS = {
    "ebtl-record": ("ebtl", True, True),
    "ebtl-norecord": ("ebtl", False, True),
    "aa-record": ("aa", True, True),
    "none-record": ("none", True, False),
}
CONFIGS = (*SPECS, "torch-bound")
CODE_FILES = h.TRAINING_CODE_FILES + ("ebtl_core/methods/base.py", "ebtl_core/methods/ebtl.py",
                                      "ebtl_core/methods/aa.py", "ebtl_core/recipe.py")
FINE = ("env_step", "teacher_net", "energy", "decide", "sample")


# --------------------------------------------------------------------------------------------------
# teacher
# --------------------------------------------------------------------------------------------------


def train_teacher(tmp: Path, steps: int, seed: int) -> dict:
    """Train the teacher into ``tmp/teacher.db`` (checkpoints under ``tmp/teacher-artifacts``) and load
    it back with ``load_teacher``, as ``ebtl transfer --teacher RUN`` would."""
    runner_mod, _, load_recipe, Store = h.import_ebtl()
    recipe = load_recipe(TEACHER_RECIPE, [f"train.steps={steps}", "train.threads=1", f"seed={seed}"])
    db = tmp / "teacher.db"
    art = tmp / "teacher-artifacts"
    with h.artifacts_env(art), Store.open(f"sqlite:///{db}") as store:
        run_id = h.create_run(runner_mod, store, recipe, "bench-teacher", TEACHER_RECIPE)
        t0 = time.perf_counter()
        summary = runner_mod.Runner(recipe, store, run_id, art).run()
        seconds = time.perf_counter() - t0
    from ebtl_core.runs import load_teacher
    with Store.open(f"sqlite:///{db}") as store:
        teacher = load_teacher(store, run_id, None, torch.device("cpu"))
    return {"db": db, "run_id": run_id, "teacher": teacher, "steps": int(summary["steps"]), "seconds": seconds,
            "success_rate": (summary.get("last_eval") or {}).get("success_rate"),
            "scores": int(len(teacher.scores))}


# --------------------------------------------------------------------------------------------------
# transfer runs
# --------------------------------------------------------------------------------------------------


def run_transfer(cfg: str, steps: int, seed: int, t: dict, fine: bool = True) -> dict:
    from ebtl_core import rollout as rollout_mod
    from ebtl_core.methods.ebtl import EBTL

    method, record, uses_teacher = SPECS[cfg]
    teacher = t["teacher"] if uses_teacher else None
    overrides = [f"train.steps={steps}", "train.eval_every=1000000", f"transfer.method={method}",
                 f"train.record_steps={'true' if record else 'false'}", "train.threads=1", f"seed={seed}"]
    recipe = h.load(TRANSFER_RECIPE, overrides)
    env_cls = h.env_class(recipe)

    def per_step_timers(stack, phases: h.Phases) -> None:
        if not fine:
            return
        phases.time(stack, env_cls, "step", "env_step", unless=("eval",))
        phases.time(stack, rollout_mod, "energy_score", "energy")
        phases.time(stack, rollout_mod, "sample", "sample")
        phases.time(stack, EBTL, "teacher_acts", "decide")  # aa inherits it
        if teacher is not None:  # an instance attribute shadows the bound method
            teacher.net.logits = phases.wrap("teacher_net", type(teacher.net).logits.__get__(teacher.net))
            stack.callback(lambda: teacher.net.__dict__.pop("logits", None))

    def measure(store, run_id, runner) -> dict:
        gf = store.metrics(run_id, "guided_fraction")
        return {"step_rows": h.count_rows(store, "steps", run_id), "episode_rows": h.count_rows(store, "episodes", run_id),
                "guided_fraction": float(gf["value"].mean()) if len(gf) else None}

    summary, phases, wall, cpu, measured = h.run_ebtl(
        recipe, TRANSFER_RECIPE, f"bench-{cfg}", env_cls=env_cls, prefix="ebtl-tbench-", teacher=teacher,
        db_from=t["db"], phase_names=("rollout", "update", "store_write", "step_rows", "eval", "checkpoint"),
        more_timers=per_step_timers, measure=measure)
    last_eval = summary.get("last_eval") or {}
    return h.run_result(summary, phases, wall, cpu, ("rollout", "update") + (("env_step",) if fine else ()),
                        **measured, final_success_rate=last_eval.get("success_rate"),
                        final_mean_return=last_eval.get("mean_return"))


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


def _ratios(rate: dict[str, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    if "ebtl-record" in rate and "ebtl-norecord" in rate:
        out["ebtl record/norecord"] = rate["ebtl-record"] / rate["ebtl-norecord"]
        out["record_overhead_pct"] = h.pct_extra(rate["ebtl-norecord"], rate["ebtl-record"])
    for k in ("ebtl-record", "ebtl-norecord", "none-record"):
        if k in rate and "torch-bound" in rate:
            out[f"{k}/torch-bound"] = rate[k] / rate["torch-bound"]
    if "ebtl-norecord" in rate and "none-record" in rate:
        out["ebtl-norecord/none-record"] = rate["ebtl-norecord"] / rate["none-record"]
    for k in ("ebtl-record", "aa-record"):
        if k in rate and "none-record" in rate:
            out[f"{k}/none-record"] = rate[k] / rate["none-record"]
            out[f"{k.split('-')[0]}_teacher_cost_pct"] = h.pct_extra(rate["none-record"], rate[k])
    if "aa-record" in rate and "ebtl-record" in rate:
        out["aa-record/ebtl-record"] = rate["aa-record"] / rate["ebtl-record"]
    return out


def summarise(results: dict[str, list[dict]], args, teacher: dict, loads: list[float]) -> dict:
    best = h.best_runs(results, phase_row, ("step_rows", "episode_rows", "guided_fraction", "final_success_rate"),
                       lambda r: {"timer_overhead_s": args.timer_cost * sum(r["phase_calls"].get(p, 0) for p in FINE)})
    conditions = h.conditions(args, loads, torchrl=h.versions("torchrl").get("torchrl"),
                              teacher_steps=args.teacher_steps, fine_timers=not args.coarse,
                              timer_cost_us_per_call=1e6 * args.timer_cost)
    return h.summary(results, best, _ratios, conditions,
                     teacher={k: v for k, v in teacher.items() if k in ("run_id", "steps", "seconds", "success_rate",
                                                                        "scores")})


def table(summary: dict) -> str:
    def cells(k: str, r: dict) -> list[str]:
        g = "-" if r["guided_fraction"] is None else f"{r['guided_fraction']:.3f}"
        s = "-" if r["final_success_rate"] is None else f"{100 * r['final_success_rate']:.1f}%"
        return [f"{r['steps']:,}", f"{r['step_rows']:,}", f"{r['steps_per_s']:,.0f}", *h.throughput_cells(r), g, s]

    lines = h.best_table(summary, CONFIGS, ["steps", "step rows", "steps/s end-to-end", *h.THROUGHPUT_HEADINGS,
                                            "guided fraction", "final success"], cells)
    lines += h.ratio_table(summary, "Ratios (excl. eval unless named; overhead/cost = extra time per step of the "
                                    "slower config):")
    lines += h.phase_table(summary, CONFIGS, {
        "env_step": "env step", "teacher_net": "teacher forward", "energy": "energy score",
        "decide": "guidance decision", "sample": "sampling", "rollout_rest": "rest of rollout",
        "update": "PPO update", "step_rows": "step rows", "other_writes": "other writes", "eval": "eval",
        "other": "other", "total": "total"})
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = h.training_parser(__doc__, CONFIGS, 20_000, "env steps per transfer run (default 20000)")
    ap.add_argument("--teacher-steps", type=int, default=20_000, help="env steps of the teacher (default 20000)")
    ap.add_argument("--coarse", action="store_true", help="no per-step phase timers (per-update timers only)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")

    torch.set_num_threads(1)
    args.code_hashes = h.code_hashes(CODE_FILES)
    args.timer_cost = 0.0 if args.coarse else h.timer_cost()
    configs = args.only or list(CONFIGS)
    loads = [h.loadavg()]
    print(h.start_line(args, loads), flush=True)
    with tempfile.TemporaryDirectory(prefix="ebtl-tbench-teacher-") as tmp:
        t = train_teacher(Path(tmp), args.teacher_steps, args.seed)
        loads.append(h.loadavg())
        print(f"teacher: run {t['run_id']}, {t['steps']:,} steps in {t['seconds']:.1f} s, final success "
              f"{t['success_rate']}, {t['scores']:,} energy scores", flush=True)
        batch = 256
        student = h.load(TRANSFER_RECIPE)

        def one(cfg: str, steps: int) -> dict:
            if cfg == "torch-bound":
                return {**h.bound_run(student, steps, args.seed), "step_rows": 0, "episode_rows": 0,
                        "guided_fraction": None, "final_success_rate": None}
            return run_transfer(cfg, steps, args.seed, t, fine=not args.coarse)

        if not args.no_warmup:
            for cfg in configs:
                one(cfg, 2 * batch)
        results = h.interleave(configs, args.repeats, lambda cfg: one(cfg, args.steps), widths=(14, 7, 6), loads=loads)
    summary = summarise(results, args, t, loads)
    c = summary["conditions"]
    h.report(args, summary, table(summary),
             head=f"CPU {c['cpu']} ({c['logical_cpus']} logical CPUs), 1 torch thread, {c['steps_requested']} steps "
                  f"requested, teacher {c['teacher_steps']} steps, best of {c['repeats']} interleaved repeats, "
                  f"{h.load_note(c)}.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
