"""The report's verdicts follow from the data by their stated rules (ebtl_core/analysis/verdicts.py)."""
import pandas as pd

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
    assert "**The paper claims** (C4)" in block and "**We measure**" in block and "docs/results.md#the-papers-claims-measured" in block
