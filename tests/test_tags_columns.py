"""Tags and notes on runs (metadata, never identity; migration 0007) and the extra columns of `ebtl
list runs --columns` / `ebtl export runs --columns` (recipe keys, tags, per-run results): the store
directly and the real CLI on tiny runs."""
import json
import os
from pathlib import Path

import pandas as pd
import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store, StoreError, models
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
TINY = tiny(eval_episodes=2, eval_every=None)
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


def _run(store, name, **kw):
    return store.create_run(kind="teacher", name=name, env="minigrid-alt_goal-source", seed=0, recipe_text="seed: 0\n",
                            recipe_hash="h", total_steps=10, **kw)


# ---------------------------------------------------------------- store


def test_store_tags_set_replace_remove_filter_and_delete(tmp_path):
    with Store.open(str(tmp_path / "s.db")) as store:
        a = _run(store, "a", note="why a", tags={"owner": "me"})
        b = _run(store, "b")
        assert store.get_run(a)["note"] == "why a" and store.get_run(b)["note"] is None
        assert store.tags("a") == {"owner": "me"} and store.tags(b) == {}
        assert store.set_tags(b, {"owner": "you", "x": "1"}) == {"owner": "you", "x": "1"}
        assert store.set_tags("b", {"x": "2"}) == {"owner": "you", "x": "2"}   # a key gets its new value
        assert list(store.list_runs(tags={"owner": "me"})["name"]) == ["a"]
        assert list(store.list_runs(tags={"owner": None}, columns=["name"])["name"]) == ["a", "b"]
        assert [r["name"] for r in store.run_records(tags={"owner": "you", "x": "2"}, columns=["name"])] == ["b"]
        assert store.list_runs(tags={"owner": "you", "x": "1"}).empty   # every tag must match
        with pytest.raises(StoreError, match=r"no tag 'ownr' \(did you mean 'owner'\?\)"):
            store.remove_tags("b", ["x", "ownr"])
        assert store.tags("b") == {"owner": "you", "x": "2"}   # nothing removed
        assert store.update_tags("b", set={"y": "3"}, remove=["x"]) == {"owner": "you", "y": "3"}
        store.set_note("b", "line one\nline two")
        assert store.get_run("b")["note"] == "line one\nline two"
        store.set_note("b", None)
        assert store.get_run("b")["note"] is None
        # tags are not identity: the hash is untouched
        assert store.get_run("b")["recipe_hash"] == "h"
        store.delete_run("b")
        with store.engine.connect() as conn:
            assert conn.execute(sa.select(models.run_tags.c.run_id)).scalars().all() == [a]


@pytest.mark.parametrize("tags, message", [
    ({"": "v"}, "non-empty key"),
    ({"k": ""}, "non-empty value"),
    ({" k": "v"}, "whitespace"),
    ({"k": "v\n"}, "whitespace"),
    ({"a=b": "v"}, "'='"),
    ({"a,b": "v"}, "','"),
    ({"k": "a\x07b"}, "control characters"),
    ({"k" * 65: "v"}, "limit is 64"),
    ({"k": "v" * 257}, "limit is 256"),
])
def test_bad_tags_are_refused_before_anything_is_written(tmp_path, tags, message):
    with Store.open(str(tmp_path / "s.db")) as store:
        _run(store, "a", tags={"keep": "1"})
        with pytest.raises(StoreError, match=message):
            store.set_tags("a", {"fine": "1", **tags})
        with pytest.raises(StoreError, match=message):
            _run(store, "b", tags=tags)
        assert store.tags("a") == {"keep": "1"} and list(store.list_runs()["name"]) == ["a"]


def test_bad_notes_are_refused(tmp_path):
    with Store.open(str(tmp_path / "s.db")) as store:
        for note, message in (("  ", "needs some text"), ("x" * 4001, "limit is 4000"), ("a\x00b", "control")):
            with pytest.raises(StoreError, match=message):
                _run(store, "a", note=note)
        assert store.list_runs().empty


def test_a_database_at_0006_migrates_to_0007_and_back_keeping_its_runs(tmp_path):
    from alembic import command

    from ebtl_core.store import alembic_config, make_engine

    path = tmp_path / "old.db"

    def migrate(revision, how="upgrade"):
        engine = make_engine(f"sqlite:///{path}")
        try:
            with engine.connect() as conn:
                conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
                with conn.begin():
                    getattr(command, how)(alembic_config(conn), revision)
        finally:
            engine.dispose()

    migrate("0006")
    with sa.create_engine(f"sqlite:///{path}").begin() as conn:
        conn.execute(sa.text("INSERT INTO runs (kind, name, status, env, seed, recipe_text, recipe_hash, total_steps, "
                             "current_step, created_at, device) VALUES ('teacher', 'old', 'finished', 'e', 0, 'seed: 0', "
                             "'h', 10, 10, '2026-01-01 00:00:00', 'cpu')"))
    with Store.open(str(path), readonly=True) as store:   # read as far as it goes: no tags, no notes
        assert store.schema_note and store.get_run("old")["note"] is None and store.tags("old") == {}
        assert store.list_runs(tags={"owner": None}).empty and len(store.list_runs()) == 1
    res = ebtl("list", "runs", "--tag", "owner", "--format", "json", "--db", path)
    assert res.exit_code == 0 and json.loads(res.stdout) == []
    with Store.open(str(path)) as store:   # a writing open migrates to head
        store.set_tags("old", {"owner": "me"})
        store.set_note("old", "kept")
    migrate("0006", "downgrade")
    with Store.open(str(path)) as store:
        assert store.get_run("old")["note"] is None and store.tags("old") == {}   # 0007's data goes with it
        assert store.get_run("old")["recipe_hash"] == "h"


# ---------------------------------------------------------------- the CLI on tiny runs


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    """A teacher (noted, tagged at start), its ebtl student (tagged) and a `none` student."""
    d = tmp_path_factory.mktemp("tags")
    os.environ["EBTL_ARTIFACTS"] = str(d / "artifacts")
    url = f"sqlite:///{d / 't.db'}"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--name", "tt", "--note", "a first teacher", "--tag", "owner=me",
               "--tag", "purpose=demo", "--db", url)
    assert res.exit_code == 0, res.output
    for method, extra in (("ebtl", ["--tag", "owner=you"]), ("none", [])):
        res = ebtl("transfer", TRANSFER, "--method", method, "--teacher", "tt", *TINY, *extra, "--db", url)
        assert res.exit_code == 0, res.output
    yield {"url": url, "dir": d}
    os.environ.pop("EBTL_ARTIFACTS", None)


def _names(res):
    assert res.exit_code == 0, res.output
    return [r["name"] for r in json.loads(res.stdout)]


def test_tags_and_notes_at_start_show_and_filter(db):
    url = db["url"]
    res = ebtl("show", "run", "tt", "--format", "json", "--db", url)
    info = json.loads(res.stdout)
    assert info["note"] == "a first teacher" and info["tags"] == {"owner": "me", "purpose": "demo"}
    res = ebtl("show", "run", "tt", "--db", url)
    assert "a first teacher" in res.output and "owner=me, purpose=demo" in res.output
    assert _names(ebtl("list", "runs", "--tag", "owner=me", "--format", "json", "--db", url)) == ["tt"]
    assert _names(ebtl("list", "runs", "--tag", "owner", "--format", "json", "--db", url)) == ["tt", "alt_goal-ebtl-s0"]
    assert _names(ebtl("list", "runs", "--tag", "owner", "--tag", "purpose=demo", "--format", "json", "--db", url)) == ["tt"]
    res = ebtl("list", "runs", "--tag", "owner=you", "--db", url)
    assert res.exit_code == 0 and "alt_goal-ebtl-s0" in res.output and "tt " not in res.output
    # tags and notes are not identity: the run's hash is its resolved recipe's, tagged or not
    from ebtl_cli.common import load_cli_recipe, overrides
    sets = ["train.eval_episodes=2"]
    assert info["recipe_hash"] == load_cli_recipe(TEACHER, sets, 512, overrides(sets, 512, None)).hash()


def test_tag_command_sets_replaces_removes_and_prints(db):
    url = db["url"]
    res = ebtl("tag", "alt_goal-none-s0", "team=a", "x=1", "--db", url)
    assert res.exit_code == 0, res.output
    assert "tags: team=a, x=1" in res.output
    res = ebtl("tag", "alt_goal-none-s0", "x=2", "--remove", "team", "--db", url)
    assert res.exit_code == 0 and "tags: x=2" in res.output
    res = ebtl("tag", "alt_goal-none-s0", "--db", url)
    assert res.exit_code == 0 and "tags: x=2" in res.output
    res = ebtl("tag", "alt_goal-none-s0", "--remove", "x", "--db", url)
    assert res.exit_code == 0 and "tags: -" in res.output
    res = ebtl("note", "alt_goal-none-s0", "the baseline", "--db", url)
    assert res.exit_code == 0, res.output
    assert ebtl("note", "alt_goal-none-s0", "--db", url).stdout.strip() == "the baseline"
    assert ebtl("note", "alt_goal-none-s0", "--clear", "--db", url).exit_code == 0
    assert "has no note" in ebtl("note", "alt_goal-none-s0", "--db", url).stdout


@pytest.mark.parametrize("args, message", [
    (["tag", "alt_goal-none-s0", "novalue"], "is not key=value"),
    (["tag", "alt_goal-none-s0", "k="], "non-empty value"),
    (["tag", "alt_goal-none-s0", "a=1", "a=2"], "given twice"),
    (["tag", "alt_goal-none-s0", "--remove", "nosuch"], "has no tag 'nosuch'"),
    (["tag", "tt", "--remove", "ownr"], "did you mean 'owner'"),
    (["tag", "tt", "owner=x", "--remove", "owner"], "both set and removed"),
    (["tag", "alt_goal-none", "k=v"], "did you mean 'alt_goal-none-s0'"),
    (["note", "tt", " "], "needs some text"),
    (["note", "tt", "x", "--clear"], "not both"),
    (["list", "runs", "--tag", "=v"], "non-empty key"),
    (["export", "runs", "--tag", "a\tb=1", "--out", "x.csv"], "control characters"),
])
def test_tag_mistakes_are_one_line_and_change_nothing(db, args, message):
    before = ebtl("list", "runs", "--columns", "name,tags,note", "--format", "json", "--db", db["url"]).stdout
    res = ebtl(*args, "--db", db["url"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], res.output
    assert ebtl("list", "runs", "--columns", "name,tags,note", "--format", "json", "--db", db["url"]).stdout == before


def test_a_bad_note_or_tag_at_start_creates_no_database(tmp_path):
    url = f"sqlite:///{tmp_path / 'none.db'}"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--note", "", "--db", url)
    assert res.exit_code == 1 and res.output.startswith("error: --note")
    res = ebtl("teacher", "train", TEACHER, *TINY, "--tag", "k", "--db", url)
    assert res.exit_code == 1 and "not key=value" in res.output
    res = ebtl("tag", "1", "k=v", "--db", url)
    assert res.exit_code == 1 and "no database at" in res.output
    assert not (tmp_path / "none.db").exists()


def test_list_runs_columns_of_recipe_keys_tags_and_results(db):
    url = db["url"]
    res = ebtl("list", "runs", "--columns", "name,method,seed,ppo.lr,transfer.ebtl.q,auc,final_return,tag:owner",
               "--format", "json", "--db", url)
    assert res.exit_code == 0, res.output
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert list(rows["tt"]) == ["name", "method", "seed", "ppo.lr", "transfer.ebtl.q", "auc", "final_return", "tag:owner"]
    assert rows["tt"]["ppo.lr"] == 0.0005 and rows["tt"]["transfer.ebtl.q"] is None
    assert rows["alt_goal-ebtl-s0"]["transfer.ebtl.q"] == 0.2 and rows["alt_goal-ebtl-s0"]["tag:owner"] == "you"
    # the results are report compare --per-run's
    per_run = json.loads(ebtl("report", "compare", "--per-run", "--format", "json", "--db", url).stdout)
    for r in per_run:
        assert rows[r["name"]]["auc"] == pytest.approx(r["auc"]) and rows[r["name"]]["final_return"] == pytest.approx(r["final_return"])
    res = ebtl("list", "runs", "--columns", "name, transfer.method ,guided_fraction,tags", "--db", url)
    assert res.exit_code == 0, res.output
    header = res.output.splitlines()[1].split()
    assert header == ["name", "transfer.method", "guided_fraction", "tags"]
    res = ebtl("list", "runs", "--columns", "name,ppo.lr", "--format", "csv", "--kind", "teacher", "--db", url)
    assert res.stdout.splitlines() == ["name,ppo.lr", "tt,0.0005"]


@pytest.mark.parametrize("columns, message", [
    ("name,ppo.lrr", "no column 'ppo.lrr' (did you mean 'ppo.lr'?)"),
    ("name,aucc", "did you mean 'auc'"),
    ("name,tag:ownr", "did you mean 'tag:owner'"),
    (",", "no columns given"),
])
def test_unknown_columns_are_one_line_with_the_known_ones(db, columns, message):
    for args in (["list", "runs"], ["export", "runs", "--out", db["dir"] / "never.csv"]):
        res = ebtl(*args, "--columns", columns, "--db", db["url"])
        lines = res.output.strip().splitlines()
        assert res.exit_code == 1 and len(lines) == 1 and message in lines[0], res.output
    assert "final_return" in lines[0] or columns == ","
    assert not (db["dir"] / "never.csv").exists()


def test_report_compare_and_export_filter_by_tag(db, tmp_path):
    url = db["url"]
    res = ebtl("report", "compare", "--per-run", "--tag", "owner=you", "--format", "json", "--db", url)
    assert res.exit_code == 0, res.output
    assert [r["name"] for r in json.loads(res.stdout)] == ["alt_goal-ebtl-s0"]
    res = ebtl("report", "compare", "--tag", "owner=nobody", "--db", url)
    assert res.exit_code == 1 and res.output.startswith("error: ")
    res = ebtl("report", "compare", "--per-run", "--run", "alt_goal-none-s0", "--run", "alt_goal-ebtl-s0",
               "--tag", "owner", "--format", "json", "--db", url)
    assert [r["name"] for r in json.loads(res.stdout)] == ["alt_goal-ebtl-s0"]
    out = tmp_path / "runs.csv"
    res = ebtl("export", "runs", "--tag", "owner", "--columns", "name,ppo.lr,auc,tag:owner", "--out", out, "--db", url)
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out)
    assert list(df.columns) == ["name", "ppo.lr", "auc", "tag:owner"] and list(df["tag:owner"]) == ["me", "you"]
    res = ebtl("export", "evaluations", "--tag", "owner=you", "--out", tmp_path / "e.csv", "--db", url)
    assert res.exit_code == 0 and set(pd.read_csv(tmp_path / "e.csv")["run"]) == {"alt_goal-ebtl-s0"}
    res = ebtl("export", "runs", "--recipe-columns", "--out", tmp_path / "all.csv", "--db", url)
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "all.csv")
    with Store.open(url, readonly=True) as store:
        stored = list(store.list_runs().columns)
    assert list(df.columns[:len(stored)]) == stored and df.columns[len(stored)] == "tags"
    assert {"ppo.lr", "transfer.ebtl.q", "energy.m_in"} <= set(df.columns)
    res = ebtl("export", "steps", "--recipe-columns", "--out", tmp_path / "s.csv", "--db", url)
    assert res.exit_code == 1 and "for `ebtl export runs`" in res.output


def test_list_runs_without_columns_imports_no_analysis(db):
    """The default listing stays the light path: no recipe parsing, no metrics, no pandas, no torch."""
    import subprocess
    import sys
    code = ("import sys; from ebtl_cli.main import app; from typer.testing import CliRunner; "
            f"r = CliRunner().invoke(app, ['list', 'runs', '--tag', 'owner', '--db', {db['url']!r}]); "
            "assert r.exit_code == 0, r.output; "
            "print(sorted(m for m in ('torch', 'pandas', 'yaml', 'ebtl_core.analysis.columns', 'ebtl_core.analysis.config') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "torch" not in out.stdout and "ebtl_core.analysis" not in out.stdout
