"""`ebtl report paper` on a small study: every MiniGrid item it can fill, as HTML (self-contained)
and markdown, each figure as PNG and PDF."""
import base64
import io
import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


def small_study(path: Path, task: str, methods=("none", "aa"), seeds=(0, 1)) -> Path:
    path.write_text(f"""
name: paper-{task}
recipe: {ROOT / f'recipes/minigrid/{task}/transfer.yaml'}
teacher: {{recipe: {ROOT / f'recipes/minigrid/{task}/teacher.yaml'},
          set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256, energy.ood_episodes: 8}}}}
set: {{train.steps: 256, train.eval_episodes: 2, train.eval_every: 128}}
grids:
  - {{transfer.method: [{', '.join(methods)}], seed: [{', '.join(map(str, seeds))}], teacher.energy.regularize: [false, true]}}
  - {{transfer.method: [ebtl], transfer.ebtl.q: [0.2, 0.5], transfer.ebtl.decay_fraction: [0.5, 1.0],
     seed: [{', '.join(map(str, seeds))}], teacher.energy.regularize: [false, true]}}
""")
    return path


def check_html(index: Path) -> int:
    """Every image of the page is embedded and decodes as a PNG: nothing missing, no network."""
    import matplotlib.image as mpimg
    page = index.read_text()
    srcs = re.findall(r"<img[^>]*src='([^']*)'", page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    for s in srcs:
        img = mpimg.imread(io.BytesIO(base64.b64decode(s.split(",", 1)[1])), format="png")
        assert img.shape[0] > 50 and img.shape[1] > 50
    assert "http://" not in page and "https://" not in page
    return len(srcs)


@pytest.mark.parametrize("task", ["alt_goal", pytest.param("locked_room", marks=pytest.mark.slow)])
def test_report_paper_fills_every_minigrid_item_of_a_small_study(tmp_path, monkeypatch, task):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'p.db'}"
    study = small_study(tmp_path / f"{task}.yaml", task)
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    out = tmp_path / "report"
    res = ebtl("report", "paper", study, "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    assert "report [0m" in res.output and "energy scores of every recorded step of" in res.output   # progress lines
    md = (out / "report.md").read_text()
    for title in ("Relative transfer performance", "Correct and incorrect guidance", "Evaluation returns",
                  "Energy-score distributions", "With vs without energy regularisation", "Energy quantile per cell",
                  "Teacher checkpoints", "Teachers over seeds"):
        assert title in md, title
    assert "AUROC, OOD set" in md and "AUROC, students' states" in md
    assert "| no |" in md and "| yes, lambda 0.1, margins (10.0, 15.0)" in md   # both teachers, apart
    # the teachers' policy heads read from their final checkpoints: a share in [0, 1] per row (one seed each)
    shares = re.findall(r"\| (\d\.\d{3})(?: \[[^]]*\])? \| ([0-9]+)/1 \|", md[md.index("## Teachers over seeds"):].split("\n## ")[0])
    assert "policy-head tanh saturation" in md and len(shares) == 2 and all(0 <= float(v) <= 1 for v, _ in shares)
    # one margin setting only: the sensitivity item says what to run; on Locked Room 256 steps are too few
    # for no transfer to score at all, so relative performance is undefined, and the item says why
    assert md.count("Not filled") == (1 if task == "alt_goal" else 2) and "Sensitivity" in md
    assert task == "alt_goal" or "AUC 0" in md
    assert "seeds" in md and "[" in md                            # intervals and seed counts in the tables
    # the curves table: each configuration against the same seed's no-transfer run, with a paired p
    curves = md[md.index("## Evaluation returns"):].split("\n## ")[0]
    assert "| AUC − no transfer's, same seed [95% CI] | p vs no transfer (paired by seed) |" in curves
    assert len(re.findall(r"\| -?\d\.\d{3} \[-?\d\.\d{3}, -?\d\.\d{3}\] \| \d\.\d{3} \|\n", curves)) == 10   # aa, 4 EBTL cells; 2 teachers
    # the energy teacher's effect per configuration that asks its teacher (aa, ebtl at 2 q x 2 decays; no
    # transfer's shared runs never differ): a difference with its interval
    diffs = md.split("AUC energy − plain, mean [95% CI]")[1].split("\n\n")[0]
    assert len(re.findall(r"\| -?\d\.\d{3} \[-?\d\.\d{3}, -?\d\.\d{3}\] \| \d\.\d{3} \| 2 / 2 \|", diffs)) == 5
    assert "\n| none |" not in diffs
    for png in (out / "figures").glob("*.png"):
        assert png.with_suffix(".pdf").is_file()
    assert check_html(out / "index.html") >= (6 if task == "alt_goal" else 5)
    # one item alone, as JSON rows with intervals
    item = "transfer-grid" if task == "alt_goal" else "guidance"
    res = ebtl("report", item, "--study", study, "--format", "json", "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout[res.stdout.index("["):])
    # (teacher, q[, decay]) incl. q = -1: never pooled
    assert len(rows) == 10 and all(r["seeds"] == 2 for r in rows)


def test_report_paper_on_an_overcooked_study(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'oc.db'}"
    tiny = ("{env.num_envs: 4, ppo.batch_size: 400, ppo.minibatch_size: 200, ppo.epochs: 1, train.steps: 800, "
            "train.eval_episodes: 2, train.eval_every: 400, train.record_steps: true}")
    study = tmp_path / "oc.yaml"
    study.write_text(f"""
name: paper-oc
recipe: {ROOT / 'recipes/overcooked/simple/recipe_1to3.yaml'}
teacher: {{recipe: {ROOT / 'recipes/overcooked/simple/teacher_o.yaml'}, set: {{{tiny[1:-1]}, energy.ood_episodes: 2}}}}
set: {tiny}
grids:
  - {{transfer.method: [none, ebtl, ebtl_auto], seed: [0, 1]}}
""")
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    out = tmp_path / "ocreport"
    res = ebtl("report", "paper", study, "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    md = (out / "report.md").read_text()
    assert "overcooked-simple-OTF-fromO" in md                       # the setup's own label
    for title in ("Evaluation returns", "Energy-score distributions", "Teacher checkpoints"):
        assert title in md, title
    assert "KL(source \\|\\| target)" in md                            # the source-target divergence per setup
    assert check_html(out / "index.html") >= 2
    # Figs. 6-7: the setup's energy scores over its correct deliveries, before the per-env items, with C6 and C7
    setups = md.index("## Energy scores and returns across the transfer setups")
    assert setups < md.index("## Evaluation returns")
    assert "Simple Room, Recipe 1→3, 0.8K steps" in md and "AUC of correct_deliveries" in md   # its horizon named
    assert "(C6)" in md and "(C7)" in md
    # the guidance each configuration got, from its step records: none for no transfer, a share for EBTL
    head = next(line for line in md[setups:].splitlines() if line.startswith("| setup |"))
    cells = [c.strip() for c in head.strip("|").split("|")]
    guided, correct = cells.index("guided fraction [95% CI]"), cells.index("correct-guidance rate [95% CI]")
    seen = set()
    for line in md[setups:md.index("## Evaluation returns")].splitlines():
        row = [c.strip() for c in line.strip("|").split("|")]
        if len(row) == len(cells) and row[2] == "No transfer":
            assert row[guided] == row[correct] == "–"
            seen.add("none")
        elif len(row) == len(cells) and row[2].startswith("EBTL q="):
            assert 0 <= float(row[guided].split()[0]) <= 1 and re.match(r"[01]\.\d{3} \[", row[correct]), row
            seen.add("ebtl")
    assert seen == {"none", "ebtl"}
    layout = json.loads((out / "figures" / "setups.layout.json").read_text())
    assert layout == {"panels": 2, "rows": 2, "cols": 1}
    # the teacher's own curve of correct deliveries on its source task (did it plateau where it stopped?)
    assert (out / "figures" / "teachers.png").is_file()
    assert "never (0/" not in md   # no success rate to reach: "–", not "never"
    assert "studies/overcooked/simple_recipe_1to3_quarter_energy.yaml" in md   # the margins item's hint: this family's study
    assert "runs: all 7 planned runs finished" in md          # the page says how much of the study it holds
    # EBTL-auto against the fixed q, by the family's headline (correct deliveries), not the shaped return
    auto = md[md.index("## The threshold-free gate"):]
    assert "AUC of correct deliveries per episode [95% CI]" in auto and "(A1)" in auto
    import pandas as pd
    from ebtl_core.analysis import evalcurves
    from ebtl_core.store import Store
    runs = pd.read_csv(out / "figures" / "auto_overcooked-simple-OTF-fromO_runs.csv")
    assert set(runs["key"]) == {"correct_deliveries"} and len(runs) == 4          # 2 EBTL + 2 EBTL-auto
    with Store.open(db, readonly=True) as store:
        for r in runs.to_dict("records"):
            assert r["auc"] == pytest.approx(evalcurves.results(store, r["id"], "correct_deliveries")["auc"], rel=1e-5)


def test_teachers_of_different_networks_are_rows_not_seeds(tmp_path, monkeypatch):
    """`report teachers`: seeds of one network pool into a row; another network (`auto` read as the
    family's default, grid_conv) is its own row, whose AUROC is its own teachers' alone. A network
    without a tanh head (towers) has no saturation ("–"); a fully saturated head counts as collapsed."""
    import numpy as np

    from ebtl_core.analysis.frame import HEAD_SATURATION
    from ebtl_core.analysis.paper import item_teachers
    from ebtl_core.recipe import load_recipe
    from ebtl_core.store import Store

    with Store.open(f"sqlite:///{tmp_path / 't.db'}") as store:
        for arch, seed, separates in (("auto", 0, True), ("grid_conv", 1, True), ("towers", 0, False), ("towers", 1, False)):
            recipe = load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml", [f"model.arch={arch}", f"seed={seed}"])
            rid = store.create_run(kind="teacher", name=f"{arch}-s{seed}", env="minigrid-alt_goal-source", seed=seed,
                                   recipe_text=recipe.to_yaml(), recipe_hash=recipe.hash(), total_steps=100)
            store.add_evaluation(rid, 100, episodes=4, mean_return=1.0, std_return=0.0, success_rate=1.0)
            familiar = np.array([1, 1, 0, 0])
            store.add_ood_scores(rid, np.array([3.0, 4.0, 1.0, 2.0]) if separates else np.array([1.0, 2.0, 3.0, 4.0]), familiar)
            store.set_status(rid, "finished")
        # what the teachers recorded when they finished (towers: no tanh head, NaN)
        saturation = {"auto-s0": 1.0, "grid_conv-s1": 0.2, "towers-s0": float("nan"), "towers-s1": float("nan")}
        for name, value in saturation.items():
            store.add_metrics(store.resolve_run(name), 100, {HEAD_SATURATION: value})
        sec = item_teachers(store, store.list_runs(kind="teacher"), lambda args: "ebtl " + " ".join(args))
    rows = {r["network"]: r for r in sec.rows}
    # two seeds: the t interval (t_1 = 12.7: [-4.482, 5.682]) is wide, as two seeds say little; a share's
    # is cut to [0, 1], where its mean lies
    assert rows["grid_conv"]["policy-head tanh saturation [95% CI]"].startswith("0.600 [0.000, 1.000]")
    assert rows["grid_conv"]["collapsed"] == "1/2"
    assert rows["towers"]["policy-head tanh saturation [95% CI]"] == rows["towers"]["collapsed"] == "–"
    assert set(rows) == {"grid_conv", "towers"}
    assert rows["grid_conv"]["seeds"] == rows["towers"]["seeds"] == 2
    assert rows["grid_conv"]["AUROC, OOD set [95% CI]"].startswith("1.00")
    assert rows["towers"]["AUROC, OOD set [95% CI]"].startswith("0.00")


def test_paper_items_never_pool_runs_that_differ_in_another_key(tmp_path):
    """Runs of one teacher, method and q that differ in another key (here `train.eval_actions`) are
    separate rows of every item, and each is measured against the no-transfer runs of its own setting."""
    from ebtl_core.analysis.paper import _with_none_baseline, item_curves, run_table
    from ebtl_core.recipe import load_recipe
    from ebtl_core.store import Store

    auc = {("none", "sample"): 0.8, ("ebtl", "sample"): 0.4, ("none", "greedy"): 0.5, ("ebtl", "greedy"): 0.25}
    with Store.open(f"sqlite:///{tmp_path / 'v.db'}") as store:
        teacher = store.create_run(kind="teacher", name="t", env="minigrid-alt_goal-source", seed=0,
                                   recipe_text="{}", recipe_hash="t", total_steps=1)
        for (method, actions), value in auc.items():
            for seed in (0, 1):
                recipe = load_recipe(ROOT / "recipes/minigrid/alt_goal/transfer.yaml",
                                     [f"transfer.method={method}", f"train.eval_actions={actions}", f"seed={seed}"])
                rid = store.create_run(kind="transfer", name=f"{method}-{actions}-s{seed}", env="minigrid-alt_goal-target",
                                       seed=seed, method=method, teacher_run_id=teacher, recipe_text=recipe.to_yaml(),
                                       recipe_hash=recipe.hash(), total_steps=100)
                for step in (0, 100):
                    store.add_evaluation(rid, step, episodes=2, mean_return=value, std_return=0.0, success_rate=value)
                store.update_run(rid, current_step=100, quantile=0.2 if method == "ebtl" else None)   # q: the run's field
        runs = store.list_runs(kind="transfer")
        table = run_table(store, runs)
        rtp = _with_none_baseline(table).set_index("name")["rtp"]
        sec = item_curves(store, table, runs, "minigrid-alt_goal-target", tmp_path / "fig", lambda a: "ebtl", "minigrid")
    assert rtp["ebtl-sample-s0"] == pytest.approx(-50.0) and rtp["ebtl-greedy-s1"] == pytest.approx(-50.0)
    assert sorted(r["configuration"] for r in sec.rows) == [
        "EBTL q=0.2, eval_actions=greedy", "EBTL q=0.2, eval_actions=sample",
        "No transfer, eval_actions=greedy", "No transfer, eval_actions=sample"]
    assert all(r["seeds"] == 2 for r in sec.rows)


def test_transfer_grid_gives_auc_and_flags_a_near_zero_baseline(tmp_path):
    """Relative transfer performance divides by no transfer's AUC: where a seed of it is near 0 (Locked
    Room: 0.001) the ratio explodes, so the item also gives the AUC and says which baseline is too small."""
    import pandas as pd
    from ebtl_core.analysis.paper import SMALL_BASELINE_AUC, item_transfer_grid

    class Store:
        def get_run(self, run_id):
            return {"name": f"teacher-{run_id}"}
    rows = [{"method": "none", "q": float("nan"), "seed": s, "auc": a} for s, a in ((0, 0.001), (1, 0.2))]
    rows += [{"method": "ebtl", "q": q, "seed": s, "auc": 0.3 + q / 10} for q in (0.2, 0.5) for s in (0, 1)]
    table = pd.DataFrame([{"env": "e", "steps": 1000, "teacher": 7, "setting": "", "decay": 0.5,
                           "name": f"{r['method']}-q{r['q']}-s{r['seed']}", **r} for r in rows])
    sec = item_transfer_grid(Store(), table, "e", tmp_path, lambda args: "ebtl " + " ".join(args))
    assert not sec.missing and len(sec.rows) == 2
    assert all("auc mean [95% CI]" in r and "rtp mean [95% CI]" in r for r in sec.rows)
    assert sec.rows[0]["auc mean [95% CI]"].startswith("0.320")       # q = 0.2: (0.32 + 0.32) / 2
    assert f"below {SMALL_BASELINE_AUC} in 1 of 2 runs (lowest 0.0010)" in sec.body
    table.loc[table["method"] == "none", "auc"] = [0.1, 0.2]
    assert "below" not in item_transfer_grid(Store(), table, "e", tmp_path, lambda args: "").body
    # one q (a chosen cell retrained on fresh seeds) is one row, paired by seed with no transfer
    one = table[(table["method"] == "none") | (table["q"] == 0.5)]
    sec = item_transfer_grid(Store(), one, "e", tmp_path, lambda args: "")
    assert not sec.missing and len(sec.rows) == 1
    assert sec.rows[0]["rtp mean [95% CI]"].startswith("162.500")    # seed 0: 100 x (0.35 - 0.1) / 0.1, seed 1: 75
    # no EBTL run at all: missing, saying what to run
    assert "needs EBTL runs" in item_transfer_grid(Store(), table[table["method"] == "none"], "e", tmp_path,
                                                   lambda args: "").missing


def test_report_pools_students_of_teachers_that_differ_only_in_their_seed(tmp_path):
    """A study whose student seed s has teacher seed s: with pool_teacher_seeds the students are seeds
    of one row under a label naming the teacher seeds; without it, one row per teacher run."""
    from ebtl_core.analysis.paper import item_curves, run_table
    from ebtl_core.recipe import load_recipe
    from ebtl_core.store import Store

    with Store.open(f"sqlite:///{tmp_path / 'pool.db'}") as store:
        for seed in (0, 1):
            t = load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml", [f"seed={seed}"])
            tid = store.create_run(kind="teacher", name=f"t-ts{seed}", env="minigrid-alt_goal-source", seed=seed,
                                   recipe_text=t.to_yaml(), recipe_hash=t.hash(), total_steps=1)
            for method in ("none", "ebtl"):
                r = load_recipe(ROOT / "recipes/minigrid/alt_goal/transfer.yaml", [f"transfer.method={method}", f"seed={seed}"])
                rid = store.create_run(kind="transfer", name=f"{method}-s{seed}", env="minigrid-alt_goal-target", seed=seed,
                                       method=method, teacher_run_id=tid, recipe_text=r.to_yaml(), recipe_hash=r.hash(),
                                       total_steps=100)
                for step in (0, 100):
                    store.add_evaluation(rid, step, episodes=2, mean_return=0.5, std_return=0.0, success_rate=0.5)
                store.update_run(rid, current_step=100)
        runs = store.list_runs(kind="transfer")
        rows = {pool: item_curves(store, run_table(store, runs, pool), runs, "minigrid-alt_goal-target",
                                  tmp_path / "fig", lambda a: "ebtl", "minigrid").rows for pool in (False, True)}
    ebtl = {pool: [(r["teacher"], r["seeds"]) for r in rows[pool] if r["configuration"].startswith("EBTL")] for pool in rows}
    assert ebtl[False] == [("t-ts0", 1), ("t-ts1", 1)]
    assert ebtl[True] == [("t-ts0 (teacher seeds 0, 1)", 2)]


def test_energy_verdict_pools_teachers_that_differ_only_in_their_seed(tmp_path):
    """With --pool-teacher-seeds each teacher keeps its own panel (its phi scale is its own), but C2's
    verdict reads the students of teachers that differ only in their seed as one group: one student
    per teacher is then an interval over teacher seeds, not a row of single values."""
    import numpy as np
    import pandas as pd
    from ebtl_core.analysis.paper import item_energy

    rng = np.random.default_rng(0)

    class Store:   # two teachers (ids 1, 2), one AA student each (10, 11); phi ranks familiar states higher
        def get_run(self, run_id):
            return {"id": run_id, "name": f"t-ts{run_id - 1}", "recipe_text": "energy: {regularize: true}\n"}

        def steps(self, run_id, columns):
            fam = np.arange(400) % 2 == 0
            return pd.DataFrame({"global_step": np.arange(400), "familiar": fam,
                                 "phi": np.where(fam, 12.0, 8.0) + rng.normal(0, 0.5 + 0.1 * run_id, 400)})

        def metrics(self, run_id, name):
            return pd.DataFrame({"step": [], "value": []})

        def energy_scores(self, teacher_id):
            return rng.normal(12.0, 0.5, 200)

        def ood_scores(self, teacher_id):
            return pd.DataFrame({"phi": [], "familiar": []})

    runs = pd.DataFrame([{"id": 10 + i, "name": f"aa-ts{i}", "env": "e", "method": "aa", "teacher_run_id": 1 + i,
                          "current_step": 400} for i in (0, 1)])
    pooled = {1: (1, "t-ts0 (teacher seeds 0, 1)"), 2: (1, "t-ts0 (teacher seeds 0, 1)")}
    apart = item_energy(Store(), runs, "e", tmp_path / "a", lambda a: "ebtl", "minigrid")
    together = item_energy(Store(), runs, "e", tmp_path / "b", lambda a: "ebtl", "minigrid", pooled)
    assert apart.verdicts[0].verdict == "inconclusive" and apart.verdicts[0].measured.count("(1 student") == 2
    assert together.verdicts[0].verdict == "agrees"
    assert "teacher t-ts0 (teacher seeds 0, 1): AUROC" in together.verdicts[0].measured
    assert "(2 student run(s)' states)" in together.verdicts[0].measured
    assert len(together.rows) == len(apart.rows) == 2   # the table and the panels stay per teacher


def _cells_per_row(page: str) -> list[tuple[int, list[int]]]:
    """Per HTML table: its header cell count and each body row's cell count (html.parser)."""
    from html.parser import HTMLParser

    class Tables(HTMLParser):
        def __init__(self):
            super().__init__()
            self.tables, self.row = [], None

        def handle_starttag(self, tag, attrs):
            if tag == "table":
                self.tables.append([])
            elif tag == "tr":
                self.row = {"th": 0, "td": 0}
            elif tag in ("th", "td") and self.row is not None:
                self.row[tag] += 1

        def handle_endtag(self, tag):
            if tag == "tr" and self.row is not None:
                self.tables[-1].append(self.row)
                self.row = None
    parser = Tables()
    parser.feed(page)
    out = []
    for rows in parser.tables:
        head = [r["th"] for r in rows if r["th"]]
        assert len(head) == 1, rows
        out.append((head[0], [r["td"] for r in rows if not r["th"]]))
    return out


def test_report_page_tables_provenance_and_regularisation_per_teacher(tmp_path, monkeypatch):
    """A tiny study with a plain and two energy teachers (other energy weights): every HTML table has as
    many cells per row as header cells (`KL(source || target)` included), no literal markdown is left
    on the page; the page says its provenance (revision, version, database, machine, date, the command
    that rebuilds it) and names runs by id and recipe hash; items' commands carry --db; the
    regularisation item keeps the two energy teachers' students apart; transfer-grid gives a paired
    permutation p-value."""
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'p|pipe.db'}"
    study = tmp_path / "two_energy.yaml"
    study.write_text(f"""
name: two-energy
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'},
          set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256, energy.ood_episodes: 8}}}}
set: {{train.steps: 256, train.eval_episodes: 2, train.eval_every: 128, transfer.ebtl.q: 0.5}}
grids:
  - {{transfer.method: [none, ebtl], seed: [0, 1], teacher.energy.regularize: [false]}}
  - {{transfer.method: [none, ebtl], seed: [0, 1], teacher.energy.regularize: [true], teacher.energy.weight: [0.1, 0.2]}}
""")
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    out = tmp_path / "report"
    res = ebtl("report", "paper", study, "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    page, md = (out / "index.html").read_text(), (out / "report.md").read_text()
    tables = _cells_per_row(page)
    assert len(tables) >= 6
    for head, rows in tables:
        assert rows and all(n == head for n in rows), (head, rows)
    assert "<th>KL(source || target)</th>" in page and "KL(source \\|\\| target)" in md
    assert "**" not in page and "`" not in page and "<strong>AUC</strong>" in page
    assert "p|pipe.db" in page and "p\\|pipe.db" not in page                    # the database, as text
    # provenance
    from ebtl_core.provenance import git_revision, numeric_platform, platform_summary
    for text in ("ebtl ", "git revision", f"database: <code>{db}</code>", "generated: 20",
                 platform_summary(numeric_platform()).split(",")[0], "intervals: 95% t intervals",
                 f"rebuild this page: <code>ebtl report paper {study} --out {out} --db '{db}'</code>",
                 "cover student seeds only"):
        assert text in page, text
    assert git_revision() is None or git_revision() in page
    assert "Rebuilt by <code>ebtl report transfer-grid --study" in page and f"--db '{db}'</code>" in page
    assert re.search(r"two-energy/ebtl-s0-regularizeFalse \(#\d+, recipe [0-9a-f]{12}\)", page)
    # regularisation: one row per teacher, the two energy teachers apart, each against the plain one
    reg = md.split("## With vs without energy regularisation")[1].split("\n## ")[0]
    rows = [line for line in reg.split("The difference")[0].splitlines() if line.startswith(("| ebtl", "| none"))]
    main = [r for r in rows if r.count("|") == 9]     # method, q, decay, teacher, regularised, mean, IQM, seeds
    assert len(main) == 6 and sum("| True |" in r for r in main) == 4 and all(r.endswith("| 2 |") for r in main)
    assert len({r.split("|")[4] for r in main}) == 3                            # three teachers, three rows each method
    diffs = reg.split("AUC energy − plain, mean [95% CI]")[1]   # EBTL against the plain teacher, once per energy teacher
    assert len(re.findall(r"\| -?\d\.\d{3} \[-?\d\.\d{3}, -?\d\.\d{3}\] \| \d\.\d{3} \| 2 / 2 \|", diffs)) == 2
    assert "\n| none |" not in diffs.split("<details>")[0]                 # no transfer asks no teacher
    # transfer-grid: EBTL against no transfer paired by seed
    assert "p vs no transfer (paired by seed)" in md
    # the appendix tables: normalize_advantage and the transfer settings as resolved
    assert "normalize_advantage" in md and "**Transfer settings (as the runs resolved them)**" in md
    assert "| ebtl | 0.5 | decay_fraction 0.5; delta0 1; q 0.5 |" in md
    # verdicts on the page: claim, measurement, verdict and its rule, the link to docs/results.md
    assert page.count("The paper claims</strong>") >= 4 and page.count("Verdict: ") >= 4 and "Rule: " in page
    assert 'Discussed in docs/results.md, section "The paper\'s claims, measured" (the ebtl repository)' in md   # out is no checkout
    # what the study runs: its settings against its recipes, and what its grids vary
    assert "What these studies run" in page and "teacher train.steps=512" in page and "varies: " in page


def test_provenance_masks_the_password_and_pooled_teacher_seeds_are_said(monkeypatch):
    import pandas as pd
    from ebtl_core.analysis import paper

    class Store:
        display_url = "postgresql+psycopg://ebtl:***@db.example/ebtl"
    runs = pd.DataFrame([{"kind": "transfer", "teacher_run_id": 1}])
    text = paper.provenance(Store(), runs, "ebtl report paper s.yaml", generated="2026-01-01 00:00 UTC")
    assert "postgresql+psycopg://ebtl:***@db.example/ebtl` (password masked)" in text
    assert "generated: 2026-01-01 00:00 UTC" in text and "student seeds only" in text
    assert "- verdicts: A verdict of several parts is their word where they share one" in text   # once a page
    monkeypatch.setattr(paper, "_pooled_teachers", lambda store, ids: {1: (1, "t"), 2: (1, "t")})
    assert "student and teacher seeds together" in paper.seed_note(Store(), runs, True)
    assert paper._cell_text("a|b\nc") == "a\\|b c"


def test_report_paper_sets_ebtl_auto_beside_the_best_fixed_q_and_no_transfer(tmp_path, monkeypatch):
    """Issue 29's item: EBTL-auto against the best fixed-q cell (chosen after the fact) and no transfer,
    seed-paired, with the A1 verdict ("Our goal", not the paper's) and D against the AUROC over runs."""
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'a.db'}"
    study = tmp_path / "auto.yaml"
    study.write_text(f"""
name: paper-auto
recipe: {ROOT / 'recipes/minigrid/alt_goal/transfer.yaml'}
teacher: {{recipe: {ROOT / 'recipes/minigrid/alt_goal/teacher.yaml'},
          set: {{train.steps: 512, train.eval_episodes: 2, train.eval_every: 256, energy.ood_episodes: 8}}}}
set: {{train.steps: 256, train.eval_episodes: 2, train.eval_every: 128}}
grids:
  - {{transfer.method: [none], seed: [0, 1]}}
  - {{transfer.method: [ebtl_auto], transfer.ebtl_auto.min_separation: [2.5], seed: [0, 1]}}
  - {{transfer.method: [ebtl], transfer.ebtl.q: [0.2, 0.5], seed: [0, 1]}}
""")
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    # one EBTL run as if recorded before the separation metric existed: the page recomputes its D
    import sqlite3
    with sqlite3.connect(tmp_path / "a.db") as con:
        rid = con.execute("SELECT id FROM runs WHERE name = 'paper-auto/ebtl-q0.2-s0'").fetchone()[0]
        assert con.execute("DELETE FROM metrics WHERE run_id = ? AND name = 'separation'", (rid,)).rowcount > 0
    res = ebtl("report", "paper", study, "--out", tmp_path / "r", "--db", db)
    assert res.exit_code == 0, res.output
    md = (tmp_path / "r" / "report.md").read_text()
    assert "The D of 1 run(s) recorded before the metric existed (paper-auto/ebtl-q0.2-s0) is recomputed" in md
    part = md[md.index("## The threshold-free gate (EBTL-auto) against the best fixed q"):]
    part = part[:part.index("\n## ")]
    assert "**Our goal** (A1)" in part and "**Verdict: " in part
    assert "The gate opens where the window's D reaches D = 2.5 " in part    # the study's bar, not the default
    assert part.count("(best fixed q, chosen after the fact)") == 1          # one of the two q cells
    assert re.search(r"\| EBTL-auto \| [0-9.]+ \[.*\] \| [0-9.]+ \| ([0-9.]+|–) \| -?[0-9.]+ \[.*\] \(p = [0-9.]+, 2 pairs\)", part)
    assert "| nan |" not in part
    assert "Spearman rho" in part and "over 6 runs of this env" in part      # 4 EBTL + 2 EBTL-auto runs
    assert json.loads((tmp_path / "r" / "figures" / "auto_minigrid-alt_goal-target.layout.json").read_text())["panels"] == 2
    # the per-run table behind the D-vs-AUROC panel, linked from the page: one row per EBTL-family run
    import pandas as pd
    runs = pd.read_csv(tmp_path / "r" / "figures" / "auto_minigrid-alt_goal-target_runs.csv")
    assert len(runs) == 6 and set(runs["method"]) == {"ebtl", "ebtl_auto"}
    assert {"name", "auroc", "separation", "separation_recomputed", "auc", "key", "env"} <= set(runs.columns)
    assert runs["auc"].notna().all() and set(runs["key"]) == {"mean_return"}
    assert runs.set_index("name")["separation_recomputed"].to_dict()["paper-auto/ebtl-q0.2-s0"]
    assert runs["separation_recomputed"].sum() == 1
    assert "(figures/auto_minigrid-alt_goal-target_runs.csv)" in part


def test_a_teacher_without_its_own_no_transfer_runs_borrows_another_teachers():
    """No transfer never asks its teacher: a study that trains it beside the plain teacher only is the
    baseline of the energy teacher's students too (the lowest-id teacher's, never both)."""
    import pandas as pd

    from ebtl_core.analysis.evalcurves import baseline, of_teacher
    t = pd.DataFrame({"id": [1, 2, 3, 4, 5, 6], "teacher": [7, 7, 8, 9, 9, 6], "method": ["none", "ebtl", "ebtl", "none", "aa", "none"],
                      "setting": ["", "", "", "", "", ""], "steps": [100, 100, 100, 100, 100, 50]})
    assert of_teacher(t, 8)["id"].tolist() == [3, 1]        # teacher 7's no transfer, not 9's as well; 6's has another budget
    assert of_teacher(t, 9)["id"].tolist() == [4, 5]        # its own
    assert of_teacher(t[t["method"] != "none"], 8)["id"].tolist() == [3]
    assert baseline(t, t[t["id"] == 3])["id"].tolist() == [1, 4]   # the same setting and budget only


def test_evaluation_curves_leave_out_a_run_that_never_recorded_the_key():
    """An older run's evaluations without Overcooked's correct_deliveries have no curve of it (not a
    crash of the whole item); with no run that has it, there is no curve at all."""
    import pandas as pd

    from ebtl_core.analysis.evalcurves import curves

    class Store:
        evals = {1: pd.DataFrame({"step": [0, 100, 200], "mean_return": [0.0, 1.0, 2.0],
                                  "extra": [{"correct_deliveries": v} for v in (0.0, 0.5, 1.0)]}),
                 2: pd.DataFrame({"step": [0, 100, 200], "mean_return": [0.0, 1.0, 2.0], "extra": [None, {}, None]})}

        def evaluations(self, run_id):
            return self.evals[run_id]

    grid, ys = curves(Store(), pd.DataFrame({"id": [1, 2]}), points=3, key="correct_deliveries")
    assert grid.tolist() == [0.0, 100.0, 200.0] and ys.tolist() == [[0.0, 0.5, 1.0]]
    grid, ys = curves(Store(), pd.DataFrame({"id": [2]}), points=3, key="correct_deliveries")
    assert len(grid) == 0 and ys.shape == (0, 3)


@pytest.mark.slow
def test_report_paper_over_three_overcooked_setups(tmp_path, monkeypatch):
    """Figs. 6-7 over Simple Recipe 1->3, Simple Recipe 2->3 and Ring Recipe 1->3 (tiny budgets): one
    column per setup, C7's KL trend within the Simple Room, and C8 on the Ring Room judging EBTL's
    configuration with the highest mean AUC (the one C6 picks), not every q."""
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'oc.db'}"
    tiny = ("env.num_envs: 4, ppo.batch_size: 200, ppo.minibatch_size: 100, ppo.epochs: 1, train.steps: 800, "
            "train.eval_episodes: 2, train.eval_every: 200, train.record_steps: true")   # 3 evaluations in the late half
    studies = []
    for room, shift, teacher, grid in (
            ("simple", "recipe_1to3", "teacher_o", "{transfer.method: [none, aa, ebtl], seed: [0, 1]}"),
            ("simple", "recipe_2to3", "teacher_ot", "{transfer.method: [none, aa, ebtl], seed: [0, 1]}"),
            ("ring", "recipe_1to3", "teacher_o", "{transfer.method: [none, aa], seed: [0, 1]}\n"
                                                 "  - {transfer.method: [ebtl], transfer.ebtl.q: [0.2, 0.5], seed: [0, 1]}")):
        study = tmp_path / f"{room}_{shift}.yaml"
        study.write_text(f"""
name: oc-{room}-{shift.replace('_', '-')}
recipe: {ROOT / f'recipes/overcooked/{room}/{shift}.yaml'}
teacher: {{recipe: {ROOT / f'recipes/overcooked/{room}/{teacher}.yaml'}, set: {{{tiny}, energy.ood_episodes: 2}}}}
set: {{{tiny}}}
grids:
  - {grid}
""")
        res = ebtl("study", "run", study, "--db", db)
        assert res.exit_code == 0, res.output
        studies.append(study)
    out = tmp_path / "r"
    res = ebtl("report", "paper", *studies, "--out", out, "--db", db)
    assert res.exit_code == 0, res.output
    md = (out / "report.md").read_text()
    part = md[md.index("## Energy scores and returns across the transfer setups"):]
    part = part[:part.index("\n## ")]
    assert json.loads((out / "figures" / "setups.layout.json").read_text())["panels"] == 6   # 3 setups x 2 rows
    # the paper's order: Simple Room (Fig. 6) by covariate shift, then Ring Room (Fig. 7)
    table = part[part.index("| setup |"):]
    assert table.index("Simple Room, Recipe 2→3") < table.index("Simple Room, Recipe 1→3") < table.index("Ring Room")
    c7 = part[part.index("(C7)"):part.index("(C8)")]
    assert re.search(r"Simple Room \(plain teacher\)[^;]*: KL", c7)                       # the trend over two setups
    c8 = part[part.index("**We measure**", part.index("(C8)")):]
    c8 = c8[:c8.index("\n")]
    assert "Ring Room, Recipe 1→3" in c8 and "1 of the Ring Room's three setups measured here" in c8
    assert len(set(re.findall(r"EBTL q=(0\.[25]) ", c8))) == 1                              # EBTL's best q only
    assert c8.count("Action advising") == 3 and c8.count("EBTL q=") == 2   # its slope, its spread, the F test of the two
    assert "F test p = " in c8


@pytest.mark.slow
def test_pooled_teacher_seeds_say_whose_energy_the_setups_figure_shows(tmp_path, monkeypatch):
    """With --pool-teacher-seeds the setups figure's returns pool two teachers' students, while its energy
    scores (the energy item stays per teacher run) are the first teacher's: C7 says so."""
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'oc.db'}"
    tiny = ("env.num_envs: 4, ppo.batch_size: 400, ppo.minibatch_size: 200, ppo.epochs: 1, train.steps: 800, "
            "train.eval_episodes: 2, train.eval_every: 400, train.record_steps: true")
    study = tmp_path / "oc.yaml"
    study.write_text(f"""
name: oc-pooled
recipe: {ROOT / 'recipes/overcooked/simple/recipe_1to3.yaml'}
teacher: {{recipe: {ROOT / 'recipes/overcooked/simple/teacher_o.yaml'}, set: {{{tiny}, energy.ood_episodes: 2}}}}
set: {{{tiny}}}
grids:
  - {{transfer.method: [none, ebtl], seed: [0], teacher.seed: [0, 1]}}
""")
    res = ebtl("study", "run", study, "--db", db)
    assert res.exit_code == 0, res.output
    res = ebtl("report", "paper", study, "--out", tmp_path / "r", "--db", db, "--pool-teacher-seeds")
    assert res.exit_code == 0, res.output
    md = (tmp_path / "r" / "report.md").read_text()
    part = md[md.index("## Energy scores and returns across the transfer setups"):]
    c7 = part[part.index("(C7)"):part.index("\n- **Verdict", part.index("(C7)"))]
    assert "(its own students only, 1 of 2 pooled teacher seeds)" in c7


def test_curves_fill_for_one_method_in_two_settings(tmp_path, monkeypatch):
    """An ablation of one method's setting (fine-tuning frozen vs not) is two configurations: the
    curves item draws and tables both, instead of asking for EBTL and a baseline; one configuration
    alone still says what to run."""
    import numpy as np
    import pandas as pd
    from ebtl_core.analysis import evalcurves
    from ebtl_core.analysis.paper import item_curves

    class Store:
        def get_run(self, run_id):
            return {"name": f"teacher-{run_id}"}
    monkeypatch.setattr(evalcurves, "curves", lambda store, runs, key="mean_return": (
        np.array([0, 50, 100]), np.tile([0.2, 0.5, 0.9], (len(runs), 1))))
    rows = [{"id": i, "name": f"ft-{frozen}-s{s}", "env": "e", "family": "minigrid", "method": "finetune",
             "q": np.nan, "decay": np.nan, "variant": f"freeze_trunk={frozen}", "seed": s, "teacher": 7,
             "steps": 100, "setting": "", "auc": 0.3 if frozen else 0.8, "final_return": 0.5}
            for i, (frozen, s) in enumerate([(f, s) for f in (True, False) for s in (0, 1, 2)])]
    table = pd.DataFrame(rows)
    sec = item_curves(Store(), table, table.rename(columns={"teacher": "teacher_run_id"}), "e", tmp_path,
                      lambda args: "", "minigrid")
    assert not sec.missing and len(sec.rows) == 2 and sec.figures
    assert {r["configuration"] for r in sec.rows} == {"Fine-tuning, freeze_trunk=True", "Fine-tuning, freeze_trunk=False"}
    one = table[table["variant"] == "freeze_trunk=True"]
    assert "two configurations" in item_curves(Store(), one, one, "e", tmp_path, lambda args: "", "minigrid").missing


def test_regularisation_differences_leave_out_no_transfer_which_asks_no_teacher():
    """No transfer's runs stand beside a plain and an energy teacher alike (shared): their difference is
    0 by construction, never a row; with nothing else paired the section says C4 is not tested."""
    import pandas as pd
    from ebtl_core.analysis.paper import _regularisation_differences
    none = [{"method": "none", "q": float("nan"), "decay": float("nan"), "teacher": f"t{reg}", "regularised": reg,
             "auc": 0.5 + 0.01 * s} for reg in (False, True) for s in range(3)]
    by = ["method", "q", "decay", "teacher", "regularised"]
    text = _regularisation_differences(pd.DataFrame(none), by)
    assert "| none |" not in text and "not tested" in text
    ebtl = [{**r, "method": "ebtl", "q": 0.2, "decay": 0.5, "auc": r["auc"] + 0.2 * r["regularised"]} for r in none]
    text = _regularisation_differences(pd.DataFrame(none + ebtl), by)
    assert "| ebtl |" in text and "| none |" not in text and "0.200 [" in text
