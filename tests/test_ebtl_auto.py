"""EBTL without a threshold (ebtl_core/methods/ebtl_auto.py): the rule on synthetic scores (a bimodal
set gives the boundary and opens the gate, a unimodal one keeps it shut), EBTL's decay schedule kept,
the estimate resumable, and a run through the CLI that records tau and the separation."""
from pathlib import Path

import numpy as np
import torch
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.methods import StepContext, Teacher, methods
from ebtl_core.methods.ebtl_auto import AutoConfig, EBTLAuto, otsu, two_modes
from ebtl_core.nets import build_actor_critic

ROOT = Path(__file__).resolve().parents[1]
rng = np.random.default_rng(0)
BIMODAL = np.concatenate([rng.normal(0.0, 0.3, 6000), rng.normal(3.0, 0.3, 4000)])
UNIMODAL = rng.normal(0.0, 1.0, 10000)


def test_two_modes_finds_the_boundary_of_separated_scores_and_none_in_one_mode():
    tau, d = two_modes(BIMODAL)
    assert 1.2 < tau < 1.8 and d > 6                      # between the modes; D = 3 sqrt(2 / 0.18) ~ 10
    assert 1.0 < otsu(BIMODAL) < 2.0
    tau, d = two_modes(UNIMODAL)
    assert d < 2.0                                         # one mode: below Ashman's bar


def make(**cfg):
    teacher = Teacher(build_actor_critic("grid_conv", (9, 9, 3), 7), np.linspace(1.0, 3.0, 100))
    return EBTLAuto(AutoConfig(**{"min_samples": 256, "every": 64, "delta0": 1.0, "decay_fraction": 1.0, **cfg}),
                    teacher, total_steps=100_000)


def drive(method, scores, steps, first=0, n=8, gen=None):
    gen = gen or torch.Generator().manual_seed(0)
    out = []
    for t in range(first, first + steps):
        phi = torch.as_tensor(scores[(t * n) % len(scores):][:n], dtype=torch.float32)
        guided, fields = method.teacher_acts(StepContext(t * n, 100_000, torch.zeros(n), phi, gen))
        out.append((guided.clone(), fields["tau"]))
    return out, gen


def test_the_gate_opens_only_on_separated_scores_and_guides_above_tau():
    shuffled = rng.permutation(BIMODAL)
    m = make()
    out, _ = drive(m, shuffled, 200)
    assert all(not g.any() for g, _ in out[:256 // 8 - 1])   # before the first estimate: no guidance
    assert m.gate_open() and 1.2 < m.tau < 1.8
    late = torch.cat([g for g, _ in out[100:]])
    phis = torch.cat([torch.as_tensor(shuffled[(t * 8) % len(shuffled):][:8]) for t in range(100, 200)])
    assert late.any() and (phis[late] >= m.tau).all()       # only familiar-looking states are guided
    one = make()
    out, _ = drive(one, rng.permutation(UNIMODAL), 200)
    assert not one.gate_open() and not any(g.any() for g, _ in out)
    assert one.metrics(1600)["auto_gate"] == 0.0 and one.metrics(1600)["auto_separation"] < 2


def test_the_estimate_resumes_from_its_state():
    shuffled = rng.permutation(BIMODAL)
    whole, _ = drive(make(), shuffled, 120)
    first = make()
    part1, gen = drive(first, shuffled, 60)
    state, gen_state = first.state_dict(), gen.get_state()
    second = make()
    second.load_state_dict(state)
    g2 = torch.Generator()
    g2.set_state(gen_state)
    part2, _ = drive(second, shuffled, 60, first=60, gen=g2)
    for (a, ta), (b, tb) in zip(whole, part1 + part2):
        assert torch.equal(a, b) and (ta == tb or (ta != ta and tb != tb))


def test_a_run_through_the_cli_records_tau_and_the_separation(tmp_path, monkeypatch):
    assert "ebtl_auto" in methods() and list(methods()).index("ebtl_auto") == 6
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'a.db'}"
    tiny = ["--steps", "1024", "--set", "train.eval_episodes=2", "--set", "train.eval_every=512"]
    cli = CliRunner()
    res = cli.invoke(app, ["teacher", "train", str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml"), *tiny, "--name", "t", "--db", db])
    assert res.exit_code == 0, res.output
    res = cli.invoke(app, ["transfer", str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml"), "--method", "ebtl_auto",
                           "--teacher", "t", *tiny, "--set", "transfer.ebtl_auto.every=256",
                           "--set", "transfer.ebtl_auto.min_samples=256", "--name", "auto", "--db", db])
    assert res.exit_code == 0, res.output
    from ebtl_core.store import Store
    with Store.open(db, readonly=True) as store:
        rid = store.resolve_run("auto")
        metrics = store.metrics(rid)
        steps = store.steps(rid, ["tau", "delta", "guided", "in_distribution"])
    names = set(metrics["name"])
    assert {"auto_tau", "auto_separation", "auto_gate", "delta"} <= names
    assert steps["tau"].notna().any() and steps["delta"].notna().all()
    gate = metrics[metrics["name"] == "auto_gate"]["value"]
    if not gate.any():                                     # shut: nobody was guided
        assert not steps["guided"].astype(bool).any()


def test_the_separation_statistic_reads_two_modes_one_mode_and_too_few():
    from ebtl_core.thresholds import separation
    assert separation(BIMODAL) > 6 and separation(UNIMODAL) < 2.0
    assert separation(BIMODAL[:15]) != separation(BIMODAL[:15])          # NaN: too few scores to fit


def test_every_ebtl_family_run_records_the_separation_of_each_rollouts_scores(tmp_path, monkeypatch):
    """EBTL (and action advising, its q = -1 case) records per update Ashman's D of the two-mode fit
    to the teacher's scores of that rollout's states: the same value the recorded phi gives."""
    from ebtl_core.store import Store
    from ebtl_core.thresholds import separation
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'a.db'}"
    tiny = ["--steps", "1024", "--set", "train.eval_episodes=2", "--set", "train.eval_every=512"]
    cli = CliRunner()
    res = cli.invoke(app, ["teacher", "train", str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml"), *tiny, "--name", "t", "--db", db])
    assert res.exit_code == 0, res.output
    for method in ("ebtl", "aa"):
        res = cli.invoke(app, ["transfer", str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml"), "--method", method,
                               "--teacher", "t", *tiny, "--name", method, "--db", db])
        assert res.exit_code == 0, res.output
        with Store.open(db, readonly=True) as store:
            rid = store.resolve_run(method)
            sep = store.metrics(rid, "separation")
            phi = store.steps(rid, ["phi"])
        assert len(sep) == 4                                             # one per update of 256 steps
        for step, value in zip(sep["step"], sep["value"]):
            rollout = phi[(phi["global_step"] >= step - 256) & (phi["global_step"] < step)]["phi"]
            assert len(rollout) == 256 and value == separation(rollout.to_numpy(np.float32))
        # what a report recomputes for a run recorded before the metric existed: the same values
        from ebtl_core.analysis.separation import recompute
        updates = _metric_steps(db, rid, "guided_fraction")
        again = recompute(phi["global_step"].to_numpy(), phi["phi"].to_numpy(), updates)
        assert list(again["step"]) == list(sep["step"]) and list(again["value"]) == list(sep["value"])
        assert len(recompute(phi["global_step"].to_numpy(), phi["phi"].to_numpy(), updates, updates=2)) == 2


def _metric_steps(db, rid, name):
    from ebtl_core.store import Store
    with Store.open(db, readonly=True) as store:
        return store.metrics(rid, name)["step"].to_numpy()


def test_separation_over_training_puts_each_step_and_update_in_its_window():
    from ebtl_core.analysis.separation import over_training
    step = np.repeat(np.arange(0, 1000, 10), 2)                # 100 steps x 2 copies, up to 1000
    fam = np.tile([True, False], 100)
    phi = np.where(fam, 1.0, 0.0)
    phi[step >= 500] = 0.5                                      # second half: no separation
    out = over_training(step, phi, fam, [250, 500, 750, 1000], [4.0, 3.0, 1.0, 0.5], 1000, windows=2)
    assert list(out["fraction"]) == [0.5, 1.0]
    assert list(out["auroc"]) == [1.0, 0.5]
    assert list(out["separation"]) == [3.5, 0.75]              # updates at 250, 500 end in the first window
