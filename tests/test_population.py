"""Populations (train.population): P seeds trained in one process in lockstep, their network work
batched. Each member is its own run with a single run's rows and checkpoints; the key never enters
the run identity; the update's pieces (per-member clipping, the stacked Adam) equal P separate ones."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.nets import build_actor_critic
from ebtl_core.population import Population, StackedNets, clip_grad_norm_per_member
from ebtl_core.recipe import load_recipe, stored_recipe
from ebtl_core.runner import Runner
from ebtl_core.runs import create_run, resume_many
from ebtl_core.store import Store
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
MG = ROOT / "recipes/minigrid/alt_goal"
TINY = tiny(768, checkpoint_every=512)
OVERRIDES = ["train.steps=1536", "train.checkpoint_every=512", "train.eval_every=512", "train.eval_episodes=4"]
UNCOMPARED = ["id", "run_id", "created_at"]
cli = CliRunner()


def invoke(args, tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    res = cli.invoke(app, [str(a) for a in args] + ["--db", f"sqlite:///{tmp_path / 'p.db'}"])
    assert res.exit_code == 0, res.output
    return res


def rows(store, run_id) -> dict:
    """Everything a run computed, ids and timestamps aside."""
    def clean(df, by):
        return df.drop(columns=[c for c in UNCOMPARED if c in df.columns]).sort_values(by).reset_index(drop=True)
    return {"steps": clean(store.steps(run_id), ["global_step", "env_index"]),
            "episodes": clean(store.episodes(run_id), ["global_step", "env_index"]),
            "evaluations": clean(store.evaluations(run_id), ["step"]),
            "metrics": clean(store.metrics(run_id), ["step", "name"]),
            "energy": list(store.energy_scores(run_id)),
            "checkpoints": store.checkpoints(run_id)["step"].tolist()}


def assert_same_rows(a: dict, b: dict) -> None:
    for key in a:
        if key in ("energy", "checkpoints"):
            assert a[key] == b[key], key
        else:
            assert a[key].equals(b[key]), key


# ---------------------------------------------------------------- identity

def test_population_is_not_part_of_the_run_identity():
    one = load_recipe(MG / "teacher.yaml")
    many = load_recipe(MG / "teacher.yaml", ["train.population=16"])
    assert many.train.population == 16 and one.train.population == 1
    assert many.hash() == one.hash()                       # an execution setting, at any value
    assert "population: 16" in many.to_yaml()              # ... that the stored recipe keeps
    other = load_recipe(MG / "teacher.yaml", ["train.population=16", "seed=1"])
    assert other.hash() != one.hash()                      # the rest of the recipe still counts


def test_population_bounds_are_refused_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    res = cli.invoke(app, ["teacher", "train", str(MG / "teacher.yaml"), "--set", "train.population=0",
                           "--db", f"sqlite:///{tmp_path / 'p.db'}"])
    assert res.exit_code == 1 and "train.population" in res.output and "Traceback" not in res.output
    res = cli.invoke(app, ["transfer", str(MG / "teacher.yaml"), "--population", "2", "--db", f"sqlite:///{tmp_path / 'p.db'}"])
    assert res.exit_code == 1 and "is a teacher recipe; use `ebtl teacher train`" in res.output


# ---------------------------------------------------------------- through the CLI

def test_cli_teacher_and_transfer_populations_record_every_member(tmp_path, monkeypatch):
    invoke(["teacher", "train", MG / "teacher_energy.yaml", *TINY, "--set", "energy.ood_episodes=4",
            "--set", "energy.in_frames=300", "--population", "3", "--seed", "5", "--name", "T"], tmp_path, monkeypatch)
    for method in ("ebtl", "ksrl"):
        invoke(["transfer", MG / "transfer.yaml", "--method", method, "--teacher", "T-s5", *TINY, "--population", "2",
                "--name", method], tmp_path, monkeypatch)
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        teachers = [store.get_run(f"T-s{s}") for s in (5, 6, 7)]
        students = [store.get_run(f"{m}-s{s}") for m in ("ebtl", "ksrl") for s in (0, 1)]
        for run in teachers + students:
            rid = run["id"]
            assert run["status"] == "finished" and run["current_step"] == 768
            recipe = stored_recipe(run)
            assert recipe.seed == run["seed"] and recipe.train.population == (3 if run["kind"] == "teacher" else 2)
            single = recipe.model_copy(update={"train": recipe.train.model_copy(update={"population": 1})})
            assert run["recipe_hash"] == single.hash()     # the same identity as that seed trained alone
            assert len(store.steps(rid)) == 768
            assert store.evaluations(rid)["step"].tolist() == [0, 256, 512, 768]
            assert store.checkpoints(rid)["step"].tolist() == [512, 768]
            assert set(store.metrics(rid)["step"]) == {256, 512, 768}
        assert sum(len(store.episodes(run["id"])) for run in teachers + students) > 0
        for run in teachers:
            assert len(store.energy_scores(run["id"])) > 0
        for run in students:
            assert run["teacher_run_id"] == teachers[0]["id"]
            if run["method"] == "ebtl":
                assert run["tau"] is not None
                assert store.steps(run["id"])["phi"].notna().all()
            else:
                assert "ksrl_weight" in set(store.metrics(run["id"])["name"])
        # members differ: they are different seeds
        assert not store.steps(teachers[0]["id"])["action"].equals(store.steps(teachers[1]["id"])["action"])


# ---------------------------------------------------------------- determinism

def _population(store, tmp_path, seeds, tag, recipe_path=MG / "teacher.yaml", extra=(), on_progress=None):
    members = []
    for s in seeds:
        recipe = load_recipe(recipe_path, [*OVERRIDES, f"seed={s}", *extra])
        members.append(Runner(recipe, store, create_run(store, recipe, name=f"{tag}-{s}", recipe_path=None, command=None),
                              tmp_path / "art"))
    Population(members, on_progress).run()
    return [m.run_id for m in members]


def test_populations_are_deterministic_and_members_independent(tmp_path):
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        a = _population(store, tmp_path, [0, 1], "a")
        b = _population(store, tmp_path, [0, 1], "b")
        c = _population(store, tmp_path, [0, 2], "c")
        assert_same_rows(rows(store, a[0]), rows(store, b[0]))       # same recipe, seeds, population: same rows
        assert_same_rows(rows(store, a[1]), rows(store, b[1]))
        # measured: a member's rows do not depend on the other members' seeds
        assert_same_rows(rows(store, a[0]), rows(store, c[0]))
        recipe = load_recipe(MG / "teacher.yaml", [*OVERRIDES, "seed=0"])
        alone = create_run(store, recipe, name="alone", recipe_path=None, command=None)
        Runner(recipe, store, alone, tmp_path / "art").run()
        # the same seed alone is close, not bit for bit (the rollout's vmapped convs round differently;
        # the update itself is the single run's, see below): the first update's losses agree to ~1e-9
        # (docs/architecture.md, "Populations")
        pm, am = rows(store, a[0])["metrics"], rows(store, alone)["metrics"]
        first = pm["step"] == 256
        assert torch.allclose(torch.tensor(pm[first]["value"].values), torch.tensor(am[first]["value"].values),
                              rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------- the update's pieces

def _nets(p, seed=0):
    torch.manual_seed(seed)
    return [build_actor_critic("grid_conv", (9, 9, 3), 7) for _ in range(p)]


def test_per_member_clipping_equals_clip_grad_norm_on_each_net():
    nets = _nets(3)
    grads = []
    for i, net in enumerate(nets):  # gradients of three sizes: one member clipped hard, one not at all
        for p in net.parameters():
            p.grad = torch.randn_like(p) * (10.0 ** (i - 1))
        grads.append([p.grad.clone() for p in net.parameters()])
    stacked = [torch.stack([list(n.parameters())[j] for n in nets]).detach().requires_grad_() for j in range(len(grads[0]))]
    for j, s in enumerate(stacked):
        s.grad = torch.stack([g[j] for g in grads])
    totals = clip_grad_norm_per_member(stacked, 1.0)
    for i, net in enumerate(nets):
        norm = torch.nn.utils.clip_grad_norm_(list(net.parameters()), 1.0)
        assert torch.allclose(totals[i], norm, rtol=1e-6)
        for j, p in enumerate(net.parameters()):
            assert torch.allclose(stacked[j].grad[i], p.grad, rtol=1e-6, atol=0)


def test_stacked_adam_equals_separate_adams_bit_for_bit():
    """Adam is elementwise, so one foreach Adam on [P, ...] tensors is P Adams: measured equal with
    torch.equal, not only allclose."""
    nets = _nets(3)
    opts = [torch.optim.Adam(list(n.parameters()), lr=5e-4, foreach=True) for n in nets]
    stacked = [torch.stack([list(n.parameters())[j] for n in nets]).detach().requires_grad_()
               for j in range(len(list(nets[0].parameters())))]
    big = torch.optim.Adam(stacked, lr=5e-4, foreach=True)
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):
        for j, s in enumerate(stacked):
            s.grad = torch.randn(s.shape, generator=gen)
            for i, n in enumerate(nets):
                list(n.parameters())[j].grad = s.grad[i].clone()
        big.step()
        for o in opts:
            o.step()
    for j, s in enumerate(stacked):
        for i, n in enumerate(nets):
            assert torch.equal(s[i], list(n.parameters())[j])


def test_a_members_update_is_its_single_runs_bit_for_bit(tmp_path):
    """The update's forward goes member by member (``StackedNets.member_outputs``), so given the same
    batch a member's whole update (4 epochs of minibatches: losses, gradients, per-member clipping,
    the stacked Adam) is the same seed's ``ppo_update`` alone, with torch.equal; the other members
    (other seeds, other batches) do not enter it."""
    from ebtl_core.ppo import ppo_update
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        def runner(seed, tag):
            r = load_recipe(MG / "teacher.yaml", [*OVERRIDES, f"seed={seed}"])
            return Runner(r, store, create_run(store, r, name=f"{tag}{seed}", recipe_path=None, command=None), tmp_path / "art")
        alone, members = runner(0, "alone"), [runner(0, "m"), runner(1, "m")]
        try:
            for m in [alone, *members]:
                m.start(False)
            # each batch collected by the single-run path (the population's rollout forward is vmapped)
            flats = [m.update_batch(m.collector().run(m.net)) for m in [alone, *members]]
            stack = StackedNets(members)
            got = Population(members)._update(stack, flats[1:])
            want = ppo_update(alone.loss, alone.optimizer, alone.net, flats[0], alone.recipe.ppo, alone.generator,
                              alone.terms, alone.step)
            assert got[0] == want
            for k, p in alone.net.named_parameters():
                assert torch.equal(stack.params[k][0], p), k
                assert torch.equal(stack.params[k].grad[0], p.grad), k   # the last minibatch's, clipped
        finally:
            for m in [alone, *members]:
                m.env.close()


# ---------------------------------------------------------------- checkpoints, interruption, resume

class Boom(KeyboardInterrupt):
    pass


def _kill_at_768(progress):
    if progress.step == 768:
        raise Boom  # as if the process died between two checkpoints


def test_interrupted_population_resumes_as_one_and_a_member_resumes_alone(tmp_path):
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        full = _population(store, tmp_path, [0, 1], "full")
        with pytest.raises(KeyboardInterrupt):
            _population(store, tmp_path, [0, 1], "cut", on_progress=_kill_at_768)
        cut = [store.get_run(f"cut-{s}")["id"] for s in (0, 1)]
        assert [store.get_run(i)["status"] for i in cut] == ["interrupted", "interrupted"]
        assert all(store.steps(i)["global_step"].max() >= 512 for i in cut)   # rows past the checkpoint exist

        population, one_by_one, why = resume_many(store, cut)
        assert why is None and one_by_one == [] and population.run_ids == cut
        population.run()
        for f, c in zip(full, cut):   # resumed in lockstep: exactly the uninterrupted population's rows
            assert store.get_run(c)["status"] == "finished"
            assert_same_rows(rows(store, f), rows(store, c))

        # a member's checkpoint is a single run's: one member alone resumes from it
        with pytest.raises(KeyboardInterrupt):
            _population(store, tmp_path, [0, 1], "solo", on_progress=_kill_at_768)
        solo = store.get_run("solo-0")
        recipe = stored_recipe(solo)
        Runner(recipe, store, solo["id"], tmp_path / "art").run(resume=True)
        r = rows(store, solo["id"])
        assert store.get_run(solo["id"])["status"] == "finished"
        assert len(r["steps"]) == 1536 and not r["steps"].duplicated(["global_step", "env_index"]).any()
        assert r["evaluations"]["step"].tolist() == [0, 512, 1024, 1536]
        assert r["checkpoints"] == [512, 1024, 1536]
        # up to its checkpoint it is the population's member exactly
        ref = rows(store, full[0])["steps"]
        assert r["steps"][r["steps"]["global_step"] < 512].equals(ref[ref["global_step"] < 512])


def test_resume_of_runs_at_different_steps_goes_one_by_one(tmp_path):
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        with pytest.raises(KeyboardInterrupt):
            _population(store, tmp_path, [0], "x", on_progress=_kill_at_768)   # checkpoint at 512
        recipe = load_recipe(MG / "teacher.yaml", [*OVERRIDES, "seed=1"])
        y = create_run(store, recipe, name="y", recipe_path=None, command=None)

        def early(progress):
            if progress.step == 256:
                raise Boom  # before any checkpoint
        with pytest.raises(KeyboardInterrupt):
            Runner(recipe, store, y, tmp_path / "art", on_progress=early).run()
        x = store.get_run("x-0")["id"]
        population, one_by_one, why = resume_many(store, [x, y])
        assert population is None and one_by_one == [x, y]
        assert "different checkpoint steps" in why and "\n" not in why


def test_a_failing_member_marks_every_unfinished_member_failed(tmp_path, monkeypatch):
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        import ebtl_core.population as pop

        def broken(self, stack, flats):
            raise RuntimeError("disk on fire")
        monkeypatch.setattr(pop.Population, "_update", broken)
        with pytest.raises(RuntimeError):
            _population(store, tmp_path, [0, 1], "f")
        for s in (0, 1):
            run = store.get_run(f"f-{s}")
            assert run["status"] == "failed" and "disk on fire" in run["error"]


def test_stacked_optimizer_state_round_trips_through_the_members(tmp_path):
    """The stacked Adam state written back to a member and stacked again is unchanged (what a
    checkpoint and a population resume rely on)."""
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        members = []
        for s in (0, 1):
            recipe = load_recipe(MG / "teacher.yaml", [*OVERRIDES, f"seed={s}"])
            members.append(Runner(recipe, store, create_run(store, recipe, name=f"o-{s}", recipe_path=None, command=None),
                                  tmp_path / "art"))
        for m in members:
            m.start(False)
        stack = StackedNets(members)
        for p in stack.optimizer.param_groups[0]["params"]:
            p.grad = torch.randn_like(p)
        stack.optimizer.step()
        for i in range(2):
            stack.write_back(i)
        again = StackedNets(members)
        a, b = stack.optimizer.state_dict()["state"], again.optimizer.state_dict()["state"]
        assert a.keys() == b.keys()
        for j in a:
            for k in a[j]:
                assert torch.equal(a[j][k], b[j][k])
        for k, v in stack.params.items():
            assert torch.equal(v, again.params[k])
        for m in members:
            m.env.close()


@pytest.mark.slow
def test_sigkill_mid_population_then_resume_gives_the_uninterrupted_rows(tmp_path):
    """Through the CLI in subprocesses: a P=2 teacher population killed with SIGKILL after its first
    checkpoint, then `ebtl resume A B`, has exactly the rows of the same population never killed."""
    db = f"sqlite:///{tmp_path / 'k.db'}"
    env = {**os.environ, "EBTL_ARTIFACTS": str(tmp_path / "art")}
    args = [sys.executable, "-m", "ebtl_cli.main", "teacher", "train", str(MG / "teacher.yaml"), "--steps", "2048",
            "--set", "train.checkpoint_every=512", "--set", "train.eval_every=512", "--set", "train.eval_episodes=4",
            "--population", "2", "--db", db]
    subprocess.run([*args, "--name", "ref"], env=env, check=True, capture_output=True, timeout=600)
    proc = subprocess.Popen([*args, "--name", "cut"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
            try:
                with Store.open(db) as store:
                    ids = [store.get_run(f"cut-s{s}")["id"] for s in (0, 1)]
                    if all(not store.checkpoints(i).empty for i in ids):
                        break
            except Exception:  # noqa: BLE001 - rows not there yet
                pass
        assert proc.poll() is None, "the population finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    res = subprocess.run([sys.executable, "-m", "ebtl_cli.main", "resume", "cut-s0", "cut-s1", "--db", db], env=env,
                         capture_output=True, timeout=600)
    assert res.returncode == 0, res.stderr.decode()
    with Store.open(db) as store:
        for s in (0, 1):
            assert store.get_run(f"cut-s{s}")["status"] == "finished"
            assert_same_rows(rows(store, store.get_run(f"ref-s{s}")["id"]), rows(store, store.get_run(f"cut-s{s}")["id"]))
