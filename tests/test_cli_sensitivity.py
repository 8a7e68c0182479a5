"""`ebtl report sensitivity` end to end: tiny energy-regularised teachers with two margin settings."""
import json
from pathlib import Path

from typer.testing import CliRunner

from ebtl_cli.main import app

ROOT = Path(__file__).resolve().parents[1]
ENERGY_TEACHER = str(ROOT / "recipes/minigrid/locked_room/teacher_energy.yaml")


def test_sensitivity_report(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 's.db'}"
    runner = CliRunner()
    for m_in, m_out in ((10, 15), (5, 10)):
        for seed in (0, 1):
            res = runner.invoke(app, ["teacher", "train", ENERGY_TEACHER, "--steps", "256", "--seed", str(seed),
                                      "--set", f"energy.m_in={m_in}", "--set", f"energy.m_out={m_out}",
                                      "--set", "energy.ood_episodes=8", "--set", "train.eval_episodes=2",
                                      "--name", f"m{m_in}-{m_out}-s{seed}", "--db", db])
            assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["report", "sensitivity", "--format", "json", "--db", db])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert {r["metric"] for r in rows} == {"jensen_shannon", "kullback_leibler", "total_variation", "hellinger"}
    assert all(r["groups"] == 2 for r in rows)
    res = runner.invoke(app, ["report", "sensitivity", "--recipe", "no-such-teacher", "--db", db])
    assert res.exit_code == 1 and "no finished energy-regularised teacher" in res.output
    res = runner.invoke(app, ["report", "sensitivity", "--study", str(tmp_path / "x.yaml"), "--recipe", "m10", "--db", db])
    assert res.exit_code == 1 and "not both" in res.output   # --recipe was once ignored beside --study


def test_sensitivity_keeps_envs_apart_and_json_is_one_document(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 's2.db'}"
    runner = CliRunner()
    alt = str(ROOT / "recipes/minigrid/alt_goal/teacher_energy.yaml")
    for recipe, name in ((ENERGY_TEACHER, "locked"), (alt, "alt")):
        for seed in (0, 1):
            res = runner.invoke(app, ["teacher", "train", recipe, "--steps", "256", "--seed", str(seed),
                                      "--set", "energy.ood_episodes=8", "--set", "train.eval_episodes=2",
                                      "--name", f"{name}-s{seed}", "--db", db])
            assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["report", "sensitivity", "--per-teacher", "--format", "json", "--db", db])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert len(doc["per_teacher"]) == 4
    assert {r["env"] for r in doc["tests"]} == {"minigrid-alt_goal-source", "minigrid-locked_room-source"}
    assert all(r["teachers"] == 2 for r in doc["tests"])   # never an Alternating Goal teacher in a Locked Room group
