import numpy as np
import pandas as pd
import pytest

from ebtl_core.analysis.metrics import aggregate, curve_auc, final_return, guidance_summary


def test_auc_is_mean_return_over_training_by_trapezoids():
    evals = pd.DataFrame({"step": [0, 100, 300], "mean_return": [0.0, 1.0, 1.0]})
    # (0.5 * 100 * 1 + 200 * 1) / 300
    assert curve_auc(evals) == pytest.approx(250 / 300)
    assert curve_auc(evals.iloc[[2, 0, 1]]) == pytest.approx(250 / 300)  # order does not matter
    assert curve_auc(evals, horizon=100) == pytest.approx(0.5)
    assert np.isnan(curve_auc(evals.iloc[:0]))
    assert final_return(evals) == 1.0


def test_guidance_summary_counts_correct_guidance():
    steps = pd.DataFrame({"guided": [True, True, True, False, False], "familiar": [True, False, True, True, False]})
    g = guidance_summary(steps)
    assert g["guided"] == 3 and g["guided_fraction"] == pytest.approx(0.6)
    assert g["correct_rate"] == pytest.approx(2 / 3)
    assert g["familiar_fraction"] == pytest.approx(0.6)
    none = guidance_summary(pd.DataFrame({"guided": [None, None], "familiar": [True, False]}))
    assert none["guided"] == 0 and np.isnan(none["correct_rate"])


def test_aggregate_over_seeds():
    per_run = pd.DataFrame({"method": ["a", "a", "b"], "auc": [0.2, 0.4, 0.9]})
    out = aggregate(per_run, ["method"], ["auc"]).set_index("method")
    assert out.loc["a", "auc_mean"] == pytest.approx(0.3)
    assert out.loc["a", "auc_std"] == pytest.approx(np.std([0.2, 0.4], ddof=1))
    assert out.loc["a", "seeds"] == 2 and out.loc["b", "seeds"] == 1
    assert list(out.columns) == ["auc_mean", "auc_std", "seeds"]


def test_a_stored_recipe_older_than_a_key_reads_as_its_default():
    """A run stored before `train.eval_actions` / `env.engine` existed held their defaults: it groups
    with a new run at the defaults (no blank column); `train.population` never makes another group."""
    import yaml

    from ebtl_core.analysis.config import flat_config
    from ebtl_core.analysis.tables import config_of, varying_keys
    from ebtl_core.recipe import load_recipe

    new = load_recipe("recipes/minigrid/alt_goal/transfer.yaml")
    old = yaml.safe_load(new.to_yaml())
    del old["train"]["eval_actions"], old["train"]["population"], old["env"]["engine"], old["env"]["reward"]
    pop = load_recipe("recipes/minigrid/alt_goal/transfer.yaml", ["train.population=4"])
    greedy = load_recipe("recipes/minigrid/alt_goal/transfer.yaml", ["train.eval_actions=greedy"])
    assert flat_config(yaml.safe_dump(old))["train.eval_actions"] == "sample"
    assert flat_config(yaml.safe_dump(old))["env.engine"] == "native"
    configs = [config_of({"recipe_text": text, "teacher_run_id": 1})
               for text in (new.to_yaml(), yaml.safe_dump(old), pop.to_yaml())]
    assert configs[0] == configs[1] == configs[2]
    assert varying_keys(configs) == []
    assert varying_keys([*configs, config_of({"recipe_text": greedy.to_yaml(), "teacher_run_id": 1})]) == [
        "train.eval_actions"]


def test_students_of_teacher_seeds_pool_only_when_asked(tmp_path):
    """`report compare --pool-teacher-seeds`: students whose teachers differ only in the seed are seeds
    of one group; a teacher of other margins stays apart; without the option every teacher run is apart."""
    from ebtl_core.analysis.tables import compare_methods, run_summaries
    from ebtl_core.recipe import load_recipe
    from ebtl_core.store import Store

    with Store.open(f"sqlite:///{tmp_path / 'p.db'}") as store:
        for seed, m_in, auc in ((0, 12, 0.8), (1, 12, 0.6), (0, 10, 0.3)):
            t = load_recipe("recipes/minigrid/alt_goal/teacher.yaml", [f"seed={seed}", f"energy.m_in={m_in}"])
            tid = store.create_run(kind="teacher", name=f"t{m_in}-{seed}", env="minigrid-alt_goal-source", seed=seed,
                                   recipe_text=t.to_yaml(), recipe_hash=t.hash(), total_steps=1)
            s = load_recipe("recipes/minigrid/alt_goal/transfer.yaml", [f"seed={seed}"])
            sid = store.create_run(kind="transfer", name=f"s{m_in}-{seed}", env="minigrid-alt_goal-target", seed=seed,
                                   method="ebtl", teacher_run_id=tid, recipe_text=s.to_yaml(), recipe_hash=s.hash(),
                                   total_steps=100)
            for step in (0, 100):
                store.add_evaluation(sid, step, episodes=2, mean_return=auc, std_return=0.0)
            store.update_run(sid, current_step=100)
        runs = store.list_runs(kind="transfer")
        apart = compare_methods(run_summaries(store, runs, guidance=False))
        pooled = compare_methods(run_summaries(store, runs, guidance=False, pool_teacher_seeds=True))
    assert len(apart) == 3 and set(apart["seeds"]) == {1}
    assert sorted(zip(pooled["teacher_config"], pooled["seeds"], pooled["auc_mean"].round(3))) == [
        ("energy.m_in=10.0", 1, 0.3), ("energy.m_in=12.0", 2, 0.7)]


def test_compare_gives_the_paper_reports_t_intervals_with_shares_cut_to_0_1():
    """`report compare` and `report paper` give one interval for one group: the 95% t interval (it holds
    its coverage at 3 seeds, where a percentile bootstrap is [min, max]); a share's is cut to [0, 1]."""
    import pandas as pd
    from ebtl_core.analysis import stats
    from ebtl_core.analysis.tables import compare_methods

    auc, rate = [0.30, 0.55, 0.40], [0.05, 0.90, 0.95]
    summaries = pd.DataFrame({"id": [1, 2, 3], "name": ["a", "b", "c"], "env": "e", "method": "ebtl", "q": 0.2,
                              "seed": [0, 1, 2], "teacher": 7, "steps": 100, "group": "g", "auc": auc, "final_return": auc,
                              "correct_rate": rate})
    row = compare_methods(summaries).iloc[0]
    assert (row["auc_mean"], row["auc_mean_low"], row["auc_mean_high"]) == stats.interval(auc, "mean", method="t")
    assert row["auc_mean_low"] < min(auc)    # wider than [min, max]
    assert (row["correct_rate_mean_low"], row["correct_rate_mean_high"]) == (0.0, 1.0)
    _, low, high = stats.interval(rate, "mean", method="t")
    assert low < 0 and high > 1.0   # the cut, not the data, keeps it in [0, 1]
    # the AUC is cut to the range of its family's evaluation return, where the runs' families agree
    low_auc = [0.02, 0.30, 0.04]
    minigrid = compare_methods(summaries.assign(family="minigrid", auc=low_auc)).iloc[0]
    assert stats.interval(low_auc, "mean", method="t")[1] < 0 and minigrid["auc_mean_low"] == 0.0
    mixed = compare_methods(summaries.assign(family=["minigrid", "minigrid", "elsewhere"], auc=low_auc)).iloc[0]
    assert mixed["auc_mean_low"] < 0    # no one range to cut to
