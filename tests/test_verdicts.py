"""The report's verdicts follow from the data by their stated rules (ebtl_core/analysis/verdicts.py)."""
import numpy as np
import pandas as pd
import pytest

from ebtl_core.analysis import verdicts
from ebtl_core.analysis.claims import markdown


def _grid(aucs: dict[float, list[float]]) -> pd.DataFrame:
    return pd.DataFrame([{"teacher": "t", "decay": 0.5, "q": q, "seed": s, "auc": a, "none_auc": 0.5}
                         for q, values in aucs.items() for s, a in enumerate(values)])


def test_mountain_agrees_only_with_an_inner_peak_and_a_detectable_fall():
    peak = _grid({0.0: [0.5] * 5, 0.5: [0.9, 0.91, 0.92, 0.9, 0.93], 0.9: [0.6, 0.61, 0.6, 0.62, 0.6]})
    assert verdicts.mountain(peak, ["teacher", "decay"]).verdict == "agrees"
    rising = _grid({0.0: [0.5] * 5, 0.5: [0.6] * 5, 0.9: [0.7] * 5})
    v = verdicts.mountain(rising, ["teacher", "decay"])
    assert v.verdict == "disagrees" and "highest at the largest q (0.9)" in v.measured
    flat = _grid({0.0: [0.5, 0.6, 0.5], 0.5: [0.7, 0.5, 0.6], 0.9: [0.6, 0.5, 0.6]})
    assert verdicts.mountain(flat, ["teacher", "decay"]).verdict == "inconclusive"
    assert verdicts.mountain(_grid({0.2: [0.5, 0.6]}), ["teacher", "decay"]) is None   # one q: no shape to test


def test_beats_none_pairs_by_seed_and_names_the_selection_bias():
    v = verdicts.beats_none(_grid({0.2: [0.7, 0.71, 0.72, 0.73, 0.74, 0.75]}), ["teacher", "decay"])
    assert v.verdict == "agrees" and "biased" not in v.measured
    v = verdicts.beats_none(_grid({0.2: [0.5, 0.52, 0.49], 0.5: [0.51, 0.5, 0.5]}), ["teacher", "decay"])
    assert v.verdict == "inconclusive" and "the best of 2 cells" in v.measured


def test_a_comparison_reads_the_t_interval_and_the_permutation_test_where_it_can_decide():
    from ebtl_core.analysis.claims import compare, decided
    # 3 pairs: the exact test's smallest p is 0.25, so the interval decides alone (as C6 always did)
    v = verdicts.beats_none(_grid({0.2: [0.35, 0.34, 0.36]}), ["teacher", "decay"])
    assert v.verdict == "disagrees" and "p = 0.250" in v.measured and "0.25 at 3" in v.rule
    # where the test can reach p < 0.05, an interval clear of 0 with p >= 0.05 is not enough
    assert decided(0.01, 0.2, 0.06, 0.03) == 0 and decided(0.01, 0.2, 0.03, 0.03) == 1
    assert decided(-0.2, -0.01, 0.5, 0.0625) == -1 and decided(-0.2, 0.01, 0.0, 0.002) == 0
    # unpaired, 3 vs 3: the smallest p is 2 / C(6, 3) = 0.10, so Welch's interval decides alone
    c = compare([0.50, 0.51, 0.52], [0.70, 0.71, 0.72])
    assert c.sign == 1 and abs(c.p - 0.1) < 1e-9 and c.low > 0
    # 5 vs 5 apart by far more than their spread: both the interval and the test decide
    assert compare([0.5, 0.51, 0.52, 0.5, 0.49], [0.3, 0.31, 0.29, 0.3, 0.32]).sign == -1
    assert compare([0.5, 0.6, 0.4], [0.52, 0.621, 0.419]).sign == 0   # unpaired, the spread swamps it
    assert compare([0.5, 0.6, 0.4], [0.52, 0.621, 0.419], paired=True).sign == 1   # paired: every seed up by ~0.02
    # a tied seed (its two values equal) cannot be swapped: 6 pairs reach no lower p than 5 would,
    # so the interval decides alone, as it does without that seed
    a, b = [0.30, 0.31, 0.29, 0.33, 0.30, 0.32], [0.30, 0.36, 0.35, 0.37, 0.35, 0.39]
    assert compare(a, b, paired=True).sign == 1 == compare(a[1:], b[1:], paired=True).sign
    assert compare([0.1, 0.2], [0.1, 0.2, 0.3], paired=False).sign == 0
    with pytest.raises(ValueError):
        compare([0.1, 0.2], [0.1, 0.2, 0.3], paired=True)


def test_margin_test_that_passes_with_nothing_separated_is_vacuous():
    tests = pd.DataFrame({"anova_p": [0.96, 0.7], "kruskal_p": [0.5, 0.3]})
    v = verdicts.margins(tests, {"(10, 15)": [0.49, 0.51, 0.5], "(12, 14)": [0.5, 0.52, 0.48]})
    assert v.verdict == "vacuous"
    v = verdicts.margins(tests, {"(12, 8)": [0.95, 0.97, 0.99], "(10, 15)": [0.5, 0.52, 0.48]})
    assert v.verdict == "agrees"
    assert verdicts.margins(pd.DataFrame({"anova_p": [0.01], "kruskal_p": [0.2]}), {}).verdict == "disagrees"


def test_regularisation_says_when_no_baseline_ran_with_both_teachers():
    rows = [{"method": "ebtl", "q": 0.2, "decay": 0.5, "teacher": f"t{reg}", "regularised": reg, "auc": a}
            for reg, values in ((False, [0.3, 0.31, 0.32]), (True, [0.6, 0.61, 0.62])) for a in values]
    v = verdicts.regularisation(pd.DataFrame(rows), ["method", "q", "decay"])
    assert v.verdict == "agrees in part"
    assert "untested" in v.measured
    block = markdown([v])
    assert "**The paper claims** (C4)" in block and "**We measure**" in block
    assert 'docs/results.md, section "The paper\'s claims, measured" (the ebtl repository)' in block   # no href: a path
    assert "](../../results.md#the-papers-claims-measured)" in markdown([v], "../../results.md")


def test_regularisation_that_helps_a_baseline_but_not_measurably_ebtl_disagrees_in_part():
    def rows(method, plain, energy):
        return [{"method": method, "q": 0.2, "decay": 0.5, "teacher": f"t{reg}", "regularised": reg, "auc": a}
                for reg, values in ((False, plain), (True, energy)) for a in values]
    ebtl_flat = rows("ebtl", [0.60, 0.70, 0.65], [0.62, 0.72, 0.64])   # its interval holds 0
    helped = rows("finetune", [0.30, 0.31, 0.32], [0.60, 0.61, 0.62])
    hurt = rows("aa", [0.60, 0.61, 0.62], [0.30, 0.31, 0.32])
    keys = ["method", "q", "decay"]
    ebtl_up = rows("ebtl", [0.30, 0.31, 0.32], [0.60, 0.61, 0.62])
    ebtl_down = rows("ebtl", [0.60, 0.61, 0.62], [0.30, 0.31, 0.32])
    # each interval a part: EBTL helped agrees, a baseline helped disagrees, a baseline hurt is not helped
    assert verdicts.regularisation(pd.DataFrame(ebtl_up + hurt), keys).verdict == "agrees"
    assert verdicts.regularisation(pd.DataFrame(ebtl_up + helped), keys).verdict == "mixed"
    assert verdicts.regularisation(pd.DataFrame(ebtl_flat + helped), keys).verdict == "disagrees in part"
    assert verdicts.regularisation(pd.DataFrame(ebtl_flat + hurt), keys).verdict == "agrees in part"
    assert verdicts.regularisation(pd.DataFrame(ebtl_down + helped), keys).verdict == "disagrees"
    assert verdicts.regularisation(pd.DataFrame(ebtl_flat), keys).verdict == "inconclusive"
    # EBTL-auto is one of ours, never a baseline: its gain with EBTL's flat is agreement in part
    auto_up = [{**r, "method": "ebtl_auto"} for r in ebtl_up]
    assert verdicts.regularisation(pd.DataFrame(ebtl_flat + auto_up), keys).verdict == "agrees in part"
    assert verdicts.regularisation(pd.DataFrame(helped), keys).verdict == "not tested"


def test_a_page_links_results_md_relative_to_where_it_is_written(tmp_path):
    from ebtl_core.analysis.claims import results_href
    (tmp_path / "repo" / "docs" / "report" / "x").mkdir(parents=True)
    (tmp_path / "repo" / "docs" / "results.md").write_text("# Results\n")
    assert results_href(tmp_path / "repo" / "docs" / "report" / "x") is None   # no ebtl project around it
    (tmp_path / "repo" / "pyproject.toml").write_text('[project]\nname = "ebtl"\n')
    assert results_href(tmp_path / "repo" / "docs" / "report" / "x") == "../../results.md"
    assert results_href(tmp_path / "repo" / "docs") == "results.md"
    assert results_href(tmp_path / "elsewhere") is None   # outside a checkout: no link that would break


def _config(method: str, aucs: list[float], finals: list[float]):
    return method, pd.DataFrame({"seed": range(len(aucs)), "auc": aucs, "final": finals}), None


def test_c6_needs_ebtl_above_the_best_baseline_in_auc_and_final_value_in_all_six_setups():
    ahead = {"Simple Room, Recipe 1→3, teacher t": {
        "EBTL": _config("ebtl", [3.0, 3.1, 3.2, 3.05, 3.15], [5.0, 5.1, 5.2, 5.05, 5.15]),
        "EBTL-auto": _config("ebtl_auto", [9.0, 9.1, 9.2, 9.05, 9.15], [9.0, 9.1, 9.2, 9.05, 9.15]),   # no baseline
        "No transfer": _config("none", [1.0, 1.1, 1.2, 1.05, 1.15], [2.0, 2.1, 2.2, 2.05, 2.15]),
        "Action advising": _config("aa", [2.0, 2.1, 2.2, 2.05, 2.15], [1.0, 1.1, 1.2, 1.05, 1.15])}}
    v = verdicts.outperforms_everywhere(ahead)
    assert v.verdict == "agrees in part" and "1 of the paper's six setups" in v.measured   # one setup of six
    assert "EBTL-auto" not in v.measured and "the best of 2 baseline configurations" in v.measured
    assert "no Fine-tuning, Kickstarting, JumpStart RL runs here" in v.measured     # baselines not run are named
    every = {**ahead["Simple Room, Recipe 1→3, teacher t"],
             **{name: _config(m, [2.0, 2.1, 2.2, 2.05, 2.15], [1.0, 1.1, 1.2, 1.05, 1.15])
                for m, name in (("finetune", "Fine-tuning"), ("ksrl", "Kickstarting"), ("jsrl", "JSRL"))}}
    paper = [(r, s) for r in verdicts.PAPER_ROOMS for s in verdicts.PAPER_SETUPS]
    six = {f"{r}, {s}, teacher t{j}": every for r, s in paper for j in range(2)}
    where = {f"{r}, {s}, teacher t{j}": {"room": r, "setup": s, "ran": 20e6, "horizon": 20e6} for r, s in paper for j in range(2)}
    v = verdicts.outperforms_everywhere(six, where)
    assert v.verdict == "agrees" and "6 of the paper's six setups" in v.measured      # two teachers: still six setups
    assert verdicts.outperforms_everywhere(six).verdict == "agrees"                    # without `where`: by label
    # a reduced horizon, a missing baseline, a setup the paper does not have: each leaves the claim in part
    short = {n: {**w, "ran": 5e6} for n, w in where.items()}
    v = verdicts.outperforms_everywhere(six, short)
    assert v.verdict == "agrees in part" and "at 5M of the 20M-step schedule (25%)" in v.measured
    missing = {n: {k: c for k, c in cfg.items() if c[0] != "jsrl"} for n, cfg in six.items()}
    assert verdicts.outperforms_everywhere(missing, where).verdict == "agrees in part"
    other = {**where, next(iter(where)): {"room": "Simple Room", "setup": "Recipe 1→2", "ran": 20e6, "horizon": 20e6}}
    other = {n: w for n, w in other.items() if not n.endswith("t1")}
    v = verdicts.outperforms_everywhere({n: six[n] for n in other}, other)
    assert v.verdict == "agrees in part" and "5 of the paper's six setups" in v.measured
    # EBTL's configuration is chosen once, by AUC: the one with the higher final value but lower AUC is not used
    two = {"s": {"EBTL q=0.5": _config("ebtl", [3.0, 3.1, 3.2], [0.5, 0.6, 0.7]),
                 "EBTL q=0.2": _config("ebtl", [2.5, 2.6, 2.7], [9.0, 9.1, 9.2]),
                 "No transfer": _config("none", [1.0, 1.1, 1.2], [2.0, 2.1, 2.2])}}
    v = verdicts.outperforms_everywhere(two)
    assert v.verdict == "mixed" and "final EBTL q=0.5 0.60" in v.measured
    # the best baseline is chosen per value: AA's AUC beats EBTL's, its final value does not
    behind = {"s": {"EBTL": _config("ebtl", [1.0, 1.1, 1.2, 1.05, 1.15], [5.0, 5.1, 5.2, 5.05, 5.15]),
                    "Action advising": _config("aa", [2.0, 2.1, 2.2, 2.05, 2.15], [1.0, 1.1, 1.2, 1.05, 1.15])}}
    assert verdicts.outperforms_everywhere(behind).verdict == "mixed"
    # 3 seeds (the issue's): the seed-paired t interval decides where a permutation test could not (p >= 0.1)
    three = {"s": {k: (m, v.iloc[:3], r) for k, (m, v, r) in ahead["Simple Room, Recipe 1→3, teacher t"].items()}}
    v = verdicts.outperforms_everywhere(three)
    assert v.verdict == "agrees in part" and "3 pairs" in v.measured
    # pairs by seed: a seed-to-seed swing that both share does not hide a steady gain
    swing = {"s": {"EBTL": _config("ebtl", [1.1, 3.1, 0.6], [5.1, 7.1, 4.6]),
                   "No transfer": _config("none", [1.0, 3.0, 0.5], [5.0, 7.0, 4.5])}}
    v = verdicts.outperforms_everywhere(swing)
    assert v.verdict == "agrees in part" and "same seed, 0.100 [" in v.measured
    noisy = {"s": {"EBTL": _config("ebtl", [1.5, 2.0, 0.1], [1.5, 2.0, 0.1]),
                   "No transfer": _config("none", [1.0, 3.0, 0.5], [1.0, 3.0, 0.5])}}
    assert verdicts.outperforms_everywhere(noisy).verdict == "inconclusive"
    # a real spread of paired differences: the interval clears 0 below (disagrees) at 3 seeds
    below = {"s": {"EBTL": _config("ebtl", [0.5, 0.9, 0.2], [0.5, 0.9, 0.2]),
                   "Fine-tuning": _config("finetune", [1.2, 1.5, 1.0], [1.2, 1.5, 1.0])}}
    assert verdicts.outperforms_everywhere(below).verdict == "disagrees"
    # a configuration with no values yet (no evaluation recorded) is never the "best": the next one is
    empty = ("finetune", pd.DataFrame({"seed": [0, 1, 2], "auc": [np.nan] * 3, "final": [np.nan] * 3}), None)
    v = verdicts.outperforms_everywhere({"s": {"Fine-tuning": empty, **below["s"]}})
    assert v.verdict == "disagrees" and "(Fine-tuning) 1.23" in v.measured
    v = verdicts.outperforms_everywhere({"s": {"EBTL q=0.9": _config("ebtl", [0.6, 1.0, 0.3], [0.6, 1.0, 0.3]), **below["s"]}})
    assert "EBTL's best of 2 configurations by AUC" in v.measured and "EBTL q=0.9" in v.measured
    one_pair = {"s": {"EBTL": _config("ebtl", [5.0, 5.1], [5.0, 5.1]),
                      "No transfer": ("none", pd.DataFrame({"seed": [1, 7], "auc": [1.0, 1.1], "final": [1.0, 1.1]}), None)}}
    assert verdicts.outperforms_everywhere(one_pair).verdict == "inconclusive"   # seeds 0, 1 vs 1, 7: one pair
    assert verdicts.outperforms_everywhere({"s": {"No transfer": _config("none", [1.0, 2.0], [1.0, 2.0])}}) is None


def _column(setup, shift, aurocs, kl, familiar_shift=0.0, room="Simple Room", regularised=True, teacher="a"):
    return {"name": f"{room}, {setup}, teacher {teacher}", "room": room, "setup": setup, "shift": shift,
            "regularised": regularised, "aurocs": aurocs, "kl": {"target": kl}, "familiar_shift": familiar_shift}


def test_c7_recipe_shifts_separate_the_layout_shift_blurs_and_the_kl_rises_with_the_shift():
    r23 = _column("Recipe 2→3", (0, 1), [0.9, 0.92, 0.91], 0.1)
    r13 = _column("Recipe 1→3", (0, 2), [0.8, 0.82, 0.81], 0.3)
    lay = _column("Recipe+Layout 2→2", (1, 0), [0.6, 0.62, 0.58], 0.8, familiar_shift=-1.2)
    lay_b = {**lay, "name": "Simple Room, Recipe+Layout 2→2, teacher b", "kl": {"target": 1.0}}   # two teachers: their mean
    v = verdicts.bimodal_and_shift([r23, r13, lay, lay_b])
    assert v.verdict == "agrees", v.measured
    assert "Recipe 2→3 0.100 < Recipe 1→3 0.300 < Recipe+Layout 2→2 0.900" in v.measured
    assert "AUROC minus the recipe shifts' -0.2" in v.measured and "-1.20 source SDs" in v.measured
    # the layout shift is not required to separate: an AUROC near 0.5 there is the paper's blur
    blurred = {**lay, "aurocs": [0.5, 0.52, 0.49]}
    assert verdicts.bimodal_and_shift([r23, r13, blurred]).verdict == "agrees"
    # ... but a layout shift that separates better than the recipe shifts, familiar states higher, disagrees
    sharper = {**lay, "aurocs": [0.97, 0.98, 0.99], "familiar_shift": 0.5}
    assert verdicts.bimodal_and_shift([r23, r13, sharper]).verdict == "mixed"
    # two setups: agreement is partial (the trend over three shifts is not tested whole); a fall disagrees
    v = verdicts.bimodal_and_shift([r23, r13])
    assert v.verdict == "agrees in part" and "two setups" in v.measured
    falling = [r23, {**lay, "kl": {"target": 0.05}}]
    assert verdicts.bimodal_and_shift(falling).verdict == "mixed"
    # a layout shift alone: its blur has nothing to compare with
    v = verdicts.bimodal_and_shift([lay])
    assert v.verdict == "not tested" and "no recipe shift of this room and teacher" in v.measured
    # one recipe setup that does not separate
    v = verdicts.bimodal_and_shift([_column("Recipe 1→3", (0, 2), [0.48, 0.5, 0.47], 0.03, regularised=False)])
    assert v.verdict == "disagrees" and "one setup, no trend to test" in v.measured


def test_c8_reads_the_late_slope_of_every_action_advising_and_ebtl_configuration():
    def ring(aa, ebtl, **more):
        return {"Ring Room, Recipe 1→3": {"Action advising": ("aa", aa), "EBTL": ("ebtl", ebtl), **more}}
    assert verdicts.advising_falls(ring([-0.5, -0.6, -0.55], [0.2, 0.1, 0.3])).verdict == "agrees in part"   # 1 of 3 setups
    assert verdicts.advising_falls(ring([0.5, 0.6, 0.55], [0.2, 0.1, 0.3])).verdict == "disagrees"
    assert verdicts.advising_falls(ring([-0.5, 0.6, -0.2], [0.2, 0.1, 0.3])).verdict == "inconclusive"
    # a second EBTL configuration that falls too: EBTL is not stable
    v = verdicts.advising_falls(ring([-0.5, -0.6, -0.55], [0.2, 0.1, 0.3], **{"EBTL q=0.9": ("ebtl", [-0.5, -0.6, -0.55])}))
    assert v.verdict == "disagrees" and "EBTL q=0.9" in v.measured
    assert verdicts.advising_falls({"Ring Room": {"EBTL": ("ebtl", [0.1, 0.2])}}) is None          # no AA runs
    assert verdicts.advising_falls({"Ring Room": {"AA": ("aa", [-0.5, -0.6, -0.55])}}) is None      # no EBTL: untested
    # all three Ring setups at the paper's horizon, AA's late values spread wider than EBTL's: agrees whole
    def full(aa_late, eb_late):
        names = [f"Ring Room, {s}, teacher t" for s in verdicts.PAPER_SETUPS]
        setups = {n: {"Action advising": ("aa", [-0.5, -0.6, -0.55], aa_late), "EBTL": ("ebtl", [0.2, 0.1, 0.3], eb_late)}
                  for n in names}
        return setups, {n: {"room": "Ring Room", "setup": s, "ran": 35e6, "horizon": 35e6} for n, s in zip(names, verdicts.PAPER_SETUPS)}
    v = verdicts.advising_falls(*full([1.0, 3.0, 5.0], [6.0, 6.1, 6.2]))
    assert v.verdict == "agrees" and "3 of the Ring Room's three setups" in v.measured and "SD across seeds" in v.measured
    assert verdicts.advising_falls(*full([6.0, 6.1, 6.2], [1.0, 3.0, 5.0])).verdict == "mixed"   # EBTL the wider
    assert verdicts.advising_falls(*full([2.0, 2.0], [4.0, 4.0])).verdict == "agrees in part"   # equal spreads tell nothing
    # EBTL's SD a hair below AA's (0.160 vs 0.163 on the C8 page): the F test cannot tell them apart
    v = verdicts.advising_falls(*full([1.0, 1.163, 1.326], [2.0, 2.16, 2.32]))
    assert v.verdict == "agrees in part" and "F test p = 0.98" in v.measured
    setups, where = full([1.0, 3.0, 5.0], [6.0, 6.1, 6.2])
    short = {n: {**w, "ran": 8.75e6} for n, w in where.items()}
    v = verdicts.advising_falls(setups, short)
    assert v.verdict == "agrees in part" and "at 8.75M of the 35M-step schedule (25%)" in v.measured


def test_spreads_differ_only_where_the_f_test_of_two_variances_says_so():
    assert verdicts.spread_differs([6.0, 6.1, 6.2], [1.0, 3.0, 5.0]) == -1    # variance ratio 1/400: p = 0.005
    assert verdicts.spread_differs([1.0, 3.0, 5.0], [6.0, 6.1, 6.2]) == 1
    assert verdicts.spread_differs([1.0, 2.0, 3.0], [1.0, 3.0, 5.0]) == 0     # ratio 1/4 at 3 vs 3 seeds: p = 0.4
    assert abs(verdicts._variance_p([1.0, 2.0, 3.0], [1.0, 3.0, 5.0]) - 0.4) < 1e-9   # F(2, 2): P(F < 1/4) = 0.2


def test_parts_combine_into_one_verdict_word():
    """Parts that agree beside parts that cannot be told agree in part; only parts going both ways are mixed."""
    from ebtl_core.analysis.claims import combine
    assert combine(["agrees", "agrees"]) == "agrees"
    assert combine(["agrees", "inconclusive"]) == "agrees in part"
    assert combine(["agrees in part", "agrees", "vacuous"]) == "agrees in part"
    assert combine(["disagrees", "inconclusive"]) == "disagrees in part"
    assert combine(["disagrees", "disagrees in part"]) == "disagrees in part"   # both go one way: never mixed
    assert combine(["agrees in part", "disagrees in part"]) == "mixed"
    assert combine(["agrees", "disagrees", "inconclusive"]) == "mixed"
    assert combine(["inconclusive", "vacuous"]) == "inconclusive"
    assert combine(["not tested", "inconclusive"]) == "inconclusive" and combine(["not tested"]) == "not tested"


def test_a_p_value_below_the_shown_decimals_reads_below_them_never_zero():
    from ebtl_core.analysis.claims import p_cell, p_text
    assert p_cell(1e-5) == "< 0.001" and p_text(1e-5) == "p < 0.001"
    assert p_cell(0.0005) == "0.001" and p_text(0.0234) == "p = 0.023"
    assert p_cell(float("nan")) == "–" and p_text(float("nan")) == "p –"
    assert p_cell(3e-5, 4) == "< 0.0001" and p_cell(0.12345, 4) == "0.1235"   # the margin tests' four decimals


def test_c2_separation_is_read_against_an_acceptable_auroc_of_0_7():
    assert verdicts.separates({"t": [0.9, 0.92, 0.95]}, "teachers").verdict == "agrees"
    # below 0.7: none, or a faint one (above 0.5) that a threshold cannot use, which the text says
    assert verdicts.separates({"t": [0.49, 0.52, 0.5]}, "teachers").verdict == "disagrees"
    assert verdicts.separates({"t": [0.3, 0.31, 0.29]}, "teachers").verdict == "disagrees"
    v = verdicts.separates({"t": [0.54, 0.55, 0.56]}, "teachers")
    assert v.verdict == "disagrees" and "faint" in v.measured and "0.7" in v.rule
    # three spread-out teachers (an interval from ~0 to ~1) neither show nor rule out a separation
    assert verdicts.separates({"t": [0.21, 0.55, 0.68]}, "teachers").verdict == "inconclusive"
    assert verdicts.separates({"t": [0.9]}, "teachers").verdict == "inconclusive"   # one value: no interval
    both = verdicts.separates({"a": [0.9, 0.92, 0.95], "b": [0.21, 0.55, 0.68]}, "teachers")
    assert both.verdict == "agrees in part"
