"""Studies end to end through the CLI: plan, run, rerun (nothing trained), a changed setting (only
the new runs), a killed study resumed (each run once), two concurrent studies (no failure)."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store, StoreError
from _pg import BACKENDS, backend_url

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


def write_study(path: Path, name="tiny", eval_every=256, methods=("none", "ebtl"), seeds=(0, 1), q=(0.2,)) -> Path:
    path.write_text(f"""
name: {name}
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'}, seed: 0,
          set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256}}}}
set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: {eval_every}}}
grids:
  - {{transfer.method: [{', '.join(m for m in methods if m != 'ebtl')}], seed: [{', '.join(map(str, seeds))}]}}
  - {{transfer.method: [ebtl], transfer.ebtl.q: [{', '.join(map(str, q))}], seed: [{', '.join(map(str, seeds))}]}}
""")
    return path


def runs_of(db):
    with Store.open(db, readonly=True) as store:
        return store.list_runs()


@pytest.fixture()
def env(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    return tmp_path


def test_a_study_runs_reruns_for_free_and_changes_make_only_new_runs(env):
    db = f"sqlite:///{env / 's.db'}"
    study = write_study(env / "tiny.yaml")
    res = ebtl("study", "run", study, "--dry-run", "--db", db)
    assert res.exit_code == 0, res.output
    assert "5 runs (1 teacher)" in res.output and "0 finished" in res.output
    assert not (env / "s.db").exists()                                 # a dry run writes nothing

    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    first = runs_of(db)
    assert len(first) == 5 and (first["status"] == "finished").all()
    assert set(first["name"]) == {"tiny/teacher", "tiny/none-s0", "tiny/none-s1", "tiny/ebtl-q0.2-s0", "tiny/ebtl-q0.2-s1"}

    res = ebtl("study", "run", study, "--db", db)                       # rerun: nothing to train
    assert res.exit_code == 0 and res.output.count("skip ") == 5 and "start " not in res.output
    assert len(runs_of(db)) == 5

    write_study(study, eval_every=128)                                  # one `set:` value changed
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    after = runs_of(db)
    assert len(after) == 9                                              # 4 new students, the teacher reused
    new = after[~after["id"].isin(first["id"])]
    assert sorted(new["name"]) == sorted(n + "#" + h[:8] for n, h in zip(new["name"].str.split("#").str[0], new["recipe_hash"]))
    old = after[after["id"].isin(first["id"])].set_index("id")
    assert (old["current_step"] == first.set_index("id")["current_step"]).all()   # old runs untouched

    res = ebtl("study", "status", study, "--format", "json", "--db", db)
    assert res.exit_code == 0
    assert {r["status"] for r in json.loads(res.output)} == {"finished"}


def _study_cmd(study, db, *extra):
    return [sys.executable, "-m", "ebtl_cli.main", "study", "run", str(study), "--db", db, *extra]


def test_a_killed_study_resumes_and_trains_every_run_exactly_once(env):
    db = f"sqlite:///{env / 'k.db'}"
    study = write_study(env / "kill.yaml", name="kill")
    proc = subprocess.Popen(_study_cmd(study, db), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "EBTL_ARTIFACTS": str(env / "art")})
    try:
        deadline = time.time() + 180
        while time.time() < deadline:   # kill it once a student is under way
            time.sleep(0.3)
            try:
                r = runs_of(db)
            except StoreError:   # not created or not migrated yet
                continue
            if (r["kind"] == "transfer").any() and (r["current_step"] > 0).any():
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    runs = runs_of(db)
    assert len(runs) == 5 and (runs["status"] == "finished").all() and runs["name"].is_unique
    with Store.open(db, readonly=True) as store:
        for rid in runs["id"]:
            steps = store.steps(int(rid), ["action"])
            assert len(steps) == 512 and not steps.duplicated(["global_step", "env_index"]).any()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:   # a zombie (exited, not yet reaped by init) counts as gone
        return f.read().rsplit(")", 1)[1].split()[0] != "Z"


def _workers_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to tell a zombie from a live worker")
@pytest.mark.parametrize("sig, group", [(signal.SIGTERM, False), (signal.SIGKILL, False), (signal.SIGINT, True)],
                         ids=["sigterm", "sigkill", "ctrl-c"])
def test_stopping_the_coordinator_stops_every_worker_at_a_checkpoint(env, sig, group):
    """`study run --jobs 2` stopped by a signal to its own process only (a scheduler's SIGTERM, `kill
    PID`, the OOM killer's SIGKILL) or by Ctrl-C (SIGINT to the terminal's process group): no worker
    goes on training; each stops its run at an update boundary with a checkpoint there (one stop
    request each: a second would stop it at once, unsaved), marked interrupted. SIGTERM and Ctrl-C
    also exit 130 with the message."""
    db = f"sqlite:///{env / 'sig.db'}"
    study = env / "sig.yaml"
    study.write_text(f"""
name: sig
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'}, seed: 0,
          set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256}}}}
set: {{train.steps: 2000000, train.eval_episodes: 2}}
grids: [{{transfer.method: [none], seed: [0, 1, 2]}}]
""")
    proc = subprocess.Popen(_study_cmd(study, db, "--jobs", "2"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "EBTL_ARTIFACTS": str(env / "art")}, start_new_session=True)
    workers: list[int] = []
    try:
        deadline = time.time() + 180
        while time.time() < deadline:   # both workers are training a student
            time.sleep(0.5)
            try:
                r = runs_of(db)
            except StoreError:
                continue
            students = r[r["kind"] == "transfer"]
            if len(students) == 2 and (students["current_step"] > 0).all():
                break
        workers = _workers_of(proc.pid)
        assert len(workers) == 2
        os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
        _, err = proc.communicate(timeout=150)
        deadline = time.time() + 150
        while any(_alive(w) for w in workers) and time.time() < deadline:
            time.sleep(0.5)
        assert not any(_alive(w) for w in workers), "a worker outlived its coordinator"
    finally:
        proc.kill()
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGKILL)
    if sig != signal.SIGKILL:
        assert proc.returncode == 130, err.decode()
        assert b"Traceback" not in err and b"interrupted: study sig stopped" in err
    students = runs_of(db)
    students = students[students["kind"] == "transfer"]
    assert len(students) == 2 and (students["status"] == "interrupted").all()   # no third run was started
    with Store.open(db, readonly=True) as store:
        for rid, step in zip(students["id"], students["current_step"]):
            ckpt = store.latest_checkpoint(int(rid))   # stopped at a boundary, saved there
            assert ckpt is not None and ckpt["step"] == step > 0, f"run {rid} stopped unsaved at step {step}"


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_concurrent_studies_on_one_database_share_the_work(env, backend):
    db = backend_url(backend, env / "c.db")
    db = db if "://" in db else f"sqlite:///{db}"
    study = write_study(env / "conc.yaml", name="conc", seeds=(0, 1, 2))
    envs = {**os.environ, "EBTL_ARTIFACTS": str(env / "art")}
    procs = [subprocess.Popen(_study_cmd(study, db), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=envs)
             for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, out + err
    runs = runs_of(db)
    assert len(runs) == 7 and (runs["status"] == "finished").all() and runs["name"].is_unique
    started = sum(o.count("start ") for o, _ in outs)
    assert started == 7                                                 # every run trained once, by one of them


def test_bad_study_files_get_one_line_errors(env):
    bad = env / "bad.yaml"
    bad.write_text("name: x\nrecipe: nope.yaml\n")
    res = ebtl("study", "run", bad, "--dry-run", "--db", f"sqlite:///{env / 'b.db'}")
    assert res.exit_code == 1 and "recipe file not found" in res.output
    bad.write_text(f"name: x\nrecipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}\ngrids: [{{transfer.ebtl.q: [3]}}]\n")
    res = ebtl("study", "run", bad, "--dry-run", "--db", f"sqlite:///{env / 'b.db'}")
    assert res.exit_code == 1 and "transfer.ebtl.q" in res.output
    bad.write_text("name: x\nrecipe: r.yaml\nbogus: 1\n")
    res = ebtl("study", "run", bad, "--db", f"sqlite:///{env / 'b.db'}")
    assert res.exit_code == 1 and "bogus" in res.output


def test_report_compare_of_a_study_keeps_every_configuration_apart(env):
    db = f"sqlite:///{env / 'g.db'}"
    study = env / "grid.yaml"
    study.write_text(f"""
name: grid
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'}, set: {{train.steps: 256, train.eval_episodes: 2}}}}
set: {{train.steps: 256, train.eval_episodes: 2, train.eval_every: 128}}
grids:
  - {{transfer.method: [none], seed: [0, 1]}}
  - {{transfer.method: [ebtl], transfer.ebtl.q: [0.2, 0.5], transfer.ebtl.decay_fraction: [0.25, 0.5], seed: [0, 1]}}
""")
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    res = ebtl("report", "compare", "--study", study, "--format", "json", "--db", db)
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert len(rows) == 5 and all(r["seeds"] == 2 for r in rows)         # never pooled, seed counts shown
    ebtl_rows = {(r["q"], r["decay_fraction"]) for r in rows if r["method"] == "ebtl"}
    assert ebtl_rows == {(0.2, 0.25), (0.2, 0.5), (0.5, 0.25), (0.5, 0.5)}
    # the run filters narrow a study's runs (they were once ignored beside --study)
    res = ebtl("report", "compare", "--study", study, "--run", "grid/none-s0", "--run", "grid/none-s1",
               "--format", "json", "--db", db)
    assert res.exit_code == 0, res.output
    assert [(r["method"], r["seeds"]) for r in json.loads(res.stdout)] == [("none", 2)]
    res = ebtl("report", "compare", "--study", study, "--env", "overcooked", "--db", db)
    assert res.exit_code == 1 and "none of study" in res.output and len(res.output.strip().splitlines()) == 1
    # --study repeats: every study's runs, a run two studies share once (it was the last study alone)
    part = env / "part.yaml"
    part.write_text(study.read_text().replace("name: grid", "name: part").split("  - {transfer.method: [ebtl]")[0])
    res = ebtl("report", "compare", "--study", part, "--format", "json", "--db", db)
    assert res.exit_code == 0 and [r["method"] for r in json.loads(res.stdout)] == ["none"], res.output
    res = ebtl("report", "compare", "--study", study, "--study", part, "--format", "json", "--db", db)
    assert res.exit_code == 0 and len(json.loads(res.stdout)) == 5 and all(r["seeds"] == 2 for r in json.loads(res.stdout))
    # a group whose runs reached different budgets is refused in one line
    with Store.open(db) as store:
        a, b = store.get_run("grid/ebtl-q0.2-d0.25-s0"), store.get_run("grid/ebtl-q0.2-d0.25-s1")
        store.update_run(b["id"], current_step=128)
    res = ebtl("report", "compare", "--run", a["name"], "--run", b["name"], "--db", db)
    assert res.exit_code == 1 and "different budgets" in res.output and len(res.output.strip().splitlines()) == 1


def test_paired_keys_with_one_value_are_named_once():
    from ebtl_core.studies import _label
    axes = {"transfer.method": "none", "arch": {"model.arch": "towers", "teacher.model.arch": "towers"}, "seed": 0}
    assert _label(axes) == "none-archtowers-s0"
    assert _label({"m": {"energy.m_in": 10, "energy.m_out": 15}}) == "m_in10-m_out15"


def test_population_trains_the_runs_that_differ_only_in_seed_together(env):
    """--population 3 over seeds 0-2: each configuration's three new runs train as one population
    (their stored recipes say so; identity is unchanged), a rerun trains nothing, and the same study
    without populations finds every run already there."""
    db = f"sqlite:///{env / 'p.db'}"
    study = write_study(env / "pop.yaml", name="pop", seeds=(0, 1, 2))
    res = ebtl("study", "run", study, "--population", "3", "--db", db)
    assert res.exit_code == 0, res.output
    assert res.output.count("new, in a population") == 6, res.output      # none x 3 and ebtl x 3
    import yaml
    with Store.open(db, readonly=True) as store:
        runs = store.list_runs()
        students = runs[runs["kind"] == "transfer"]
        assert len(students) == 6 and set(students["status"]) == {"finished"}
        pops = {yaml.safe_load(store.get_run(int(i))["recipe_text"])["train"]["population"] for i in students["id"]}
        assert pops == {3}
        teacher = runs[runs["kind"] == "teacher"].iloc[0]
        assert yaml.safe_load(store.get_run(int(teacher["id"]))["recipe_text"])["train"]["population"] == 1
    res = ebtl("study", "run", study, "--population", "3", "--db", db)
    assert res.exit_code == 0 and "start" not in res.output, res.output
    res = ebtl("study", "run", study, "--db", db)                          # identity does not include P
    assert res.exit_code == 0 and "start" not in res.output, res.output
    assert len(runs_of(db)) == 7
    res = ebtl("study", "run", study, "--population", "2", "--executor", "ray", "--db", db)
    assert res.exit_code != 0 and "local executor only" in res.output


def test_status_hashes_each_planned_recipe_once(env, monkeypatch):
    """The progress display polls `status` every 2 s: each item's recipe hash (a YAML dump, ~0.1 s an
    item) is computed once per study, not per poll, and the answer is the same."""
    from ebtl_core.recipe import Recipe
    from ebtl_core.studies import load_study, status
    calls = []
    real = Recipe.hash
    monkeypatch.setattr(Recipe, "hash", lambda self: calls.append(1) or real(self))
    study = load_study(write_study(env / "s.yaml"))
    with Store.open(f"sqlite:///{env / 's.db'}") as store:
        teacher = study.teachers[0].resolve()
        rid = store.create_run(kind="teacher", name="t", env="minigrid-alt_goal-source", seed=0,
                               recipe_text=teacher.to_yaml(), recipe_hash=real(teacher), total_steps=512)
        store.set_status(rid, "finished")
        first = status(study, store)
        assert len(calls) == len(study.items)          # the teacher's, and each student's with its teacher
        assert sum(r["status"] == "finished" for r in first) == 1 and all(r["status"] == "planned" for r in first[1:])
        calls.clear()
        assert status(study, store) == first and calls == []


def test_teachers_that_resolve_alike_are_one_planned_run(env):
    """A grid without teacher.* axes plans the study's teacher as `teacher`, a grid with teacher.seed [0]
    as `teacher-ts0`: with the teacher recipe's seed 0 they are one run, planned once."""
    from ebtl_core.studies import load_study
    path = env / "t.yaml"
    path.write_text(f"""
name: tt
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'}}}
grids:
  - {{transfer.method: [none], seed: [0]}}
  - {{transfer.method: [ebtl], teacher.seed: [0], seed: [0]}}
  - {{transfer.method: [ebtl], teacher.seed: [1], seed: [1]}}
""")
    study = load_study(path)
    assert [t.name for t in study.teachers] == ["tt/teacher", "tt/teacher-ts1"]
    students = {i.name: i.teacher.name for i in study.items if i.kind == "transfer"}
    assert students == {"tt/none-s0": "tt/teacher", "tt/ebtl-ts0-s0": "tt/teacher", "tt/ebtl-ts1-s1": "tt/teacher-ts1"}


def test_study_status_and_compare_validate_recipes_without_torch(env):
    """`study status` and `report compare --study` validate every planned recipe (the method and env
    sections are pydantic models in torch-free modules): neither imports torch. A test of imports, not
    of time (docs/architecture.md has the measured time)."""
    from ebtl_core.studies import load_study
    study_path = write_study(env / "tiny.yaml")
    db = env / "s.db"
    teacher = next(i for i in load_study(study_path).items if i.kind == "teacher")
    with Store.open(str(db)) as store:   # the teacher as if trained: one run of the study is found
        run = store.create_run(kind="teacher", name=teacher.name, env="minigrid-alt_goal-source", seed=0,
                               recipe_text="{}", recipe_hash=teacher.recipe_hash(None), total_steps=512)
        store.set_status(run, "finished")

    def imports(*args):
        out = subprocess.run([sys.executable, "-X", "importtime", "-m", "ebtl_cli.main", *map(str, args)],
                             capture_output=True, text=True, timeout=120, cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        return out, {line.split("|")[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}

    out, names = imports("study", "status", study_path, "--db", db)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "study tiny: 4 planned, 1 finished" in out.stdout
    assert "torch" not in names and not any(n.startswith("torch.") for n in names)
    out, names = imports("report", "compare", "--study", study_path, "--db", db)
    assert "no finished transfer runs" in out.stdout + out.stderr
    assert "torch" not in names


def test_a_students_hash_with_its_teacher_run_is_the_fully_resolved_recipes():
    """Item.recipe_hash(tid) sets transfer.teacher on the recipe validated without it; it must be the
    hash of the recipe read and validated again with the override (run identity)."""
    from ebtl_core.studies import load_study
    for name in ("alt_goal_main", "locked_room_q", "overcooked/simple_recipe_1to3"):
        study = load_study(name)
        for item in [i for i in study.items if i.kind == "transfer"][:12]:
            for tid in (7, 123):
                assert item.recipe_hash(tid) == item.resolve(tid).hash(), (name, item.name, tid)
                assert item.resolve(tid).transfer.teacher == str(tid)


def test_the_rebuild_script_covers_every_committed_report_with_studies_that_exist():
    """studies/rebuild_reports.sh rebuilds each page under docs/report/ from its studies: none left out,
    none named that is not shipped."""
    import re
    root = Path(__file__).resolve().parents[1]
    text = (root / "studies/rebuild_reports.sh").read_text()
    pages = dict(m.groups() for m in re.finditer(r'^\s+"([^":]+):([^"]+)"$', text, re.M))
    committed = {str(p.parent.relative_to(root / "docs/report")) for p in (root / "docs/report").rglob("report.md")}
    overcooked = (root / "studies/overcooked/rebuild_reports.sh").read_text()   # issue 25's pages: their own script
    names = {}
    for name, value in re.findall(r'^([A-Z]+)="?([^"\n]+)"?$', overcooked, re.M):   # its S=..., QUARTER="$S/..."
        for known, v in names.items():
            value = value.replace(f"${known}", v)
        names[name] = value
    for name in ("QUARTER", "S"):   # the longer name first
        overcooked = overcooked.replace(f"${name}", names[name])
    oc_pages = dict(m.groups() for m in re.finditer(r'^\s+"([^":]+):([^"]+)"$', overcooked, re.M))
    assert set(pages) | set(oc_pages) >= committed, committed - set(pages) - set(oc_pages)
    for files in [*pages.values(), *oc_pages.values()]:   # study files, then any `report paper` flags
        assert all((root / f).is_file() or f in ("--pool-teacher-seeds",) for f in files.split()), files


def test_every_shipped_study_is_listed_in_docs_studies():
    """docs/studies.md's table names every study file (the six full-horizon Overcooked setups by their
    pattern row), so a user finds what each one measures and costs."""
    import re
    root = Path(__file__).resolve().parents[1]
    text = (root / "docs/studies.md").read_text()
    full = re.compile(r"studies/overcooked/(simple|ring)_(recipe_1to3|recipe_2to3|layout_2to2)\.yaml")
    missing = [str(p.relative_to(root)) for p in sorted((root / "studies").rglob("*.yaml"))
               if f"`{p.relative_to(root)}`" not in text and not full.fullmatch(str(p.relative_to(root)))]
    assert not missing, f"not in docs/studies.md: {missing}"
    assert "`studies/overcooked/<layout>_<setup>.yaml`" in text
