"""The shipped recipes and studies (ebtl_core.shipped): `ebtl recipes list|path`, names in place of
paths, the one-line error, and run identity that does not depend on where the files lie."""
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core import shipped
from ebtl_core.errors import RecipeError
from ebtl_core.recipe import load_recipe
from ebtl_core.studies import load_study

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


def _yaml(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.yaml"))


def test_the_package_finds_every_recipe_and_study_of_the_checkout():
    assert shipped.folder("recipe").samefile(ROOT / "recipes")
    assert shipped.folder("study").samefile(ROOT / "studies")
    for kind, top in (("recipe", "recipes"), ("study", "studies")):
        files = _yaml(top)
        assert files
        for f in files:  # fragments (_*.yaml) too: they are found by name, only not listed
            name = f.relative_to(ROOT / top).with_suffix("").as_posix()
            assert shipped.find(name, kind).samefile(f), name
        listed = {s.name for s in shipped.shipped(kind)}
        assert listed == {f.relative_to(ROOT / top).with_suffix("").as_posix() for f in files if not f.name.startswith("_")}


def test_recipes_list_names_each_with_its_description():
    res = ebtl("recipes", "list")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert len(lines) == len([f for f in _yaml("recipes") + _yaml("studies") if not f.name.startswith("_")])
    demo = next(line for line in lines if line.split()[1] == "minigrid/demo")
    assert demo.split()[0] == "recipe" and "A short demo: the Alternating Goal teacher" in demo
    assert any(line.split()[:2] == ["study", "alt_goal_main"] for line in lines)
    assert not any("_gridworld" in line for line in lines)


@pytest.mark.parametrize("name, file", [
    ("minigrid/demo", "recipes/minigrid/demo.yaml"),
    ("minigrid/demo.yaml", "recipes/minigrid/demo.yaml"),
    ("recipes/minigrid/demo.yaml", "recipes/minigrid/demo.yaml"),
    ("minigrid/_gridworld", "recipes/minigrid/_gridworld.yaml"),
    ("alt_goal_main", "studies/alt_goal_main.yaml"),
    ("studies/ablations/alt_goal_5x5", "studies/ablations/alt_goal_5x5.yaml"),
])
def test_recipes_path(name, file):
    res = ebtl("recipes", "path", name)
    assert res.exit_code == 0, res.output
    path = Path(res.output.strip())
    assert path.is_absolute() and path.samefile(ROOT / file)


@pytest.mark.parametrize("args, message", [
    (["recipes", "path", "minigrid/nope"], "no shipped recipe or study 'minigrid/nope' (ebtl recipes list)"),
    (["recipes", "path", "../recipes/minigrid/demo"], "no shipped recipe or study"),
    (["teacher", "train", "minigrid/nope"], "no recipe 'minigrid/nope': not a file, and not a shipped recipe (ebtl recipes list)"),
    (["transfer", "nope.yaml"], "no recipe 'nope.yaml': not a file, and not a shipped recipe"),
    (["study", "run", "nope", "--dry-run"], "no study 'nope': not a file, and not a shipped study (ebtl recipes list)"),
    (["study", "status", "nope"], "no study 'nope'"),
])
def test_a_name_that_is_nothing_is_one_line(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    res = ebtl(*args)
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], res.output


def test_names_resolve_from_anywhere_and_a_file_wins(tmp_path, monkeypatch):
    by_path = load_recipe(ROOT / "recipes/minigrid/demo.yaml")
    monkeypatch.chdir(tmp_path)
    assert load_recipe("minigrid/demo").hash() == by_path.hash()
    assert load_recipe("recipes/minigrid/demo.yaml", ["seed=3"]).seed == 3
    study = load_study("alt_goal_main")
    assert study.path.samefile(ROOT / "studies/alt_goal_main.yaml")
    assert [i.name for i in study.items] == [i.name for i in load_study(ROOT / "studies/alt_goal_main.yaml").items]
    # a file of that name here is what the argument names
    (tmp_path / "minigrid").mkdir()
    (tmp_path / "minigrid/demo.yaml").write_text(f"extends: {ROOT / 'recipes/minigrid/demo.yaml'}\nseed: 7\n")
    assert load_recipe("minigrid/demo.yaml").seed == 7
    assert load_recipe("minigrid/demo").seed == 0     # no file 'minigrid/demo': the shipped one
    with pytest.raises(RecipeError, match="not found"):  # an absolute path is never a name
        load_recipe(tmp_path / "minigrid/nope.yaml")


def test_run_identity_does_not_depend_on_where_the_files_lie(tmp_path):
    """A wheel installs the files elsewhere: the same recipes and studies there give the same hashes."""
    shutil.copytree(ROOT / "recipes", tmp_path / "recipes")
    shutil.copytree(ROOT / "studies", tmp_path / "studies")
    for f in _yaml("recipes"):
        if f.name.startswith("_"):
            continue
        rel = f.relative_to(ROOT)
        assert load_recipe(tmp_path / rel).hash() == load_recipe(f).hash(), rel
    here, there = load_study(ROOT / "studies/alt_goal_main.yaml"), load_study(tmp_path / "studies/alt_goal_main.yaml")
    assert [i.recipe_hash() for i in there.teachers] == [i.recipe_hash() for i in here.teachers]
    assert str(there.items[-1].recipe_path).startswith(str(tmp_path))


def test_training_by_name_stores_the_name(tmp_path, monkeypatch):
    from ebtl_core.store import Store
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "artifacts"))
    db = f"sqlite:///{tmp_path / 'r.db'}"
    res = ebtl("teacher", "train", "minigrid/demo", "--steps", "256", "--set", "train.eval_episodes=2",
               "--set", "train.eval_every=256", "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db) as store:
        (run,) = store.list_runs(columns=None).to_dict("records")
    assert run["recipe_path"] == "minigrid/demo"
    assert run["recipe_hash"] == load_recipe(ROOT / "recipes/minigrid/demo.yaml", [
        "train.steps=256", "train.eval_episodes=2", "train.eval_every=256"]).hash()
