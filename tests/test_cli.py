"""End-to-end: the real CLI on tiny budgets, against a real SQLite database in a temp dir."""
import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app
from conftest import TINY

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")

runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("ebtl")
    os.environ["EBTL_ARTIFACTS"] = str(d / "artifacts")
    url = f"sqlite:///{d / 'test.db'}"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--set", "train.checkpoint_every=256", "--name", "tiny-teacher", "--db", url)
    assert res.exit_code == 0, res.output
    yield url
    os.environ.pop("EBTL_ARTIFACTS", None)


def test_teacher_run_is_recorded(db):
    res = ebtl("show", "run", "tiny-teacher", "--format", "json", "--db", db)
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["status"] == "finished" and info["kind"] == "teacher"
    assert info["energy_scores"]["count"] == 512
    assert [e["step"] for e in info["evaluations"]] == [0, 256, 512]
    assert [c["step"] for c in info["checkpoints"]] == [256, 512]
    assert "ppo:" in info["recipe_text"]


def test_list_runs_formats_and_filters(db):
    res = ebtl("list", "runs", "--format", "json", "--kind", "teacher", "--db", db)
    assert res.exit_code == 0, res.output
    names = [r["name"] for r in json.loads(res.output)]
    assert "tiny-teacher" in names
    res = ebtl("list", "runs", "--format", "csv", "--db", db)
    assert res.exit_code == 0 and res.output.splitlines()[0].startswith("id,name")
    res = ebtl("list", "runs", "--kind", "transfer", "--status", "failed", "--format", "json", "--db", db)
    assert res.exit_code == 0 and json.loads(res.output) == []


@pytest.mark.parametrize("method", ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl"])
def test_every_method_runs_end_to_end(db, method):
    res = ebtl("transfer", TRANSFER, "--method", method, "--teacher", "tiny-teacher", *TINY, "--db", db)
    assert res.exit_code == 0, res.output
    assert "finished" in res.output


def test_jsrl_judges_its_curriculum_on_a_combined_evaluation_at_every_evaluation(db):
    """The runner's JSRL wiring: each evaluation of the policy alone is followed by one of the combined
    policy (teacher for the first h steps), recorded as combined_eval_return at the same step."""
    from ebtl_core.store import Store
    res = ebtl("transfer", TRANSFER, "--method", "jsrl", "--teacher", "tiny-teacher", *TINY, "--name", "j", "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db, readonly=True) as store:
        run = store.get_run("j")
        eval_steps = store.evaluations(run["id"])["step"].tolist()
        combined = store.metrics(run["id"], "combined_eval_return")
    assert len(eval_steps) >= 2 and combined["step"].tolist() == eval_steps
    assert combined["value"].between(0, 1).all()


def test_transfer_step_records_cover_every_step(db):
    from ebtl_core.store import Store
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "tiny-teacher", *TINY, "--name", "rec", "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db) as store:
        run = store.get_run("rec")
        steps = store.steps(run["id"])
    assert len(steps) == 512
    assert sorted(set(steps["env_index"])) == list(range(8))
    assert steps["phi"].notna().all() and steps["tau"].notna().all()
    guided = steps["guided"].astype(bool)
    assert (steps["correct"].astype(bool) == (guided & steps["familiar"].astype(bool))).all()
    assert not (guided & ~steps["in_distribution"].astype(bool)).any()  # EBTL only guides in-distribution


def test_same_seed_same_numbers(db):
    from ebtl_core.store import Store
    for name in ("rep-a", "rep-b"):
        res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "tiny-teacher", *TINY, "--seed", 3, "--name", name, "--db", db)
        assert res.exit_code == 0, res.output
    with Store.open(db) as store:
        a, b = (store.steps(store.get_run(n)["id"]) for n in ("rep-a", "rep-b"))
        ea, eb = (store.evaluations(store.get_run(n)["id"]) for n in ("rep-a", "rep-b"))
    cols = ["action", "reward", "done", "phi", "guided"]
    assert a[cols].equals(b[cols])
    assert ea["mean_return"].tolist() == eb["mean_return"].tolist()


@pytest.mark.parametrize("args, message", [
    (["teacher", "train", "nope.yaml"], "no recipe 'nope.yaml': not a file, and not a shipped recipe"),
    (["teacher", "train", TEACHER, "--set", "ppo.lrr=1"], "unknown key 'ppo.lrr'"),
    (["teacher", "train", TEACHER, "--set", "ppo.gamma=2"], "'ppo.gamma'"),
    (["teacher", "train", TRANSFER], "use `ebtl transfer`"),
    (["transfer", TRANSFER, "--method", "magic", "--teacher", "1"], "not a method"),
    (["transfer", TRANSFER, "--method", "ebtl"], "needs a teacher"),
    (["transfer", TRANSFER, "--method", "ebtl", "--teacher", "no-such-run"], "no run"),
    (["show", "run", "424242"], "no run"),
    (["teacher", "train", TEACHER, "--device", "cuda:0"], "cuda"),
])
def test_user_mistakes_give_one_line_errors(db, args, message):
    res = ebtl(*args, "--db", db)
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert message.lower() in res.output.lower(), res.output


def test_malformed_yaml_and_unreachable_database(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: teacher\nenv: {family: [\n")
    res = ebtl("teacher", "train", bad, "--db", f"sqlite:///{tmp_path / 'x.db'}")
    assert res.exit_code == 1 and "malformed YAML" in res.output and "Traceback" not in res.output
    res = ebtl("list", "runs", "--db", "postgresql+psycopg2://nobody@127.0.0.1:1/none")
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert len([line for line in res.output.splitlines() if line.strip()]) == 1, res.output
    res = ebtl("list", "runs", "--db", str(tmp_path / "missing-dir" / "x.db"))
    assert res.exit_code == 1 and "Traceback" not in res.output


def test_teacher_that_does_not_fit_the_target_is_refused(db):
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "tiny-teacher", "--set", "env.room_size=4", *TINY, "--db", db)
    assert res.exit_code == 1 and "observations" in res.output, res.output


def test_unfinished_teacher_is_refused(db):
    from ebtl_core.store import Store
    with Store.open(db) as store:
        rid = store.create_run(kind="teacher", name="half-teacher", env="minigrid-alt_goal-source", seed=0,
                               recipe_text="{}", recipe_hash="x", total_steps=10)
        store.set_status(rid, "interrupted")
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "half-teacher", *TINY, "--db", db)
    assert res.exit_code == 1 and "not finished" in res.output, res.output


@pytest.fixture(scope="module")
def guided_runs(db):
    for method in ("aa", "ebtl"):
        res = ebtl("transfer", TRANSFER, "--method", method, "--teacher", "tiny-teacher", *TINY, "--name", f"g-{method}", "--db", db)
        assert res.exit_code == 0, res.output
    return ["g-aa", "g-ebtl"]


def test_a_students_tau_is_the_q_quantile_of_its_teachers_stored_training_state_scores(db, guided_runs):
    """tau = the q-quantile of phi over the teacher's own training states (the scores the finished
    teacher stored), and every step row of the run carries that tau; aa (q = -1) guides everywhere."""
    from ebtl_core.recipe import load_recipe
    from ebtl_core.store import Store
    from ebtl_core.thresholds import threshold
    q = load_recipe(TRANSFER).transfer.options.q
    with Store.open(db, readonly=True) as store:
        run, teacher = store.get_run("g-ebtl"), store.get_run("tiny-teacher")
        scores = store.energy_scores(teacher["id"])
        assert len(scores) > 0 and np.unique(scores).size > 1
        assert run["tau"] == pytest.approx(float(np.quantile(scores, q)), rel=1e-6)
        assert run["tau"] == pytest.approx(threshold(scores, q), rel=1e-12)
        taus = store.steps(run["id"], ["tau"])["tau"].unique()
        assert len(taus) == 1 and taus[0] == pytest.approx(run["tau"], rel=1e-6)
        assert store.get_run("g-aa")["tau"] == float("-inf")


def test_report_compare_reads_the_runs(db, guided_runs):
    res = ebtl("transfer", TRANSFER, "--method", "aa", "--teacher", "tiny-teacher", *TINY, "--name", "dup-aa", "--db", db)
    assert res.exit_code == 0, res.output   # g-aa again: the same configuration and seed
    res = ebtl("report", "compare", "--env", "minigrid-alt_goal-target", "--format", "json", "--db", db)
    assert res.exit_code == 0, res.output
    assert "same configuration with the same seed 0" in res.stderr   # a repeated seed is said, not hidden
    rows = json.loads(res.stdout)
    methods = {r["method"] for r in rows}
    assert {"aa", "ebtl"} <= methods
    aa = next(r for r in rows if r["method"] == "aa")
    assert 0 <= aa["correct_rate_mean"] <= 1 and aa["seeds"] >= 1
    res = ebtl("report", "compare", "--per-run", "--format", "csv", "--db", db)
    assert res.exit_code == 0 and "auc" in res.output.splitlines()[0]


def test_report_compare_keeps_to_one_teachers_students(db, guided_runs):
    from ebtl_core.store import Store
    res = ebtl("report", "compare", "--teacher", "tiny-teacher", "--recipe", "g-*", "--per-run", "--format", "json", "--db", db)
    assert res.exit_code == 0, res.output
    assert sorted(r["name"] for r in json.loads(res.output)) == sorted(guided_runs)
    with Store.open(db) as store:
        store.create_run(kind="teacher", name="lonely-teacher", env="minigrid-alt_goal-source", seed=0,
                         recipe_text="{}", recipe_hash="x", total_steps=10)
    res = ebtl("report", "compare", "--teacher", "lonely-teacher", "--db", db)
    assert res.exit_code != 0 and "no finished transfer runs match" in res.output, res.output
    res = ebtl("report", "plot", "--teacher", "no-such-teacher", "--db", db)
    assert res.exit_code != 0 and "no run" in res.output.lower() and "Traceback" not in res.output, res.output


def test_finetune_keeps_the_frozen_trunk_bit_identical(db):
    import torch
    from ebtl_core.store import Store
    res = ebtl("transfer", TRANSFER, "--method", "finetune", "--teacher", "tiny-teacher", *TINY, "--name", "ft", "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db) as store:
        student_ckpt = store.latest_checkpoint(store.get_run("ft")["id"])["path"]
        teacher_ckpt = store.latest_checkpoint(store.get_run("tiny-teacher")["id"])["path"]
    s = torch.load(student_ckpt, weights_only=True)["net"]   # checkpoints load tensors-only
    t = torch.load(teacher_ckpt, weights_only=True)["net"]
    trunk = [k for k in s if k.startswith("trunk.")]
    heads = [k for k in s if not k.startswith("trunk.")]
    assert trunk and all(torch.equal(s[k], t[k]) for k in trunk)
    assert any(not torch.equal(s[k], t[k]) for k in heads)  # the heads did learn


LOCKED_TEACHER = str(ROOT / "recipes/minigrid/locked_room/teacher.yaml")
LOCKED_TRANSFER = str(ROOT / "recipes/minigrid/locked_room/transfer.yaml")


@pytest.fixture(scope="module")
def locked_teacher(db):
    res = ebtl("teacher", "train", LOCKED_TEACHER, *TINY, "--name", "tiny-locked-teacher", "--db", db)
    assert res.exit_code == 0, res.output
    return "tiny-locked-teacher"


@pytest.mark.parametrize("method", ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl"])
def test_every_method_runs_on_locked_room(db, locked_teacher, method):
    res = ebtl("transfer", LOCKED_TRANSFER, "--method", method, "--teacher", locked_teacher, *TINY, "--db", db)
    assert res.exit_code == 0, res.output


def test_report_plot_and_energy_write_pngs(db, guided_runs, tmp_path):
    res = ebtl("report", "plot", "--env", "minigrid-alt_goal-target", "--out", tmp_path / "c.png", "--db", db)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    res = ebtl("report", "energy", "g-ebtl", "--out", tmp_path / "e.png", "--db", db)
    assert res.exit_code == 0, res.output
    assert "familiar share" in res.output and (tmp_path / "e.png").exists()
    res = ebtl("report", "energy", "tiny-teacher", "--db", db)
    assert res.exit_code == 1 and "no teacher" in res.output
    res = ebtl("report", "energy", "g-ebtl", "--study", tmp_path / "s.yaml", "--db", db)   # once ignored the run
    assert res.exit_code == 1 and "not both" in res.output and len(res.output.strip().splitlines()) == 1


def test_transfer_from_an_earlier_teacher_checkpoint(db, guided_runs):
    from ebtl_core.store import Store
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "tiny-teacher", *TINY,
               "--set", "transfer.teacher_step=256", "--name", "early", "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db) as store:
        early = store.steps(store.get_run("early")["id"], ["tau"])["tau"].iloc[0]
        final = store.steps(store.get_run("g-ebtl")["id"], ["tau"])["tau"].iloc[0]
    assert early != final  # tau comes from the 256-step network's scores of the states it kept
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "tiny-teacher", *TINY,
               "--set", "transfer.teacher_step=300", "--db", db)
    assert res.exit_code == 1 and "no checkpoint at step 300" in res.output


def test_help_keeps_the_database_default_visible():
    res = ebtl("list", "runs", "--help")
    assert res.exit_code == 0 and "EBTL_DB" in res.output and "./ebtl.db" in res.output
