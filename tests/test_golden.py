"""Golden values: short runs of every kind must record the rows they recorded when the values were made
(tests/golden/values.npz, every recorded value, not a hash of them).

What it guarantees, on any x86-64 Linux machine (AVX2 or AVX-512, Intel or AMD, 1 or 2 torch threads):

- every discrete column is equal exactly: steps, env copies, episode steps, actions, guidance decisions
  (in_distribution, guided, correct), familiar, done, agent cells, episode lengths and successes,
  evaluation episode counts, metric names, checkpoint steps, run status;
- every float (phi, tau, delta, reward, returns, metrics, energy scores) agrees within
  ``|a - b| <= ATOL + RTOL * |b|``. Another CPU's kernels move them in the last float32 bits only:
  measured on an Intel Xeon (AVX-512) against its own AVX2 and default kernel paths, at most 1.2e-7
  relative on phi and 4e-6 relative on metrics above 1e-3 (below: 1e-7 absolute), 25x inside the tolerance;
- what it catches (each a test below): one reward of one step moved by 1e-3, one action changed, one
  PPO hyperparameter changed, a method's rule changed (EBTL's guidance decay, its energy quantile).

What it cannot rule out: kernel noise flipping a sampled action whose uniform draw lands within ~1e-7
of a boundary of the policy's CDF (about 1e-3 of a chance over the whole set's ~10k draws). That would
fail here as one discrete difference with every earlier row matching; the message names the first
differing global step so it can be told from a real change, which moves many columns at once.

A refactor that changes no maths passes untouched; a change meant to move numbers (a new RNG draw,
another optimiser) regenerates the file on purpose and says why in its commit:

    EBTL_WRITE_GOLDEN=1 .venv/bin/pytest tests/test_golden.py

The other kernel paths and thread counts, checked by hand or with ``-m slow``
(``test_golden_on_other_kernels``):

    ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 .venv/bin/pytest tests/test_golden.py
    ATEN_CPU_CAPABILITY=default EBTL_GOLDEN_THREADS=2 .venv/bin/pytest tests/test_golden.py
"""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).with_name("golden") / "values.npz"
MG = ROOT / "recipes/minigrid"
OC = ROOT / "recipes/overcooked/simple"
TINY_MG = ["--steps", "768", "--set", "train.eval_episodes=4", "--set", "train.eval_every=256",
           "--set", "train.checkpoint_every=512"]
TINY_OC = ["--steps", "800", "--set", "env.num_envs=4", "--set", "ppo.batch_size=400", "--set", "ppo.minibatch_size=200",
           "--set", "ppo.epochs=1", "--set", "train.eval_episodes=2", "--set", "train.eval_every=400",
           "--set", "train.record_steps=true"]
METHODS = ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl"]
THREADS = os.environ.get("EBTL_GOLDEN_THREADS")  # another torch thread count for every run (numbers must hold)

# (run name, CLI arguments after the subcommand); teachers first, students name their teacher
RUNS = [
    ("mg-teacher", ["teacher", "train", MG / "alt_goal/teacher.yaml", *TINY_MG]),
    ("mg-teacher-energy", ["teacher", "train", MG / "alt_goal/teacher_energy.yaml", *TINY_MG,
                           "--set", "energy.ood_episodes=4", "--set", "energy.in_frames=300"]),
    *[(f"mg-{m}", ["transfer", MG / "alt_goal/transfer.yaml", "--method", m, "--teacher", "mg-teacher-energy", *TINY_MG,
                   "--set", "train.eval_every=128"])
      for m in METHODS],
    ("lr-teacher", ["teacher", "train", MG / "locked_room/teacher.yaml", "--seed", "3", *TINY_MG]),
    ("lr-ebtl", ["transfer", MG / "locked_room/transfer.yaml", "--method", "ebtl", "--teacher", "lr-teacher",
                 "--seed", "1", *TINY_MG]),
    ("oc-teacher", ["teacher", "train", OC / "teacher_o_energy.yaml", *TINY_OC, "--set", "energy.ood_episodes=2"]),
    ("oc-ebtl", ["transfer", OC / "recipe_1to3.yaml", "--method", "ebtl", "--teacher", "oc-teacher", *TINY_OC]),
    ("oc-ksrl", ["transfer", OC / "recipe_1to3.yaml", "--method", "ksrl", "--teacher", "oc-teacher", *TINY_OC]),
]
ARGS = dict(RUNS)

RTOL, ATOL = 1e-4, 1e-6
TABLES = {  # table -> (sort keys, columns); extras (dicts) become one column per key, "extra.KEY"
    "steps": (["global_step", "env_index"],
              ["global_step", "env_index", "episode_step", "phi", "tau", "delta", "in_distribution", "guided",
               "familiar", "correct", "action", "reward", "done", "cell_x", "cell_y", "facing"]),
    "episodes": (["global_step", "env_index"], ["global_step", "env_index", "ret", "length", "success", "extra"]),
    "evaluations": (["step"], ["step", "episodes", "mean_return", "std_return", "success_rate", "extra"]),
    "metrics": (["step", "name"], ["step", "name", "value"]),
}
FLOATS = {"phi", "tau", "delta", "reward", "ret", "mean_return", "std_return", "success_rate", "value", "energy"}


def _float_array(values) -> np.ndarray:
    return np.array([np.nan if v is None or v is pd.NA else float(v) for v in values], dtype=np.float64)


def _column(values: list) -> np.ndarray:
    """One column as a plain array (no pickling needed to store it): strings as text, everything else
    as float64 with NULL as NaN (integers, flags and counts are exact in float64)."""
    present = [v for v in values if v is not None and v is not pd.NA and not (isinstance(v, float) and v != v)]
    if present and all(isinstance(v, str) for v in present):
        return np.array(["" if v is None else v for v in values], dtype=str)
    return _float_array(values)


def snapshot(store, ref) -> dict[str, np.ndarray]:
    """Every value one run recorded, as {"table.column": array}, rows in a fixed order."""
    run = store.get_run(ref)
    rid = run["id"]
    frames = {"steps": store.steps(rid), "episodes": store.episodes(rid), "evaluations": store.evaluations(rid),
              "metrics": store.metrics(rid)}
    out = {"run.status": np.array([run["status"]]),
           "energy.phi": _float_array(store.energy_scores(rid)),
           "checkpoints.step": _float_array(store.checkpoints(rid)["step"])}
    for table, (keys, columns) in TABLES.items():
        df = frames[table].sort_values(keys).reset_index(drop=True)
        for c in columns:
            if c != "extra":
                out[f"{table}.{c}"] = _column(df[c].tolist()) if c in df.columns else np.array([], dtype=str)
                continue
            extras = [v if isinstance(v, dict) else {} for v in df[c].tolist()]
            for key in sorted({k for e in extras for k in e}):
                out[f"{table}.extra.{key}"] = _column([e.get(key) for e in extras])
    return out


def _is_float(key: str) -> bool:
    table, column = key.split(".", 1)
    return column in FLOATS or table == "energy" or column.startswith("extra.")


def compare(expected: dict[str, np.ndarray], actual: dict[str, np.ndarray]) -> list[str]:
    """What differs between two snapshots of one run (empty when they agree): floats within the
    tolerance, everything else exactly. Each line names the column, how many rows differ, and the first."""
    problems = []
    for key in sorted(set(expected) | set(actual)):
        if key not in actual or key not in expected:
            problems.append(f"{key}: {'missing here' if key not in actual else 'not in the golden values'}")
            continue
        a, b = actual[key], expected[key]
        if a.shape != b.shape:
            problems.append(f"{key}: {len(a)} rows here, {len(b)} golden")
            continue
        if a.dtype.kind == "U" or b.dtype.kind == "U":
            same = a.astype(str) == b.astype(str)
        elif _is_float(key):
            same = np.isclose(a, b, rtol=RTOL, atol=ATOL, equal_nan=True)
        else:
            same = (a == b) | (np.isnan(a) & np.isnan(b))
        if not same.all():
            i = int(np.flatnonzero(~same)[0])
            where = ""
            table = key.split(".", 1)[0]
            step_key = f"{table}.global_step" if f"{table}.global_step" in expected else f"{table}.step"
            if step_key in expected and i < len(expected[step_key]):
                where = f" (step {int(expected[step_key][i])})"
            problems.append(f"{key}: {int((~same).sum())} of {len(a)} differ, first at row {i}{where}: "
                            f"{b[i]!r} golden, {a[i]!r} here")
    return problems


def _train(url: str, name: str, extra=(), base: str | None = None):
    args = [str(a) for a in ARGS[base or name]] + list(extra) + ["--name", name, "--db", url]
    if THREADS:
        args += ["--set", f"train.threads={int(THREADS)}"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, f"{name}: {res.output}"


def _load_golden() -> dict[str, dict[str, np.ndarray]]:
    out: dict[str, dict[str, np.ndarray]] = {}
    with np.load(GOLDEN, allow_pickle=False) as z:
        for k in z.files:
            run, key = k.split("|", 1)
            out.setdefault(run, {})[key] = z[k]
    return out


@pytest.fixture(scope="module")
def golden_db(tmp_path_factory):
    """Every golden run trained once into one database: (url, {run: snapshot})."""
    d = tmp_path_factory.mktemp("golden")
    url = f"sqlite:///{d / 'golden.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "art"))
        for name, _ in RUNS:
            _train(url, name)
        from ebtl_core.store import Store
        with Store.open(url) as store:
            snaps = {name: snapshot(store, name) for name, _ in RUNS}
    return url, d, snaps


@pytest.fixture(scope="module")
def golden():
    if not GOLDEN.exists():
        pytest.fail(f"{GOLDEN} is missing: make it with EBTL_WRITE_GOLDEN=1 pytest tests/test_golden.py")
    return _load_golden()


def test_golden_values(golden_db):
    _, _, snaps = golden_db
    if os.environ.get("EBTL_WRITE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        np.savez_compressed(GOLDEN, **{f"{run}|{key}": arr for run, snap in snaps.items() for key, arr in snap.items()})
        pytest.skip(f"wrote {GOLDEN}")
    expected = _load_golden()
    assert sorted(snaps) == sorted(expected)
    changed = {name: compare(expected[name], snaps[name]) for name in expected}
    changed = {n: p for n, p in changed.items() if p}
    assert not changed, "recorded rows changed:\n" + "\n".join(f"{n}: {line}" for n, ps in changed.items() for line in ps)


def _perturbed(snap: dict, key: str, change) -> dict:
    out = {k: v.copy() for k, v in snap.items()}
    change(out[key])
    return out


@pytest.mark.parametrize("run", ["mg-ebtl", "oc-ebtl"])
def test_golden_catches_one_reward_moved_by_1e_3(golden, run):
    rewards = golden[run]["steps.reward"]
    for i in {0, int(np.argmax(np.abs(rewards)))}:  # a zero reward and the largest one
        def bump(a, i=i):
            a[i] += 1e-3
        problems = compare(golden[run], _perturbed(golden[run], "steps.reward", bump))
        assert len(problems) == 1 and problems[0].startswith("steps.reward: 1 of"), problems


def test_golden_catches_one_action_changed(golden):
    def flip(a):
        a[100] = (a[100] + 1) % 3
    problems = compare(golden["mg-ebtl"], _perturbed(golden["mg-ebtl"], "steps.action", flip))
    assert problems == [f"steps.action: 1 of {len(golden['mg-ebtl']['steps.action'])} differ, first at row 100 (step "
                        f"{int(golden['mg-ebtl']['steps.global_step'][100])}): "
                        f"{golden['mg-ebtl']['steps.action'][100]!r} golden, "
                        f"{(golden['mg-ebtl']['steps.action'][100] + 1) % 3!r} here"]


def _retrained(golden_db, name: str, base: str, extra=()) -> dict:
    url, d, _ = golden_db
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "art"))
        _train(url, name, extra, base=base)
    from ebtl_core.store import Store
    with Store.open(url) as store:
        return snapshot(store, name)


@pytest.mark.parametrize("setting", ["ppo.clip_epsilon=0.21", "ppo.gae_lambda=0.81", "ppo.entropy_coef=0.011"])
def test_golden_catches_a_ppo_hyperparameter_change(golden_db, golden, setting):
    snap = _retrained(golden_db, f"mg-teacher-{setting}", "mg-teacher", ["--set", setting])
    problems = compare(golden["mg-teacher"], snap)
    assert any(p.startswith("metrics.value") for p in problems), problems


def test_golden_catches_a_change_of_ebtls_decay(golden_db, golden, monkeypatch):
    import ebtl_core.methods.ebtl as ebtl_method
    real = ebtl_method.linear_decay
    monkeypatch.setattr(ebtl_method, "linear_decay", lambda start, step, zero_at: real(start, step, 0.9 * zero_at))
    problems = compare(golden["mg-ebtl"], _retrained(golden_db, "mg-ebtl-decay", "mg-ebtl"))
    assert any(p.startswith("steps.delta") for p in problems), problems


def test_golden_catches_a_change_of_ebtls_quantile(golden_db, golden, monkeypatch):
    import ebtl_core.methods.ebtl as ebtl_method
    real = ebtl_method.threshold
    monkeypatch.setattr(ebtl_method, "threshold", lambda scores, q: real(scores, min(1.0, q + 0.05)))
    problems = compare(golden["mg-ebtl"], _retrained(golden_db, "mg-ebtl-quantile", "mg-ebtl"))
    assert any(p.startswith("steps.tau") for p in problems), problems


@pytest.mark.slow
@pytest.mark.parametrize("env", [
    {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"},
    {"ATEN_CPU_CAPABILITY": "default"},
    {"EBTL_GOLDEN_THREADS": "2"},
    {"ATEN_CPU_CAPABILITY": "avx2", "EBTL_GOLDEN_THREADS": "2"},
], ids=lambda e: ",".join(f"{k}={v}" for k, v in e.items()))
def test_golden_on_other_kernels(env):
    """The values hold with the other kernel paths this CPU can be forced onto, and with 2 threads."""
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          f"{Path(__file__)}::test_golden_values"], env={**os.environ, **env},
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
