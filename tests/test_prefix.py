"""A reduced-horizon run as a prefix of the full one (train.stop_at): every schedule keeps train.steps,
the run stops early, its rows are the full run's first part, and continuing it (`ebtl resume RUN
--stop-at N`, or a study asking for more) trains the same run on to exactly the full run's rows."""
from pathlib import Path

import pandas as pd
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store

ROOT = Path(__file__).resolve().parents[1]
MG = ROOT / "recipes/minigrid/alt_goal"
BASE = ["--steps", "1024", "--set", "train.eval_episodes=2", "--set", "train.eval_every=256",
        "--set", "train.checkpoint_every=512"]
cli = CliRunner()


def ebtl(url, *args, code=0):
    res = cli.invoke(app, [str(a) for a in args] + ["--db", url])
    assert res.exit_code == code, res.output
    return res


def rows(store, name, upto=None):
    rid = store.resolve_run(name)
    out = {"steps": store.steps(rid), "evaluations": store.evaluations(rid).drop(columns=["id", "run_id"]),
           "metrics": store.metrics(rid).drop(columns=["id", "run_id"])}
    if upto is not None:
        out["steps"] = out["steps"][out["steps"]["global_step"] < upto]
        out["evaluations"] = out["evaluations"][out["evaluations"]["step"] <= upto]
        out["metrics"] = out["metrics"][out["metrics"]["step"] <= upto]
    return {k: v.reset_index(drop=True) for k, v in out.items()}


def same(a, b):
    for k in a:
        pd.testing.assert_frame_equal(a[k], b[k], check_exact=True, obj=k)


def test_a_prefix_run_is_the_full_runs_first_part_and_continues_into_it(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    url = f"sqlite:///{tmp_path / 'p.db'}"
    ebtl(url, "transfer", MG / "transfer.yaml", "--method", "none", *BASE, "--name", "full")
    ebtl(url, "transfer", MG / "transfer.yaml", "--method", "none", *BASE, "--set", "train.stop_at=512", "--name", "prefix")
    with Store.open(url, readonly=True) as store:
        full, prefix = store.get_run("full"), store.get_run("prefix")
        assert prefix["status"] == "finished" and prefix["current_step"] == 512 and prefix["total_steps"] == 512
        assert prefix["recipe_hash"] == full["recipe_hash"]          # the same experiment, trained less far
        same(rows(store, "prefix"), rows(store, "full", upto=512))

    res = ebtl(url, "resume", "prefix", code=1)                       # finished: says how to go on
    assert "stop_at = 512 of train.steps = 1,024" in res.output and "--stop-at N" in res.output
    res = ebtl(url, "resume", "prefix", "--stop-at", "2048", code=1)   # past the schedules' horizon
    assert "past run" in res.output and "train.steps (1,024)" in res.output and "Traceback" not in res.output

    ebtl(url, "resume", "prefix", "--stop-at", "1024")
    with Store.open(url, readonly=True) as store:
        cont = store.get_run("prefix")
        assert cont["status"] == "finished" and cont["current_step"] == 1024 and cont["recipe_hash"] == full["recipe_hash"]
        same(rows(store, "prefix"), rows(store, "full"))
        assert [s["start_step"] for s in store.segments(cont["id"])] == [0, 512]


def test_a_study_asking_for_more_continues_its_prefix_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    url = f"sqlite:///{tmp_path / 's.db'}"
    study = tmp_path / "s.yaml"

    def write(stop_at):
        study.write_text(
            f"name: pre\nrecipe: {MG / 'teacher.yaml'}\n"
            f"set: {{train.steps: 1024, train.stop_at: {stop_at}, train.eval_every: 256, train.eval_episodes: 2, "
            f"train.checkpoint_every: 512}}\n"
            "grids:\n  - {seed: [0]}\n")

    write(512)
    res = ebtl(url, "study", "run", study)
    assert res.output.count("start ") == 1
    with Store.open(url, readonly=True) as store:
        first = store.list_runs()
        assert len(first) == 1 and int(first["current_step"].iloc[0]) == 512
    write(1024)
    res = ebtl(url, "study", "run", study)
    assert "continue run 1 from step 512 to 1,024" in res.output
    with Store.open(url, readonly=True) as store:
        after = store.list_runs()
        assert len(after) == 1 and int(after["current_step"].iloc[0]) == 1024 and after["status"].iloc[0] == "finished"
    res = ebtl(url, "study", "run", study)                                # nothing left to do
    assert "skip " in res.output and "start " not in res.output and "continue run" not in res.output
