"""`ebtl report ...`: tables rebuilt from the results database."""
from __future__ import annotations

import time
import warnings
from pathlib import Path
from enum import Enum
from typing import Optional

import typer

from ebtl_cli.common import (DbOption, UserError, check_out_dir, check_out_file, console, duration, err_console, no_space,
                             read_store, replaced_dir, user_errors)
from ebtl_cli.listing import Format, print_frame
from ebtl_cli.tags import TagFilterOption, tag_pairs
from ebtl_core.errors import EbtlWarning, lookup_run

report_app = typer.Typer(help="Rebuild tables, figures and the paper report from the results database.", no_args_is_help=True)

EnvFilter = typer.Option(None, "--env", help="env label of the target task, e.g. minigrid-alt_goal-target (substring or pattern)")
RecipeFilter = typer.Option(None, "--recipe", help="substring of the recipe path or run name, or a pattern such as 'alt-*'")
RunsOption = typer.Option(None, "--run", help="explicit run ids or names (repeatable)")
TeacherFilter = typer.Option(None, "--teacher", "-t", help="only students of this teacher run (id or name)")
StudyFilter = typer.Option(None, "--study", help="a study file (repeatable: every one's runs): its finished runs (`ebtl study run`); --env, --recipe, --run, --teacher and --method narrow them")
MethodFilter = typer.Option(None, "--method", "-m", help="only runs of this transfer method (see `ebtl transfer --list-methods`)")
#: fewer seeds than this in a row of `report compare`: its interval is said to be unreliable
FEW_SEEDS = 5
StudiesArg = typer.Argument(None, help="study files (YAML) whose finished runs the report covers")
OutDir = typer.Option(Path("ebtl-report"), "--out", "-o", help="directory for the figures (PNG and PDF) and report files")
ItemStudies = typer.Option(None, "--study", help="study file (repeatable): exactly its finished runs")


class TableFormat(str, Enum):
    table = "table"
    json = "json"
    csv = "csv"
    markdown = "markdown"




def _transfer_selection(store, env, recipe, runs, teacher, study=None, kind="transfer", method=None, tags=None):
    """The finished runs of ``kind`` (None: teachers and students) the filters pick, within the
    studies' when any are given (``study``: a path or a list of them; a run two studies share counts
    once); a one-line error when none match. ``tags``: --tag texts (key=value or key)."""
    tags = tag_pairs(tags, bare=True) or None
    from ebtl_core.analysis.tables import transfer_runs
    what = f"finished {kind} runs" if kind else "finished runs"
    if method is not None:
        from ebtl_core.errors import did_you_mean
        from ebtl_core.methods.registry import methods
        if method not in methods():
            raise UserError(f"--method {method!r} is not a method{did_you_mean(method, methods())}; "
                            f"choose one of: {', '.join(methods())}")
    filtered = any(f is not None and f != [] for f in (env, recipe, runs, teacher, method, tags))
    studies = [study] if isinstance(study, (str, Path)) else list(study or [])
    if studies:
        import pandas as pd
        from ebtl_core.studies import load_study, study_runs
        chosen = pd.concat([study_runs(load_study(s), store) for s in studies], ignore_index=True)
        chosen = chosen.drop_duplicates("id").reset_index(drop=True) if not chosen.empty else chosen
        study = " and ".join(str(s) for s in studies)
        if kind and not chosen.empty:
            chosen = chosen[chosen["kind"] == kind].reset_index(drop=True)
        if chosen.empty:
            raise UserError(f"study {study} has no {what} yet; `ebtl study status {study}` shows it")
        if filtered:   # --env / --recipe / --run / --teacher narrow the study's runs
            picked = transfer_runs(store, env=env, recipe=recipe, runs=runs, teacher=teacher, kind=kind, method=method,
                                   tags=tags)
            ids = set(picked["id"]) if not picked.empty else set()
            chosen = chosen[chosen["id"].isin(ids)].reset_index(drop=True)
            if chosen.empty:
                raise UserError(f"none of study {study}'s {what} match --env / --recipe / --run / --teacher / --method / --tag")
        return chosen
    chosen = transfer_runs(store, env=env, recipe=recipe, runs=runs, teacher=teacher, kind=kind, method=method, tags=tags)
    if chosen.empty:
        raise UserError(f"no {what} match; see `ebtl list runs{' --kind ' + kind if kind else ''}`")
    return chosen


PoolTeacherSeeds = typer.Option(False, "--pool-teacher-seeds", help="students of teachers that differ only in their "
                                "seed are seeds of one row (a study whose student seed s has teacher seed s)")


@report_app.command("compare")
def compare(
    env: Optional[str] = EnvFilter, recipe: Optional[str] = RecipeFilter, runs: Optional[list[str]] = RunsOption,
    teacher: Optional[str] = TeacherFilter, study: Optional[list[Path]] = StudyFilter, method: Optional[str] = MethodFilter,
    tags: Optional[list[str]] = TagFilterOption,
    per_run: bool = typer.Option(False, "--per-run", help="one row per run instead of the aggregates over seeds"),
    pool_teacher_seeds: bool = PoolTeacherSeeds,
    columns: Optional[str] = typer.Option(None, "--columns", help="table columns, comma-separated (default: method, the settings that vary, teacher if several, seeds, auc, final_return, correct_rate; e.g. add final_success, guided_fraction); json/csv have all"),
    fmt: Format = typer.Option(Format.table, "--format", "-f", help="table | json | csv"),
    db: Optional[str] = DbOption,
):
    r"""Compare transfer runs: area under the evaluation-return curve (mean return over training),
    final return, guided fraction and correct-guidance rate, each as the mean over seeds with its 95% t
    interval, mean \[low, high] (as `ebtl report paper`; json/csv also have the std, the IQM and its
    interval). One row per configuration (everything but the seed): q, decay, teacher and budget are
    never pooled. A row of fewer than 5 seeds is warned about: its interval is wide and rests on
    the seeds' values being roughly normal, which so few cannot show."""
    with user_errors():
        from ebtl_core.analysis.tables import GroupError, compare_methods, display_table, run_summaries
        with read_store(db) as store:
            summaries = run_summaries(store, _transfer_selection(store, env, recipe, runs, teacher, study, method=method,
                                                                 tags=tags),
                                      pool_teacher_seeds=pool_teacher_seeds)
            names = {int(t): store.get_run(int(t))["name"] for t in summaries["teacher"].dropna().unique()}
        try:
            table = summaries if per_run else compare_methods(summaries)
        except GroupError as exc:
            raise UserError(str(exc)) from None
        if not per_run and (table["seeds"] < FEW_SEEDS).any():
            few = table["seeds"] < FEW_SEEDS
            warnings.warn(f"{int(few.sum())} of {len(table)} rows rest on fewer than {FEW_SEEDS} seeds (fewest: "
                          f"{int(table['seeds'].min())}): a t interval over so few seeds is wide and assumes roughly "
                          f"normal per-seed values, which so few cannot show; add seeds before reading differences "
                          f"from it", EbtlWarning)
        if fmt is Format.table and not per_run:
            try:
                table = display_table(table, names, [c.strip() for c in columns.split(",")] if columns else None)
            except KeyError as exc:
                raise UserError(f"--columns: no column {exc.args[0]!r}; `--format json` lists them all") from None
        title = "transfer runs" if per_run else "configurations over seeds (mean [95% CI])"
        if fmt is Format.table and not per_run and len(names) == 1:
            title += f", teacher {next(iter(names.values()))}"
        print_frame(table, fmt, title=title)


@report_app.command("plot")
def plot(
    out: Path = typer.Option(Path("ebtl-curves.png"), "--out", "-o", help="PNG file to write"),
    env: Optional[str] = EnvFilter, recipe: Optional[str] = RecipeFilter, runs: Optional[list[str]] = RunsOption,
    teacher: Optional[str] = TeacherFilter, study: Optional[list[Path]] = StudyFilter, method: Optional[str] = MethodFilter,
    db: Optional[str] = DbOption,
):
    """Training curves per configuration (mean over seeds, shaded +- 1 std), one column per env: evaluation
    return, success rate (where the env records it) and the guided fraction (students with a teacher).
    Teachers plot too (their source task is a column of its own); --teacher keeps to its students."""
    with user_errors():
        from ebtl_core.analysis.plots import curves_frame, plot_curves
        check_figure_out(out)
        with read_store(db) as store:
            curves = curves_frame(store, _transfer_selection(store, env, recipe, runs, teacher, study,
                                                             kind=None if method is None else "transfer", method=method))
        console.print(f"wrote {saving(lambda: plot_curves(curves, out), out)}")


def check_figure_out(out: Path) -> None:
    """A figure file to write: a regular file or none (``check_out_file``) whose suffix is a format
    matplotlib writes (png, pdf, svg, ...)."""
    check_out_file(out)
    from ebtl_core.analysis.plots import figure_formats
    formats = figure_formats()
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in formats:
        what = f"'.{suffix}' files" if suffix else "files without a suffix"
        raise UserError(f"--out {out}: a figure cannot be written as {what}; name it {out.stem or 'curves'}.png "
                        f"(or one of: {', '.join(sorted(formats))})")


def saving(write, out: Path):
    """``write()`` (a figure saved atomically), a full disk or another OS error as one line."""
    try:
        return write()
    except OSError as exc:
        if no_space(exc):
            raise UserError(f"no space left on the device to write {out}; nothing was written") from None
        raise UserError(f"cannot write {out}: {exc.strerror or exc}") from None


ENERGY_PNG = Path("ebtl-energy.png")


@report_app.command("energy")
def energy(
    run: Optional[str] = typer.Argument(None, help="a transfer run id or name (its step records hold phi and the familiar label)"),
    out: Path = typer.Option(ENERGY_PNG, "--out", "-o", help="PNG file to write (with --study: a directory, default ebtl-report)"),
    q: Optional[float] = typer.Option(None, "--q", help="quantile for tau (default: the tau the run used, if any)"),
    study: Optional[list[Path]] = ItemStudies,
    db: Optional[str] = DbOption,
):
    """Energy-score distributions: teacher training states vs the run's familiar and unfamiliar target states,
    with how well tau separates them. With --study: the paper's figure over all its runs and seeds,
    with the source-target divergences."""
    if study:
        with user_errors():
            if run is not None or q is not None:
                raise UserError("report energy: give a RUN (and --q), or --study STUDY.yaml, not both")
        out = OutDir.default if out == ENERGY_PNG else out   # --study writes a directory of figures
        return _item("energy")(study=study, out=out, fmt=TableFormat.markdown, pool_teacher_seeds=False, db=db)
    with user_errors():
        if run is None:
            raise UserError("name a transfer run, or pass --study STUDY.yaml")
        check_figure_out(out)
        import numpy as np
        from ebtl_core.analysis.plots import plot_energy
        with read_store(db) as store:
            info = lookup_run(store, run)
            if info["teacher_run_id"] is None:
                raise UserError(f"run {info['id']} has no teacher, so no teacher energy scores to show")
            scores = store.energy_scores(info["teacher_run_id"])
            steps = store.steps(info["id"], ["phi", "tau", "familiar"])
        if steps.empty or steps["phi"].isna().all():
            raise UserError(f"run {info['id']} has no recorded energy scores (was train.record_steps off?)")
        from ebtl_core.thresholds import threshold
        if q is not None:
            try:
                tau = threshold(scores, q)
            except ValueError as exc:
                raise UserError(f"--q: {exc}") from None
        else:
            tau = info.get("tau")  # the run's own threshold (a run-level field; None without a gate)
        if tau is not None and np.isfinite(tau):
            from ebtl_core.analysis.metrics import gate_rates
            r = gate_rates(steps["phi"], steps["familiar"].fillna(False).astype(bool), tau)
            console.print(f"tau = {tau:.3f}: in-distribution for {r['familiar_in']:.1%} of familiar and "
                          f"{r['unfamiliar_in']:.1%} of unfamiliar target states; familiar share of in-distribution "
                          f"states {r['precision']:.1%} (base rate {r['base_rate']:.1%})", highlight=False)
        console.print(f"wrote {saving(lambda: plot_energy(scores, steps, tau, out, title=info['name']), out)}")


@report_app.command("sensitivity")
def sensitivity(
    recipe: Optional[str] = typer.Option(None, help="substring of the teachers' recipe path or run name, or a pattern such as '*energy*'"),
    runs: Optional[list[str]] = typer.Option(None, "--run", help="explicit teacher run ids or names (repeatable)"),
    study: Optional[list[Path]] = ItemStudies,
    per_teacher: bool = typer.Option(False, "--per-teacher", help="also print each teacher's divergences"),
    bins: int = typer.Option(50, "--bins", min=2, help="histogram bins for the divergences"),
    fmt: Format = typer.Option(Format.table, "--format", "-f", help="table | json | csv"),
    db: Optional[str] = DbOption,
):
    """Is the separation of false-OOD from true-OOD states robust to the energy margins (m_in, m_out)?
    Divergences per energy-regularised teacher, then ANOVA / Kruskal-Wallis across margin settings."""
    with user_errors():
        from ebtl_core.analysis.config import flat_config
        from ebtl_core.analysis.sensitivity import MissingScores, margin_tests, separations
        if study and (recipe is not None or runs):
            raise UserError("report sensitivity: choose the teachers by --study, or by --recipe / --run, not both")
        with read_store(db) as store:
            if study:
                chosen = _paper_runs(store, [str(x) for x in study])
                tids = set(chosen.loc[chosen["kind"] == "teacher", "id"]) | set(chosen["teacher_run_id"].dropna().astype(int))
                chosen = [store.get_run(int(i)) for i in sorted(tids)]
            else:
                chosen = [lookup_run(store, r) for r in runs] if runs else \
                    store.list_runs(kind="teacher", status="finished", recipe=recipe).to_dict("records")
            chosen = [r for r in chosen if flat_config(r["recipe_text"]).get("energy.regularize")]
            if not chosen:
                raise UserError("no finished energy-regularised teacher runs match (energy.regularize: true)")
            try:
                per = separations(store, chosen, bins)
            except MissingScores as exc:
                raise UserError(str(exc)) from None
        tests = margin_tests(per)
        if per_teacher and fmt is Format.json:  # one JSON document
            import json
            typer.echo(json.dumps({"per_teacher": json.loads(per.to_json(orient="records")),
                                   "tests": json.loads(tests.to_json(orient="records"))}, indent=2))
            return
        if per_teacher:
            print_frame(per, fmt, title="false-OOD vs true-OOD divergence per teacher")
        print_frame(tests, fmt, title="margin sensitivity per env and setting (p-values across (m_in, m_out) groups)")


# ---------------------------------------------------------------- the paper's items

PAPER_DEFINITIONS = """Definitions (docs/report.md): **AUC** = mean evaluation return over training (trapezoids between
evaluations / step span), one number per run. **Relative transfer performance** = 100 x (AUC_run -
AUC_none) / AUC_none against the no-transfer run of the same seed, env and budget (their mean where that
seed has none), then over seeds. **Guidance rates**: correct / incorrect = teacher actions in familiar /
unfamiliar states, over all steps (`*_of_steps`) and over teacher actions (`correct_rate`). Every
aggregate: mean and IQM over seeds with 95% t intervals (Student's t over the seeds' standard error; the
IQM's from its bootstrap: they hold their coverage with 3 to 10 seeds, where a percentile bootstrap of 3
seeds is [min, max]), and the seed count. **p-values**: permutation tests, paired by seed where a method
is compared with no transfer."""

def _paper_runs(store, studies, counts: dict | None = None):
    """Finished runs of the studies (teachers included), with their teachers; ``counts`` (a dict)
    gets each study's (finished, planned) runs: a page built while a study runs says so."""
    import pandas as pd
    from ebtl_core.studies import load_study, study_runs
    frames = []
    for s in studies:
        study = load_study(s)
        frames.append(study_runs(study, store))
        if counts is not None:
            counts[s] = (len(frames[-1]), len(study.items))
    frames = [f for f in frames if not f.empty]
    if not frames:
        raise UserError(f"the studies have no finished runs yet; `ebtl study status {studies[0]}` shows them")
    return pd.concat(frames, ignore_index=True).drop_duplicates("id").reset_index(drop=True)


@report_app.command("paper")
def paper(studies: list[Path] = StudiesArg, out: Path = OutDir, pool_teacher_seeds: bool = PoolTeacherSeeds,
          db: Optional[str] = DbOption):
    """Every paper item the studies can fill: DIR/index.html (self-contained) and DIR/report.md, each
    figure also as PNG and PDF; items whose runs are missing say what to run."""
    with user_errors():
        from ebtl_core.analysis.paper import build_report, write_report
        if not studies:
            raise UserError("name one or more study files, e.g. `ebtl report paper studies/alt_goal_main.yaml`")
        check_out_dir(out, replace=True)
        with read_store(db) as store:
            counts: dict = {}
            runs = _paper_runs(store, [str(s) for s in studies], counts)
            t0 = time.monotonic()

            def progress(message: str) -> None:   # one line per step on stderr: a big report takes minutes
                err_console.print(f"report [{duration(time.monotonic() - t0)}]: {message}", highlight=False, markup=False,
                                  soft_wrap=True)
            title = "EBTL: the paper's figures and tables rebuilt from " + ", ".join(s.name for s in studies)
            from ebtl_core.analysis.page import provenance, study_summary
            from ebtl_core.analysis.paper import _cmd
            whole = _cmd(["report", "paper", *map(str, studies), "--out", str(out), "--db", store.display_url,
                          *(["--pool-teacher-seeds"] if pool_teacher_seeds else [])])
            # built in a directory next to --out and swapped in whole: a kill or a full disk leaves the old report
            with replaced_dir(out) as building:
                from ebtl_core.render import env_pictures, network_layers
                progress("pictures of the environments and the networks")
                teachers_first = runs.sort_values("kind", ascending=True).to_dict("records")   # source tasks first
                sections = build_report(store, runs, building, [str(s) for s in studies], pool_teacher_seeds,
                                        on_progress=progress, db=store.display_url, pictures=env_pictures(teachers_first),
                                        networks=network_layers(teachers_first))
                write_report(sections, building, title, PAPER_DEFINITIONS,
                             provenance=provenance(store, runs, whole, pool_teacher_seeds) + "\n" +
                             study_summary([str(s) for s in studies], counts))
        index, md = out / "index.html", out / "report.md"
        filled = sum(1 for s in sections if s.figures or (s.body and not s.missing))
        console.print(f"wrote {index} and {md}: {filled} of {len(sections)} items filled", highlight=False)
        for s in sections:
            if s.missing and not s.figures:
                console.print(f"  not filled: {s.title}: {s.missing}", highlight=False)


def _item(name: str):
    """`ebtl report <item>`: one paper item for the given studies."""
    def command(study: Optional[list[Path]] = ItemStudies, out: Path = OutDir,
                fmt: TableFormat = typer.Option(TableFormat.markdown, "--format", "-f", help="table | json | csv | markdown"),
                pool_teacher_seeds: bool = PoolTeacherSeeds, db: Optional[str] = DbOption):
        with user_errors():
            import pandas as pd
            from ebtl_core.analysis.paper import build_report
            if not study:
                raise UserError(f"pass --study STUDY.yaml (repeatable) to choose the runs of `report {name}`")
            check_out_dir(out)
            with read_store(db) as store:
                runs = _paper_runs(store, [str(s) for s in study])
                sections = [s for s in build_report(store, runs, out, [str(s) for s in study], pool_teacher_seeds,
                                                    db=store.display_url) if s.key == name]
            if not sections:
                raise UserError(f"the studies have no runs for `report {name}`")
            for s in sections:
                if s.missing and not s.figures:
                    console.print(f"{s.title}: not filled: {s.missing}", highlight=False)
                    continue
                if fmt is TableFormat.markdown:
                    console.print(f"## {s.title}\n\n{s.body}", highlight=False, markup=False)
                else:
                    print_frame(pd.DataFrame(s.rows), Format(fmt.value), title=s.title)
                for f in s.figures:  # on stderr: stdout stays one json/csv document
                    err_console.print(f"wrote {f} (and .pdf)", highlight=False)
    command.__doc__ = {
        "transfer-grid": "Relative transfer performance (%) over q x decay schedule (paper Fig. 3a/4a top).",
        "guidance": "Correct and incorrect guidance rates per q (paper Fig. 3a/4a bottom).",
        "curves": "Evaluation returns of EBTL and the baselines with 95% bands (paper Fig. 3b/4b, 7).",
        "auto": "EBTL-auto (no q) against the best fixed-q EBTL cell and no transfer; its label-free D against the AUROC.",
        "setups": "Per Overcooked setup: energy scores over correct deliveries per method, with C6-C8 (paper Figs. 6-7).",
        "regularisation": "Students of energy-regularised vs plain teachers (paper Fig. 5a).",
        "heatmap": "Average energy quantile per agent cell (paper Fig. 5b).",
        "tables": "Teacher checkpoints, transfer horizons and hyperparameters (appendix tables).",
        "teachers": "Teachers over seeds: source success and energy separation (AUROC on the OOD set).",
    }[name]
    return command


for _name in ("transfer-grid", "guidance", "curves", "setups", "auto", "regularisation", "heatmap", "tables", "teachers"):
    report_app.command(_name)(_item(_name))
