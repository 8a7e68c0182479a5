"""End-to-end: what the CLI says to people (help, progress, summaries, hints, errors), on tiny budgets."""
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
TINY = tiny(eval_episodes=2)

runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("ebtl-ux")
    os.environ["EBTL_ARTIFACTS"] = str(d / "artifacts")
    url = f"sqlite:///{d / 'ux.db'}"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--set", "train.checkpoint_every=256", "--name", "ux-teacher-s0",
               "--db", url)
    assert res.exit_code == 0, res.output
    yield url
    os.environ.pop("EBTL_ARTIFACTS", None)


def test_list_methods_needs_no_recipe():
    res = ebtl("transfer", "--list-methods")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    names = [line.split()[0] for line in lines]
    # the paper's six in table order, then ebtl_auto (its order 6); a plugin another test defined may follow
    assert names[:7] == ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl", "ebtl_auto"]
    res = ebtl("transfer")   # without it a recipe is still required
    assert res.exit_code == 2 and "RECIPE" in res.output.upper()


@pytest.fixture(scope="module")
def student(db):
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "ux-teacher-s0", *TINY, "--name", "ux-ebtl", "--db", db)
    assert res.exit_code == 0, res.output
    return "ux-ebtl"


def _figures(monkeypatch):
    """The figures `report plot` saves, kept for a look at their panels and legends."""
    from ebtl_core.analysis import plots
    saved, real = [], plots._save
    monkeypatch.setattr(plots, "_save", lambda plt, fig, out: (saved.append(
        ([ax.get_ylabel() for ax in fig.axes], [t.get_text() for ax in fig.axes if ax.get_legend()
                                                for t in ax.get_legend().get_texts()])), real(plt, fig, out))[1])
    return saved


def test_report_plot_draws_teachers_success_and_guidance_with_a_labelled_band(db, student, tmp_path, monkeypatch):
    saved = _figures(monkeypatch)
    for args in (["--run", "ux-teacher-s0"], ["--run", "1"], ["--env", "minigrid-alt_goal-source"]):
        res = ebtl("report", "plot", *args, "--out", tmp_path / "t.png", "--db", db)
        assert res.exit_code == 0 and "Traceback" not in res.output, res.output
        assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
    ylabels, legend = saved[-1]
    assert "evaluation success rate" in ylabels and any(t.startswith("teacher") for t in legend)
    res = ebtl("report", "plot", "--env", "minigrid-alt_goal-target", "--out", tmp_path / "s.png", "--db", db)
    assert res.exit_code == 0, res.output
    ylabels, legend = saved[-1]
    assert ylabels[:3] == ["evaluation return", "evaluation success rate", "guided fraction (teacher acts)"]
    assert any(t.startswith("ebtl (q=") for t in legend)
    assert any(t.startswith("shaded: mean ± 1 std over seeds") for t in legend)   # the band says what it is
    res = ebtl("report", "plot", "--env", "no-such-env", "--out", tmp_path / "n.png", "--db", db)
    assert res.exit_code == 1 and "no finished runs match" in res.output


def test_training_progress_names_the_run_labels_its_times_and_explains_the_budget(db):
    res = ebtl("teacher", "train", TEACHER, "--steps", "500", "--set", "train.eval_episodes=2", "--set",
               "train.eval_every=256", "--name", "ux-budget", "--db", db)
    assert res.exit_code == 0, res.output
    progress = [line for line in res.stderr.splitlines() if line.startswith("ux-budget: step")]
    assert progress and all("elapsed " in line for line in progress), res.stderr
    assert progress[-1].startswith("ux-budget: step 512/512 ")   # the bar's total is where the run ends
    assert "512, not 500: the budget is rounded up to whole updates of ppo.batch_size = 256" in res.stdout
    # a finished teacher says where its results are and which transfer to run next
    assert f"results: {db.removeprefix('sqlite:///')}" in res.stdout
    assert "next: ebtl transfer minigrid/alt_goal/transfer --teacher ux-budget --db " in res.stdout


def test_transfer_progress_shows_the_guided_fraction_and_tau(db):
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "ux-teacher-s0", *TINY, "--name", "ux-guided", "--db", db)
    assert res.exit_code == 0, res.output
    progress = [line for line in res.stderr.splitlines() if line.startswith("ux-guided: step")]
    assert any("guided " in line and " tau " in line for line in progress), res.stderr
    assert "next: ebtl report compare --env minigrid-alt_goal-target" in res.stdout


def test_resume_says_its_checkpoint_and_counts_only_the_steps_it_trained(db, tmp_path):
    from ebtl_core.recipe import load_recipe
    from ebtl_core.runner import Runner
    from ebtl_core.runs import create_run
    from ebtl_core.store import Store
    recipe = load_recipe(TEACHER, ["train.steps=1536", "train.checkpoint_every=512", "train.eval_every=512",
                                   "train.eval_episodes=2"])

    def stop_at_768(progress):
        if progress.step == 768:
            raise KeyboardInterrupt   # as if the process died between two checkpoints

    with Store.open(db) as store:
        cut = create_run(store, recipe, name="ux-cut", recipe_path=None, command=None)
        with pytest.raises(KeyboardInterrupt):
            Runner(recipe, store, cut, tmp_path / "art", on_progress=stop_at_768).run()
    res = ebtl("resume", "ux-cut", "--db", db)
    assert res.exit_code == 0, res.output
    assert f"resuming run {cut} (ux-cut) from its checkpoint at step 512 of 1,536" in res.stderr
    assert "finished: resumed at step 512, trained 1,024 more steps to 1,536 in " in res.stdout


def _study(path: Path, name="ux", methods="[none]", seeds="[0, 1]", extra="") -> Path:
    path.write_text(f"""
name: {name}
recipe: {TRANSFER}
teacher: {{recipe: {TEACHER}, seed: 0, set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256}}}}
set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256{extra}}}
grids:
  - {{transfer.method: {methods}, seed: {seeds}}}
""")
    return path


def test_study_dry_run_lists_the_runs_and_counts_start_up_and_teachers_first(tmp_path):
    from ebtl_core.store import Store
    from ebtl_core.studies import PROCESS_START_S, RUN_START_S, load_study, plan, plan_summary
    study = _study(tmp_path / "s.yaml", seeds="[0, 1, 2, 3]")
    res = ebtl("study", "run", study, "--dry-run", "--jobs", "4", "--db", tmp_path / "none.db")
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0] == "planned runs (in training order)"
    assert [line.split()[0] for line in lines[2:7]] == ["ux/teacher", "ux/none-s0", "ux/none-s1", "ux/none-s2", "ux/none-s3"]
    assert all(line.split()[-1] == "ux/teacher" for line in lines[3:7])   # each waits for the teacher
    assert "s of start-up + " in res.stdout and "each teacher before its students" in res.stdout and "(assumed)" in res.stdout
    assert not (tmp_path / "none.db").exists()
    with Store.open("sqlite://") as store:
        s = load_study(study)
        rows = plan(s, store, 4)
        summary = plan_summary(s, store, 4, rows)
    teacher, students = rows[0]["seconds"], [r["seconds"] for r in rows[1:]]
    assert teacher > RUN_START_S and all(r["start_s"] == teacher for r in rows[1:])   # not before the teacher
    # four jobs train the four students at once, but only after the teacher, and every process starts first
    assert summary["estimate_s"] == pytest.approx(PROCESS_START_S + teacher + max(students))


def test_a_finished_study_says_where_its_results_are_and_what_next(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    study = _study(tmp_path / "s.yaml", seeds="[0]")
    db = tmp_path / "s.db"
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    assert f"results: {db}" in res.stdout
    assert f"next: ebtl report compare --study {study} --db {db}" in res.stdout


def test_study_progress_counts_claimed_runs_in_flight_and_keeps_its_line_whole(tmp_path, capsys):
    """A run a worker has claimed is 'created' until its env and nets are built: in flight, as `study
    status` counts it; piped, the line is one line however long."""
    from ebtl_cli.study import StudyProgress
    from ebtl_core import runs
    from ebtl_core.store import Store
    from ebtl_core.studies import load_study
    study = load_study(_study(tmp_path / "a-study-with-a-rather-long-name.yaml", name="a-study-with-a-rather-long-name",
                              seeds="[0]"))
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        teacher = study.items[0]
        runs.new_teacher(store, teacher.resolve(), name=teacher.name)   # created: claimed, not started yet
        with StudyProgress(study, store) as bar:
            bar.refresh()
    err = capsys.readouterr().err
    line = next(line for line in err.splitlines() if line.startswith("a-study-with-a-rather-long-name: "))
    assert "0/2 runs finished, 1 in flight" in line and line.endswith("a-study-with-a-rather-long-name/teacher 0"), err
    assert len(line) > 80


def test_study_progress_names_the_time_left_at_this_process_rate_after_a_minute(tmp_path):
    """A piped progress line (a log) says how long the rest takes at the rate this process has seen: nothing
    in its first minute or while no step was made."""
    from ebtl_cli.study import StudyProgress
    from ebtl_core.store import Store
    from ebtl_core.studies import load_study
    study = load_study(_study(tmp_path / "s.yaml", seeds="[0]"))
    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        bar = StudyProgress(study, store)
        bar.first = (1000.0, 0)
        assert bar._left(1030.0, 500) == "" and bar._left(1200.0, 0) == ""
        half = bar.total_steps // 2
        assert bar._left(1100.0, half) == f"; ~1m40s left at {half / 100:,.0f} env steps/s"


@pytest.mark.parametrize("args, message", [
    (["teacher", "train", TEACHER, "--set", "ppo.lrr=1"], "unknown key 'ppo.lrr' (did you mean 'ppo.lr'?)"),
    (["teacher", "train", TEACHER, "--set", "trian.steps=1"], "unknown key 'trian' (did you mean 'train'?)"),
    (["teacher", "train", TEACHER, "--set", "env.room_sise=5"], "unknown key 'env.room_sise' (did you mean 'env.room_size'?)"),
    (["transfer", TRANSFER, "--set", "transfer.ebtl.qq=0.5", "--teacher", "1"], "(did you mean 'transfer.ebtl.q'?)"),
    (["transfer", TRANSFER, "--set", "transfer.methd=ebtl", "--teacher", "1"], "(did you mean 'transfer.method'?)"),
    (["transfer", TRANSFER, "--set", "transfer.method=EBTL", "--teacher", "1"], "unknown method 'EBTL' (did you mean 'ebtl'"),
    (["transfer", TRANSFER, "--method", "EBTL", "--teacher", "1"], "not a method (did you mean 'ebtl'"),
    (["transfer", TRANSFER, "--teacher", "ux-teacher"], "no run 'ux-teacher' in "),
    (["transfer", TRANSFER, "--teacher", "ux-teacher"], "(did you mean 'ux-teacher-s0'?); see `ebtl list runs --kind teacher`"),
    (["show", "run", "ux-teacher"], "(did you mean 'ux-teacher-s0'?)"),
    (["resume", "ux-teacher"], "(did you mean 'ux-teacher-s0'?)"),
])
def test_mistakes_say_what_was_meant(db, args, message):
    res = ebtl(*args, "--db", db)
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1, res.output
    if "no run" in message:
        assert db.removeprefix("sqlite:///") in res.output   # the database it searched


def test_a_bad_extends_names_the_file_that_extends(tmp_path):
    child = tmp_path / "child.yaml"
    (tmp_path / "teacher.yaml").write_text(f"extends: {TEACHER}\n")
    child.write_text("extends: teacher.yml\n")
    res = ebtl("teacher", "train", child, "--db", tmp_path / "x.db")
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert f"{child}: `extends: teacher.yml`: no such file {tmp_path / 'teacher.yml'} (did you mean 'teacher.yaml'?)" in res.output
    assert not (tmp_path / "x.db").exists()


def test_a_study_typo_is_the_study_files_and_names_the_grid_cell(tmp_path):
    study = _study(tmp_path / "s.yaml", methods="[none]")
    study.write_text(study.read_text() + "  - {transfer.methd: [ebtl], seed: [0]}\n")
    res = ebtl("study", "run", study, "--dry-run", "--db", tmp_path / "x.db")
    assert res.exit_code == 1 and "Traceback" not in res.output
    line = res.output.strip()
    assert line.startswith(f"error: {study}: grid 2 (transfer.methd=ebtl, seed=0): unknown key 'transfer.methd' "
                           f"(did you mean 'transfer.method'?)"), line
    assert TRANSFER not in line   # not the recipe's mistake
    study.write_text(study.read_text().replace("\nset: {", "\nsett: {"))
    res = ebtl("study", "run", study, "--dry-run", "--db", tmp_path / "x.db")
    assert res.exit_code == 1 and "'sett'" in res.output and "(did you mean 'set'?)" in res.output


def test_a_transfer_that_cannot_start_creates_no_database(tmp_path):
    for args in (["--teacher", "some-teacher"], ["--method", "ebtl"]):
        res = ebtl("transfer", TRANSFER, *args, "--db", tmp_path / "new.db")
        assert res.exit_code == 1 and "Traceback" not in res.output, res.output
        assert not (tmp_path / "new.db").exists(), args
    assert "there is no database at" in ebtl("transfer", TRANSFER, "--teacher", "t", "--db", tmp_path / "new.db").output
    res = ebtl("teacher", "train", TRANSFER, "--db", tmp_path / "new.db")
    assert res.exit_code == 1 and "use `ebtl transfer`" in res.output and not (tmp_path / "new.db").exists()


def test_steps_alone_keeps_about_ten_evaluations_and_an_explicit_eval_every_wins(db):
    from ebtl_core.store import Store
    res = ebtl("teacher", "train", TEACHER, "--steps", "2560", "--set", "train.eval_episodes=2", "--name", "ux-evals", "--db", db)
    assert res.exit_code == 0, res.output
    res = ebtl("teacher", "train", TEACHER, "--steps", "2560", "--set", "train.eval_episodes=2", "--set",
               "train.eval_every=1280", "--name", "ux-evals-set", "--db", db)
    assert res.exit_code == 0, res.output
    with Store.open(db, readonly=True) as store:
        capped = store.evaluations(store.get_run("ux-evals")["id"])["step"].tolist()
        explicit = store.evaluations(store.get_run("ux-evals-set")["id"])["step"].tolist()
        assert "eval_every: 256" in store.get_run("ux-evals")["recipe_text"]   # part of the run's recipe
    assert capped == list(range(0, 2561, 256))   # the recipe's 10,000 capped at max(batch 256, 2560 // 10)
    assert explicit == [0, 1280, 2560]
    help_text = ebtl("transfer", "--help").output
    assert "caps" in help_text and "train.eval_every" in help_text


def test_report_compare_warns_of_few_seeds_filters_by_method_and_says_what_it_prints(db, student):
    res = ebtl("report", "compare", "--env", "minigrid-alt_goal-target", "--format", "json", "--db", db)
    assert res.exit_code == 0, res.output
    assert "warning: " in res.stderr and "fewer than 5 seeds" in res.stderr
    assert len([line for line in res.stderr.splitlines() if "fewer than 5 seeds" in line]) == 1   # one line
    res = ebtl("report", "compare", "--method", "none", "--db", db)
    assert res.exit_code == 1 and "no finished transfer runs match" in res.output   # only ebtl students here
    res = ebtl("report", "compare", "--method", "ebtl", "--per-run", "--format", "csv", "--db", db)
    assert res.exit_code == 0 and "warning:" not in res.output   # per run: no intervals to warn about
    assert {line.split(",")[3] for line in res.stdout.splitlines()[1:]} == {"ebtl"}
    res = ebtl("report", "compare", "--method", "EBTL", "--db", db)
    assert res.exit_code == 1 and "(did you mean 'ebtl'" in res.output
    help_text = " ".join(ebtl("report", "compare", "--help").output.split())
    assert "95%" in help_text and "mean and std" not in help_text and "--method" in help_text


def test_export_refuses_a_file_type_it_does_not_write(db, tmp_path):
    res = ebtl("export", "runs", "--out", tmp_path / "x.xlsx", "--db", db)
    assert res.exit_code == 1 and "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    assert "not '.xlsx' files; name it x.csv or x.parquet, or pass --format" in res.output
    assert not list(tmp_path.iterdir())   # nothing written
    res = ebtl("export", "runs", "--out", tmp_path / "x.xlsx", "--format", "csv", "--db", db)   # asked for: written
    assert res.exit_code == 0 and (tmp_path / "x.xlsx").read_text().startswith("id,")
    assert ebtl("export", "runs", "--out", tmp_path / "plain", "--db", db).exit_code == 0   # no suffix: CSV


def test_env_list_describes_the_tasks_and_env_show_prints_a_legend():
    res = ebtl("env", "list")
    assert res.exit_code == 0, res.output
    rows = {line.split()[0]: line for line in res.output.splitlines()[1:]}
    assert "Alternating Goal, the student's task" in rows["minigrid-alt_goal-target"]
    assert "a student's task, from a teacher of onion soup" in rows["overcooked-simple-OTF-fromO"]
    res = ebtl("env", "show", "minigrid-locked_room-target")
    assert res.exit_code == 0 and res.output.splitlines()[-1].startswith("legend: # wall") and "L locked door" in res.output
    res = ebtl("env", "show", "overcooked-simple-OTF-fromO")
    assert res.exit_code == 0 and "legend: # counter" in res.output and "P pot" in res.output
    res = ebtl("env", "show", "minigrid-alt_goal-targt")
    assert res.exit_code == 1 and "(did you mean 'minigrid-alt_goal-target'?)" in res.output
