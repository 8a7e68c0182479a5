"""The one per-run table (ebtl_core/analysis/frame.py): q from the run's stored quantile only, the env
family from the stored recipe, the same results `report compare`, `report paper` and `export` read; a
teacher's head saturation read from its recorded metric ("not recorded" in an older database)."""
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _runs(store):
    from ebtl_core.recipe import load_recipe
    t = load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
    tid = store.create_run(kind="teacher", name="t", env="minigrid-alt_goal-source", seed=0, recipe_text=t.to_yaml(),
                           recipe_hash=t.hash(), total_steps=100)
    store.add_evaluation(tid, 100, episodes=2, mean_return=1.0, std_return=0.0, success_rate=1.0)
    store.add_ood_scores(tid, np.array([3.0, 1.0]), np.array([1, 0]))
    store.set_status(tid, "finished")
    for method, q in (("none", None), ("aa", -1.0), ("ebtl", 0.3)):
        # the recipe says q = 0.2 for ebtl; the run's stored field (what the method resolved) says 0.3
        r = load_recipe(ROOT / "recipes/minigrid/alt_goal/transfer.yaml", [f"transfer.method={method}"])
        rid = store.create_run(kind="transfer", name=method, env="minigrid-alt_goal-target", seed=0, method=method,
                               teacher_run_id=tid, recipe_text=r.to_yaml(), recipe_hash=r.hash(), total_steps=100)
        for step, ret in ((0, 0.0), (100, 1.0)):
            store.add_evaluation(rid, step, episodes=2, mean_return=ret, std_return=0.0, success_rate=ret)
        store.update_run(rid, current_step=100, quantile=q)
        store.set_status(rid, "finished")
    return tid


def test_run_frame_reads_q_from_the_stored_field_and_the_family_from_the_recipe(tmp_path):
    from ebtl_core.analysis.columns import results_of
    from ebtl_core.analysis.frame import run_frame
    from ebtl_core.analysis.paper import run_table
    from ebtl_core.analysis.tables import run_summaries
    from ebtl_core.store import Store
    with Store.open(f"sqlite:///{tmp_path / 'f.db'}") as store:
        _runs(store)
        runs = store.list_runs(kind="transfer")
        frame = run_frame(store, runs).set_index("method")
        summaries = run_summaries(store, runs).set_index("method")
        table = run_table(store, runs).set_index("method")
        exported = {m: results_of(store, int(frame.loc[m, "id"]), ["auc", "final_return"]) for m in frame.index}
    assert frame.loc["ebtl", "q"] == 0.3 and frame.loc["aa", "q"] == -1.0 and np.isnan(frame.loc["none", "q"])
    assert set(frame["family"]) == {"minigrid"} and frame.loc["ebtl", "decay"] == 0.5
    for m in ("none", "aa", "ebtl"):   # every reader gives the same q and AUC
        assert summaries.loc[m, "auc"] == table.loc[m, "auc"] == frame.loc[m, "auc"] == exported[m]["auc"] == 0.5
        assert (summaries.loc[m, "q"] == table.loc[m, "q"]) or np.isnan(table.loc[m, "q"])


def test_teachers_table_says_not_recorded_where_the_teacher_predates_the_metric(tmp_path):
    from ebtl_core.analysis.frame import HEAD_SATURATION
    from ebtl_core.analysis.paper import item_teachers
    from ebtl_core.store import Store
    with Store.open(f"sqlite:///{tmp_path / 'f.db'}") as store:
        tid = _runs(store)
        teachers = store.list_runs(kind="teacher")
        sec = item_teachers(store, teachers, lambda a: "ebtl")
        assert sec.rows[0]["policy-head tanh saturation [95% CI]"] == "not recorded"
        store.add_metrics(tid, 100, {HEAD_SATURATION: 0.25})
        sec = item_teachers(store, teachers, lambda a: "ebtl")
        assert sec.rows[0]["policy-head tanh saturation [95% CI]"] == "0.250" and sec.rows[0]["collapsed"] == "0/1"


def test_the_runner_and_analysis_name_the_metric_alike():
    from ebtl_core.analysis.frame import HEAD_SATURATION
    from ebtl_core.runner import HEAD_SATURATION as RUNNER
    assert HEAD_SATURATION == RUNNER


def test_gate_rates():
    from ebtl_core.analysis.metrics import gate_rates
    r = gate_rates([1.0, 2.0, 3.0, 4.0], [True, True, False, False], 2.0)
    # phi >= 2 lets through states 2-4: one of the two familiar, both unfamiliar
    assert r == pytest.approx({"familiar_in": 0.5, "unfamiliar_in": 1.0, "precision": 1 / 3, "base_rate": 0.5})


def test_tables_of_a_teachers_only_study_name_no_transfer_horizon(tmp_path):
    """energy_margins-like studies have teachers only: their training steps are the teachers', never a
    "transfer horizon"; the hyperparameter table names normalize_advantage."""
    import pandas as pd

    from ebtl_core.analysis.paper import item_tables
    from ebtl_core.store import Store
    with Store.open(f"sqlite:///{tmp_path / 'f.db'}") as store:
        _runs(store)
        sec = item_tables(store, pd.DataFrame(), store.list_runs(kind="teacher"), lambda args: "ebtl " + " ".join(args))
    assert "Transfer horizons" not in sec.body and "No transfer runs in these studies" in sec.body
    assert "| training steps |" in sec.body.replace("| seed | training steps |", "| training steps |")
    assert "normalize_advantage" in sec.body


def test_a_study_description_keeps_its_indented_list_lines_and_stops_at_the_commands():
    from ebtl_core.analysis.page import _description
    text = ("# Two teachers:\n# - the plain one: best cell q = 0.7\n#   (docs/results.md); so only the rule differs;\n"
            "# - a gap teacher.\n#   ebtl study run studies/x.yaml --jobs 2\n# after the command\nname: x\n")
    assert _description(text) == ("Two teachers: - the plain one: best cell q = 0.7 (docs/results.md); so only the "
                                   "rule differs; - a gap teacher.")


def test_network_layers_follow_one_forward_pass_and_the_figure_joins_activations():
    """The networks item (appendix Fig. 8) from a run's stored recipe: the layers a forward pass runs,
    their shapes and parameter counts, the total in the label; one entry per distinct network."""
    import yaml

    from ebtl_core.analysis.paper import _network_boxes
    from ebtl_core.recipe import load_recipe
    from ebtl_core.render import network_layers
    recipe = load_recipe("recipes/minigrid/alt_goal/teacher.yaml")
    run = {"id": 1, "env": "minigrid-alt_goal-source", "recipe_text": yaml.safe_dump(recipe.model_dump(mode="json"))}
    (label, rows), = network_layers([run, {**run, "id": 2}])   # the same network twice: one entry
    assert label == "grid_conv: 9x9x3 observation, 7 actions, 43,960 parameters"
    assert sum(r["params"] for r in rows) == 43_960
    assert [r["layer"] for r in rows if r["part"] == "policy head"] == ["linear 256→64", "Tanh", "linear 64→7"]
    assert rows[0] == {"part": "input", "layer": "observation", "shape": (9, 9, 3), "params": 0}
    boxes = _network_boxes(rows)
    assert boxes["trunk"][-1] == ("conv 32→64, 2x2, ReLU, flatten", "256", 8256)
    assert [b[0] for b in boxes["value head"]] == ["linear 256→64, Tanh", "linear 64→1"]


def test_a_network_whose_forward_pass_fails_is_left_out_not_the_report():
    from torch import nn

    from ebtl_core.render import _forward_layers

    class Broken(nn.Module):
        trunk = nn.Identity()

        def inputs(self, obs):
            return obs

        def forward(self, obs):
            raise RuntimeError("cannot run")
    net = Broken()
    net.layer = nn.Linear(2, 2)
    try:
        _forward_layers(net, (2,), 2)
    except RuntimeError:
        pass
    assert not net.layer._forward_hooks   # the hooks are removed whatever happens
