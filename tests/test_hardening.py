"""Bad input and hostile files get one line, never a traceback, a hang or a destroyed file: regression
tests for the defects found by trying to break ebtl (outputs that are not regular files, copied
databases sharing artifacts, unbounded YAML and study grids, reproduce after a stop, reports that are
not atomic, integers past 64 bits, and smaller ones)."""
import errno
import os
import shutil
import signal
import time
from pathlib import Path

import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
MG = ROOT / "recipes/minigrid/alt_goal"
TEACHER = str(MG / "teacher.yaml")
TRANSFER = str(MG / "transfer.yaml")
TINY = tiny(eval_episodes=2, checkpoint_every=256)
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(res, *words):
    """A refusal: exit 1, `error: ...` naming ``words``, no traceback."""
    assert res.exit_code == 1, res.output
    assert "Traceback" not in res.output and res.exception is None or isinstance(res.exception, SystemExit), res.output
    assert "error:" in res.output, res.output
    for w in words:
        assert w in res.output, (w, res.output)


STUDY = """name: <i>hard
recipe: {teacher}
set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256, train.checkpoint_every: 256,
       energy.ood_episodes: 4}}
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A database with one finished tiny teacher, trained by a study whose name holds HTML."""
    d = tmp_path_factory.mktemp("hard")
    study = d / "hard.yaml"
    study.write_text(STUDY.format(teacher=TEACHER))
    url = f"sqlite:///{d / 'h.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "art"))
        res = ebtl("study", "run", study, "--db", url)
        assert res.exit_code == 0, res.output
        yield d, url, study


# ---------------------------------------------------------------- 1. outputs that are not regular files

def test_export_force_never_replaces_a_fifo(trained, tmp_path):
    _, db, _ = trained
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    res = ebtl("export", "runs", "--out", fifo, "--force", "--db", db)
    one_line_error(res, "FIFO", "not a regular file")
    assert fifo.is_fifo()
    assert [p.name for p in tmp_path.iterdir()] == ["pipe.csv"]   # no temporary file left either


def test_report_plot_refuses_a_fifo_a_directory_and_an_unknown_suffix(trained, tmp_path):
    _, db, _ = trained
    fifo = tmp_path / "curves.png"
    os.mkfifo(fifo)
    one_line_error(ebtl("report", "plot", "--out", fifo, "--db", db), "FIFO")
    assert fifo.is_fifo()
    one_line_error(ebtl("report", "plot", "--out", tmp_path, "--db", db), "is a directory")
    one_line_error(ebtl("report", "plot", "--out", tmp_path / "curves.xyz", "--db", db), "'.xyz'", "curves.png")
    res = ebtl("report", "plot", "--out", tmp_path / "curves.svg", "--db", db)   # another format matplotlib writes
    assert res.exit_code == 0, res.output
    assert (tmp_path / "curves.svg").read_text().lstrip().startswith("<?xml")
    assert not list(tmp_path.glob(".*.tmp"))


def test_report_paper_out_an_existing_file_or_a_foreign_directory_is_one_line(trained, tmp_path):
    _, db, study = trained
    file = tmp_path / "notes.txt"
    file.write_text("mine")
    one_line_error(ebtl("report", "paper", study, "--out", file, "--db", db), "not a directory")
    assert file.read_text() == "mine"
    mine = tmp_path / "work"
    mine.mkdir()
    (mine / "thesis.tex").write_text("mine")
    one_line_error(ebtl("report", "paper", study, "--out", mine, "--db", db), "thesis.tex", "new or empty directory")
    assert (mine / "thesis.tex").read_text() == "mine"
    one_line_error(ebtl("report", "teachers", "--study", study, "--out", file, "--db", db), "not a directory")


# ---------------------------------------------------------------- 2. a copied database

def test_a_copied_database_gets_its_own_id_and_artifacts_and_neither_damages_the_other(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--name", "T", "--db", a)
    assert res.exit_code == 0, res.output
    shutil.copy(a, b)    # `cp a.db b.db`: the same database id inside
    # both train a run 2 with checkpoints at the same steps: one folder would hold both runs' files
    res = ebtl("transfer", TRANSFER, "--method", "none", *TINY, "--seed", "1", "--name", "S", "--db", b)
    assert res.exit_code == 0, res.output
    assert "is a copy of" in res.output and "an id of its own" in res.output and res.output.count("\n") < 40
    res = ebtl("transfer", TRANSFER, "--method", "none", *TINY, "--seed", "2", "--name", "S", "--db", a)
    assert res.exit_code == 0, res.output and "is a copy of" not in res.output
    ids = []
    for db in (a, b):
        with Store.open(f"sqlite:///{db}") as store:
            ids.append(store.database_id)
            for run in ("T", "S"):
                rows = store.checkpoints(store.get_run(run)["id"])
                assert len(rows)
                for row in rows.to_dict("records"):
                    path = store.verify_checkpoint(row)      # every file there and as recorded
                    assert str(store.artifacts_dir) in str(path)
    assert ids[0] != ids[1]
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "T", *TINY, "--db", b)   # the linked teacher loads
    assert res.exit_code == 0, res.output and "is a copy of" not in res.output


# ---------------------------------------------------------------- 3. unbounded inputs

def _alias_bomb(path: Path, extends: str) -> Path:
    lines = ["kind: teacher", f"extends: {extends}", 'a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    lines.append("train: {steps: *a8}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path):
    bomb = _alias_bomb(tmp_path / "bomb.yaml", TEACHER)
    assert bomb.stat().st_size < 1024
    t0 = time.monotonic()
    res = ebtl("teacher", "train", bomb, "--db", tmp_path / "x.db")
    one_line_error(res, "aliases", "100,000")
    assert time.monotonic() - t0 < 30 and not (tmp_path / "x.db").exists()   # (the defect: minutes, 2.2 GB)


def test_a_validation_error_prints_a_bounded_value(tmp_path):
    big = "[" + ",".join(["1"] * 20000) + "]"
    res = ebtl("teacher", "train", TEACHER, "--set", f"train.steps={big}", "--db", tmp_path / "x.db")
    one_line_error(res, "train.steps")
    assert len(res.output) < 600, res.output


def test_a_recipe_file_past_the_size_limit_is_refused(tmp_path):
    from ebtl_core.recipe import MAX_YAML_BYTES
    huge = tmp_path / "huge.yaml"
    huge.write_text("kind: teacher\n" + "# padding\n" * (MAX_YAML_BYTES // 10 + 1))
    one_line_error(ebtl("teacher", "train", huge, "--db", tmp_path / "x.db"), "too large", f"{MAX_YAML_BYTES:,}")


def test_a_study_past_the_run_limit_is_refused_before_it_is_expanded(tmp_path, monkeypatch):
    seeds = ", ".join(map(str, range(10_000)))
    study = tmp_path / "huge.yaml"
    study.write_text(f"name: huge\nrecipe: {TRANSFER}\ngrids:\n  - {{transfer.method: [none], seed: [{seeds}], "
                     f"train.eval_every: [{', '.join(str(1000 * i) for i in range(1, 1001))}]}}\n")
    t0 = time.monotonic()
    res = ebtl("study", "run", study, "--dry-run", "--db", tmp_path / "x.db")
    one_line_error(res, "10,000,000 runs", "2,000", "EBTL_MAX_STUDY_RUNS")
    assert time.monotonic() - t0 < 30
    monkeypatch.setenv("EBTL_MAX_STUDY_RUNS", "ten")
    one_line_error(ebtl("study", "run", study, "--dry-run"), "EBTL_MAX_STUDY_RUNS='ten'")


def test_a_study_of_a_few_thousand_runs_plans_in_seconds_with_progress(tmp_path, monkeypatch):
    import ebtl_cli.study as study_cli
    study = tmp_path / "wide.yaml"
    study.write_text(f"name: wide\nrecipe: {TRANSFER}\ngrids:\n  - {{transfer.method: [none], seed: [{', '.join(map(str, range(20)))}], "
                     f"train.eval_every: [{', '.join(str(1000 * i) for i in range(1, 51))}]}}\n")
    clock = iter(range(0, 10 ** 6, 3))    # every look at the clock is 3 s later: a progress line each time
    monkeypatch.setattr(study_cli.time, "monotonic", lambda: float(next(clock)))
    t0 = time.perf_counter()
    res = ebtl("study", "run", study, "--dry-run", "--db", tmp_path / "x.db")
    assert res.exit_code == 0, res.output
    assert "planning: 1,000/1,000 runs validated" in res.output and "study wide: 1000 runs" in res.output
    assert time.perf_counter() - t0 < 60


# ---------------------------------------------------------------- 4. reproduce after a stop

def test_reproduce_of_a_stopped_and_resumed_run_is_identical_and_names_the_stop(tmp_path, monkeypatch):
    from ebtl_core import runner as runner_mod
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = tmp_path / "r.db"
    steps = ["--steps", "768", "--set", "train.eval_episodes=2", "--set", "train.eval_every=256",
             "--set", "train.checkpoint_every=512"]
    after = runner_mod.Runner.after_update

    def stop_at_384(self, batch, stats):   # a SIGTERM arriving during the update that ends at step 384
        after(self, batch, stats)
        if self.step == 384:
            signal.raise_signal(signal.SIGTERM)
    with monkeypatch.context() as mp:
        mp.setattr(runner_mod.Runner, "after_update", stop_at_384)
        res = ebtl("teacher", "train", TEACHER, *steps, "--set", "ppo.batch_size=128", "--set", "ppo.minibatch_size=64",
                   "--name", "T", "--db", db)
    assert res.exit_code == 130, res.output
    with Store.open(f"sqlite:///{db}", readonly=True) as store:
        assert "stopped by SIGTERM" in store.get_run("T")["error"]
    res = ebtl("resume", "T", "--db", db)
    assert res.exit_code == 0, res.output
    res = ebtl("reproduce", "T", "--db", db)
    assert res.exit_code == 0, res.output
    assert "reproduced: all" in res.output and "identical" in res.output
    assert "extra stop checkpoint at step 384" in res.output and "differs" not in res.output


# ---------------------------------------------------------------- 5. report paper is atomic

def test_report_paper_swaps_its_directory_whole_and_says_one_line_on_a_full_disk(trained, tmp_path, monkeypatch):
    import ebtl_core.analysis.paper as paper
    _, db, study = trained
    out = tmp_path / "report"
    res = ebtl("report", "paper", study, "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert Path("index.html") in before and Path("report.md") in before
    md = (out / "report.md").read_text()
    assert "<i>hard" not in md and "&lt;i&gt;hard" in md           # names are text, not HTML, in report.md too
    real = paper.write_report

    def full_disk(sections, where, *a, **k):
        real(sections, where, *a, **k)
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(paper, "write_report", full_disk)
    res = ebtl("report", "paper", study, "--out", out, "--db", db)
    one_line_error(res, "no space left", "unchanged")
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before

    def killed(sections, where, *a, **k):
        (Path(where) / "index.html").write_text("half")
        raise KeyboardInterrupt
    monkeypatch.setattr(paper, "write_report", killed)
    res = ebtl("report", "paper", study, "--out", out, "--db", db)
    assert res.exit_code != 0
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]       # no half-built directory beside it
    monkeypatch.setattr(paper, "write_report", real)
    res = ebtl("report", "paper", study, "--out", out, "--db", db)       # a report over a report: replaced
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


# ---------------------------------------------------------------- 6. tracebacks instead of one line

def test_files_that_are_not_utf8_are_one_line(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes("kind: teacher\nname: caf\xe9\n".encode("latin-1"))
    one_line_error(ebtl("teacher", "train", bad, "--db", tmp_path / "x.db"), "not UTF-8", "line 2")
    one_line_error(ebtl("study", "run", bad, "--dry-run", "--db", tmp_path / "x.db"), "not UTF-8")


def test_integers_past_64_bits_and_seeds_past_32_bits_are_one_line(trained, tmp_path):
    _, db, _ = trained
    huge = str(2 ** 64)
    one_line_error(ebtl("show", "run", huge, "--db", db), "no run")
    one_line_error(ebtl("resume", huge, "--db", db), "no run")
    one_line_error(ebtl("transfer", TRANSFER, "--teacher", huge, *TINY, "--db", db), "no run")
    for option in ("--steps", "--seed"):
        res = ebtl("teacher", "train", TEACHER, option, huge, "--db", tmp_path / "new.db")
        assert res.exit_code == 2 and "Traceback" not in res.output and option in res.output, res.output
    fresh = tmp_path / "fresh.db"
    res = ebtl("teacher", "train", TEACHER, "--seed", str(2 ** 32), "--db", fresh)
    assert res.exit_code == 2 and "--seed" in res.output, res.output
    one_line_error(ebtl("teacher", "train", TEACHER, "--set", f"seed={2 ** 32}", "--db", fresh), "seed")
    assert not fresh.exists()      # refused before any database is made: no failed run row


def test_a_full_disk_while_saving_a_checkpoint_is_one_line_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    art = tmp_path / "art"
    monkeypatch.setenv("EBTL_ARTIFACTS", str(art))
    real = Path.write_bytes

    def full(self, data):
        if self.suffix == ".tmp" and art in self.parents:
            with open(self, "wb") as f:
                f.write(data[:10])
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)
    monkeypatch.setattr(Path, "write_bytes", full)
    db = tmp_path / "f.db"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--name", "T", "--db", db)
    one_line_error(res, "cannot write checkpoint", "No space left on device", "ebtl resume 1")
    assert not list(art.rglob("*.tmp"))
    with Store.open(f"sqlite:///{db}", readonly=True) as store:
        assert store.get_run("T")["status"] == "failed"


# ---------------------------------------------------------------- 7. smaller ones

def test_an_empty_grids_list_is_refused(tmp_path):
    study = tmp_path / "empty.yaml"
    study.write_text(f"name: empty\nrecipe: {TRANSFER}\ngrids: []\n")
    one_line_error(ebtl("study", "run", study, "--dry-run", "--db", tmp_path / "x.db"), "grids", "no runs")


def test_a_key_given_twice_is_refused_naming_it_and_its_lines(tmp_path):
    recipe = tmp_path / "twice.yaml"
    recipe.write_text(f"extends: {TEACHER}\ntrain:\n  steps: 512\n  eval_every: 256\n  steps: 1024\n")
    one_line_error(ebtl("teacher", "train", recipe, "--db", tmp_path / "x.db"), "'steps'", "given twice", "lines 3 and 5")
    study = tmp_path / "twice_study.yaml"
    study.write_text(f"name: a\nrecipe: {TRANSFER}\nname: b\n")
    one_line_error(ebtl("study", "status", study, "--db", tmp_path / "x.db"), "'name'", "lines 1 and 3")
    merged = tmp_path / "merge.yaml"   # a merge key still overrides, as YAML says
    merged.write_text(f"extends: {TEACHER}\nbase: &b {{steps: 512, eval_every: 256}}\ntrain:\n  <<: *b\n  steps: 256\n")
    from ebtl_core.recipe import load_raw
    assert load_raw(merged)["train"]["steps"] == 256


def test_list_runs_method_is_validated(trained):
    _, db, _ = trained
    one_line_error(ebtl("list", "runs", "--method", "ebtll", "--db", db), "'ebtll' is not a method", "did you mean 'ebtl'")
    assert ebtl("list", "runs", "--method", "ebtl", "--db", db).exit_code == 0
    one_line_error(ebtl("export", "runs", "--method", "bogus", "--out", "x.csv", "--db", db), "'bogus' is not a method")


def test_bidirectional_controls_in_run_names_are_refused(tmp_path):
    res = ebtl("teacher", "train", TEACHER, *TINY, "--name", "teacher\u202egpj.exe", "--db", tmp_path / "x.db")
    one_line_error(res, "bidirectional", "U+202E")
    with Store.open("sqlite://") as store:
        with pytest.raises(Exception, match="bidirectional"):
            store.create_run(kind="teacher", name="a\u2066b", env="e", seed=0, recipe_text="x", recipe_hash="h",
                             total_steps=1)


def test_csv_export_neutralises_formula_cells(trained, tmp_path):
    import csv
    _, db, _ = trained
    with Store.open(db) as store:
        store.create_run(kind="teacher", name="=HYPERLINK(\"http://x\")", env="-e", seed=0, recipe_text="x",
                         recipe_hash="h", total_steps=1)
    out = tmp_path / "runs.csv"
    res = ebtl("export", "runs", "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(out.open()))
    row = next(r for r in rows if "HYPERLINK" in r["name"])
    assert row["name"] == "'=HYPERLINK(\"http://x\")" and row["env"] == "'-e"
    assert all(not r["name"].startswith(("=", "+", "-", "@")) for r in rows)
    assert next(r for r in rows if r["name"] == "<i>hard/run")["seed"] == "0"     # numbers untouched
    with Store.open(db) as store:
        store.delete_run("=HYPERLINK(\"http://x\")", force=True)


def test_a_write_command_on_a_read_only_database_says_read_only(trained, tmp_path, monkeypatch):
    _, db, _ = trained
    folder = Path(db.removeprefix("sqlite:///")).parent
    real = os.access

    def no_write(path, mode, *a, **k):   # as a user without write permission sees it (root sees none)
        if mode & os.W_OK and Path(path) in (folder, folder / "h.db"):
            return False
        return real(path, mode, *a, **k)
    monkeypatch.setattr(os, "access", no_write)
    res = ebtl("teacher", "train", TEACHER, *TINY, "--db", db)
    one_line_error(res, "read-only")
    assert "unable to open database file" not in res.output
    assert ebtl("list", "runs", "--db", db).exit_code == 0      # reading still works


def test_a_worker_whose_coordinator_died_says_so(tmp_path, monkeypatch):
    """`study work --parent PID`: once that process is gone the run stops with a checkpoint, and its
    error says why (not "interrupted by the user")."""
    import subprocess
    import sys
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    study = tmp_path / "w.yaml"
    study.write_text(f"name: w\nrecipe: {TEACHER}\nset: {{train.steps: 200000, train.eval_episodes: 2, "
                     f"train.eval_every: 100000, train.checkpoint_every: 100000}}\n")
    db = tmp_path / "w.db"
    pidfile = tmp_path / "worker.pid"
    # a coordinator that starts the worker, waits until its run trains, then dies (as if SIGKILLed)
    coordinator = f"""
import os, sqlite3, subprocess, sys, time
w = subprocess.Popen([sys.executable, "-m", "ebtl_cli.main", "study", "work", {str(study)!r}, "--db", {str(db)!r},
                      "--parent", str(os.getpid())], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
open({str(pidfile)!r}, "w").write(str(w.pid))
deadline = time.time() + 180
while time.time() < deadline:
    try:
        if sqlite3.connect({str(db)!r}).execute("select count(*) from runs where status = 'running'").fetchone()[0]:
            break
    except sqlite3.Error:
        pass
    time.sleep(0.2)
os._exit(0)
"""
    subprocess.run([sys.executable, "-c", coordinator], env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=240)
    pid = int(pidfile.read_text())
    deadline = time.monotonic() + 120
    from ebtl_core.store.liveness import pid_alive as _pid_alive  # a zombie (nobody reaps an orphan here) counts as gone
    while time.monotonic() < deadline:
        if not _pid_alive(pid):
            break
        time.sleep(0.5)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the orphaned worker did not stop")
    with Store.open(f"sqlite:///{db}", readonly=True) as store:
        run = store.get_run("w/run")
    assert run["status"] == "interrupted", run
    assert "coordinator" in run["error"] and "is gone" in run["error"] and "by the user" not in run["error"]


# Round 2 (inputs no test named yet): each fixed defect, through the CLI.

def test_a_recipe_or_study_through_a_symlink_loop_is_one_line(tmp_path):
    loop = tmp_path / "a.yaml"
    loop.symlink_to(tmp_path / "b.yaml")
    (tmp_path / "b.yaml").symlink_to(loop)
    db = tmp_path / "x.db"
    one_line_error(ebtl("teacher", "train", loop, "--db", db), "cannot follow", "a.yaml")
    study = tmp_path / "s.yaml"
    study.write_text("name: s\nrecipe: a.yaml\ngrids:\n  - {seed: [1]}\n")
    one_line_error(ebtl("study", "run", study, "--dry-run", "--db", db), "cannot follow", "a.yaml")
    assert not db.exists()


def test_a_huge_bad_tag_is_named_in_a_bounded_message(trained):
    _, url, _ = trained
    res = ebtl("tag", "1", "k=" + "v" * 100_000, "--db", url)
    one_line_error(res, "100000 characters long", "limit is 256")
    assert len(res.output) < 400


def test_artifacts_pointing_at_a_file_is_one_line_naming_it_and_leaves_no_run(tmp_path, monkeypatch):
    blocker = tmp_path / "art.txt"
    blocker.write_text("not a directory\n")
    monkeypatch.setenv("EBTL_ARTIFACTS", str(blocker))
    db = f"sqlite:///{tmp_path / 'x.db'}"
    one_line_error(ebtl("teacher", "train", TEACHER, *TINY, "--name", "t", "--db", db), "EBTL_ARTIFACTS", "not a directory")
    assert blocker.read_text() == "not a directory\n"
    res = ebtl("list", "runs", "--db", db)        # reading needs no artifacts
    assert "Traceback" not in res.output and " t " not in res.output
