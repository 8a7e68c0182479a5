import numpy as np
import pandas as pd
import pytest
from scipy import stats

from ebtl_core.analysis.divergence import divergences, hellinger, histograms, jensen_shannon, kl, total_variation
from ebtl_core.analysis.sensitivity import margin_tests


def test_divergences_of_known_distributions():
    p, q = np.array([0.5, 0.5, 0.0]), np.array([0.0, 0.5, 0.5])
    assert total_variation(p, q) == pytest.approx(0.5)
    assert hellinger(p, q) == pytest.approx(np.sqrt(0.5 * 2 * 0.5))   # two bins with (sqrt .5)^2
    assert jensen_shannon(p, q) == pytest.approx(0.5 * np.log(2), rel=1e-6)
    assert kl(p, p) == pytest.approx(0.0, abs=1e-8)
    assert kl(p, q) > 10  # disjoint mass: large (finite thanks to smoothing)


def test_divergences_grow_with_separation():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1, 5000)
    near, far = divergences(a, rng.normal(0.2, 1, 5000)), divergences(a, rng.normal(3, 1, 5000))
    for metric in near:
        assert far[metric] > near[metric]
    p, q = histograms(a, a)
    assert p.sum() == pytest.approx(1) and np.allclose(p, q)


def test_margin_tests_match_scipy():
    per = pd.DataFrame({"m_in": [10, 10, 10, 5, 5, 5], "m_out": [15, 15, 15, 10, 10, 10],
                        "jensen_shannon": [0.1, 0.12, 0.11, 0.3, 0.32, 0.31], "kullback_leibler": [1, 2, 3, 1, 2, 3],
                        "total_variation": [0.2] * 6, "hellinger": [0.1, 0.2, 0.3, 0.2, 0.3, 0.4]})
    out = margin_tests(per).set_index("metric")
    g1, g2 = [0.3, 0.32, 0.31], [0.1, 0.12, 0.11]
    assert out.loc["jensen_shannon", "anova_p"] == pytest.approx(stats.f_oneway(g1, g2).pvalue)
    assert out.loc["jensen_shannon", "kruskal_p"] == pytest.approx(stats.kruskal(g1, g2).pvalue)
    assert out.loc["jensen_shannon", "anova_p"] < 0.01 and out.loc["kullback_leibler", "anova_p"] > 0.99


def test_margin_tests_never_pool_teachers_of_different_settings():
    """Teachers of another energy weight (or budget, network, ...) are a test of their own: margins are
    compared only within one setting."""
    js = {("w=0.1", 10): [0.1, 0.12, 0.11], ("w=0.1", 5): [0.3, 0.32, 0.31],
          ("w=0.01", 10): [0.2, 0.22, 0.21], ("w=0.01", 5): [0.2, 0.21, 0.22]}
    per = pd.DataFrame([{"env": "e", "setting": setting, "m_in": m_in, "m_out": m_in + 5, "jensen_shannon": v,
                         "kullback_leibler": v, "total_variation": v, "hellinger": v}
                        for (setting, m_in), values in js.items() for v in values])
    out = margin_tests(per).set_index(["setting", "metric"])
    assert set(out.index.get_level_values("setting")) == {"w=0.1", "w=0.01"}
    for setting in ("w=0.1", "w=0.01"):
        row = out.loc[(setting, "jensen_shannon")]
        assert row["teachers"] == 6 and row["groups"] == 2
        assert row["anova_p"] == pytest.approx(stats.f_oneway(js[(setting, 10)], js[(setting, 5)]).pvalue)


def test_margin_tests_say_why_a_setting_is_untested():
    """A setting with one (m_in, m_out) group, or a group of one teacher, has no p-value and says why
    (the report names it instead of printing rows of NaN)."""
    rows = [("w=0.1", 10, 0.1), ("w=0.1", 10, 0.2),                       # one group
            ("w=0.01", 10, 0.1), ("w=0.01", 10, 0.2), ("w=0.01", 5, 0.3),  # a group of one teacher
            ("w=1", 10, 0.1), ("w=1", 10, 0.2), ("w=1", 5, 0.3), ("w=1", 5, 0.4)]
    per = pd.DataFrame([{"env": "e", "setting": s, "m_in": m, "m_out": m + 5, "jensen_shannon": v,
                         "kullback_leibler": v, "total_variation": v, "hellinger": v} for s, m, v in rows])
    out = margin_tests(per).set_index(["setting", "metric"])
    assert out.loc[("w=0.1", "hellinger"), "untested"].startswith("one (m_in, m_out) group")
    assert "fewer than 2 teachers" in out.loc[("w=0.01", "hellinger"), "untested"]
    assert out.loc[("w=1", "hellinger"), "untested"] == ""
    assert np.isnan(out.loc[("w=0.1", "hellinger"), "anova_p"]) and out.loc[("w=1", "hellinger"), "anova_p"] < 1
