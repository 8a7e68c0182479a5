"""A tiny results database built through the real CLI, shared by the UI and render tests: a MiniGrid
teacher whose name (and note) needs escaping in HTML and in a shell, and an EBTL student of it with
tags."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
TINY = tiny(eval_episodes=2, eval_every=None)
#: a run name with HTML and shell metacharacters: every page must show it escaped
TEACHER_NAME = 'tiny <b>teacher</b> & "q" \'s'
STUDENT_NAME = "ebtl-student"


def ebtl(*args):
    from ebtl_cli.main import app
    return CliRunner().invoke(app, [str(a) for a in args])


#: built once per test session: each module that imports the fixture gets a fixture of its own, and
#: they share this
_BUILT: dict = {}


@pytest.fixture(scope="session")
def tiny_db(tmp_path_factory):
    """(SQLite URL, its folder): the teacher (run 1) and its EBTL student (run 2), checkpoints in
    ``ebtl-artifacts/`` next to the file."""
    if "db" not in _BUILT:
        _BUILT["db"] = _build(tmp_path_factory)
    return _BUILT["db"]


def _build(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny-runs")
    url = f"sqlite:///{d / 'runs.db'}"
    saved = os.environ.pop("EBTL_ARTIFACTS", None)   # checkpoints next to the database file
    try:
        res = ebtl("teacher", "train", TEACHER, *TINY, "--name", TEACHER_NAME, "--db", url)
        assert res.exit_code == 0, res.output
        res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", TEACHER_NAME, *TINY,
                   "--name", STUDENT_NAME, "--db", url)
        assert res.exit_code == 0, res.output
        res = ebtl("tag", STUDENT_NAME, "owner=<me>", "setup=ui", "--db", url)
        assert res.exit_code == 0, res.output
        res = ebtl("note", TEACHER_NAME, "first line\n<i>second</i>", "--db", url)
        assert res.exit_code == 0, res.output
    finally:
        if saved is not None:
            os.environ["EBTL_ARTIFACTS"] = saved
    return url, d
