"""Each report item's verdict on the paper's claim it rebuilds, computed from the item's per-seed data
by the rule it states (``claims``: intervals against a reference, permutation tests)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ebtl_core.analysis import stats
from ebtl_core.analysis.claims import (Verdict, combine, compare, compare_rule, fmt, p_text, paired_by_seed, side,
                                      verdict_word)
from ebtl_core.analysis.figures import method_name

INTERVALS = "t"
#: EBTL and its own variants: never a "baseline" EBTL is compared against (C1, C6)
OURS = ("ebtl", "ebtl_auto")


def _mean_ci(values, bounds: tuple[float, float] | None = None) -> tuple[float, float, float]:
    return stats.interval(pd.Series(values, dtype=float).dropna(), "mean", method=INTERVALS, bounds=bounds)


def _line_name(key: dict) -> str:
    return ", ".join(f"{k} {v:.0%}" if k == "decay" and isinstance(v, float) else
                     f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in key.items() if v not in ("", None) and v == v) or "all runs"


def _lines(frame: pd.DataFrame, keys: list[str]):
    keys = [k for k in keys if k in frame]
    for key, g in frame.groupby(keys, dropna=False, sort=True) if keys else [((), frame)]:
        yield dict(zip(keys, key if isinstance(key, tuple) else (key,))), g


def mountain(grid: pd.DataFrame, line_keys: list[str]) -> Verdict | None:
    """C3's shape over q >= 0 (q = -1, guidance everywhere, is no threshold), per line of ``line_keys``."""
    parts, words = [], []
    for key, g in _lines(grid[grid["q"] >= 0], line_keys):
        means = g.groupby("q")["auc"].mean().sort_index()
        if len(means) < 3:
            continue
        peak, top = float(means.idxmax()), float(means.index.max())
        if peak == top:
            word, why = "disagrees", f"highest at the largest q ({top:g})"
        elif peak == float(means.index.min()):
            word, why = "disagrees", f"highest at the smallest q ({peak:g})"
        else:
            c = compare(g.loc[g["q"] == peak, "auc"], g.loc[g["q"] == top, "auc"])
            word = "agrees" if c.sign < 0 else "inconclusive"
            why = (f"peak at q = {peak:g}, " + (f"falls to q = {top:g} ({c.text()})" if c.sign < 0 else
                                                 f"no detectable fall to q = {top:g} ({c.text()}, {len(g) // len(means)} seeds)"))
        parts.append(f"{_line_name(key)}: AUC {means.min():.3f}-{means.max():.3f} over q = "
                     f"{', '.join(f'{q:g}' for q in means.index)}, {why}")
        words.append(word)
    if not words:
        return None
    return Verdict("C3", "; ".join(parts) + ".", combine(words),
                   "per line (teacher, decay), over q >= 0: agrees where the highest mean AUC is at an inner q and "
                   "the largest q's AUC is below it; disagrees where the highest mean is at the smallest or the "
                   f"largest q; inconclusive otherwise. A comparison: {compare_rule(False)}")


def beats_none(grid: pd.DataFrame, line_keys: list[str]) -> Verdict | None:
    """C1 on the grid: the best cell (by mean AUC) against no transfer, by its seed-paired AUC difference."""
    cells = grid[grid["none_auc"].notna()]
    if cells.empty:
        return None
    keys = [k for k in (*line_keys, "q") if k in cells]
    means = cells.groupby(keys, dropna=False)["auc"].mean()
    best = means.idxmax()
    best = best if isinstance(best, tuple) else (best,)
    g = cells[np.logical_and.reduce([cells[k].eq(v) if v == v else cells[k].isna() for k, v in zip(keys, best)])]
    c = compare(g["none_auc"], g["auc"], paired=True)   # rows are one seed's cell and its no-transfer run
    pairs = int((g["auc"] - g["none_auc"]).notna().sum())
    n_cells = len(means)
    return Verdict("C1 (vs no transfer)", f"the best of {n_cells} cell{'s' * (n_cells > 1)} ({_line_name(dict(zip(keys, best)))}): "
                         f"AUC minus the same seed's no-transfer AUC {fmt(c.point, c.low, c.high)} (95% t), paired "
                         f"permutation {p_text(c.p)}, {pairs} seeds" + (" (the best of several cells: chosen on these seeds, so "
                                                           "biased upwards)" if n_cells > 1 else "") + ".",
                   verdict_word(c.sign), f"agrees where EBTL's AUC is above no transfer's, disagrees where below, inconclusive otherwise: "
                         f"{compare_rule(True)}")


def correct_guidance(t: pd.DataFrame, line_keys: list[str]) -> Verdict | None:
    """C3's mechanism: the correct-guidance rate at the largest q against the smallest, per line."""
    parts, words = [], []
    for key, g in _lines(t, line_keys):
        qs = sorted(g["q"].dropna().unique())
        if len(qs) < 2:
            continue
        lo, hi = g.loc[g["q"] == qs[0], "correct_rate"], g.loc[g["q"] == qs[-1], "correct_rate"]
        c = compare(lo, hi)
        words.append(verdict_word(c.sign))
        parts.append(f"{_line_name(key)}: correct-guidance rate {lo.mean():.3f} at q = {qs[0]:g} -> {hi.mean():.3f} at "
                     f"q = {qs[-1]:g} (difference {c.text()})")
    if not words:
        return None
    return Verdict("C3", "; ".join(parts) + ".", combine(words),
                   "per line: agrees where the largest q's correct-guidance rate (teacher actions in familiar states / "
                   "teacher actions) is above the smallest q's; disagrees where it is below; inconclusive otherwise. "
                   f"A comparison: {compare_rule(False)}")


def most_efficient(per_teacher: dict[str, pd.DataFrame], label, group_keys: list[str]) -> Verdict | None:
    """C1: per teacher (its students and the no-transfer runs beside them), EBTL's best configuration
    against the best other one (by mean AUC)."""
    parts, words = [], []
    for name, g in per_teacher.items():
        configs = {k: c for k, c in g.groupby(group_keys, dropna=False)}
        ours = {k: c for k, c in configs.items() if c["method"].iloc[0] == "ebtl"}
        theirs = {k: c for k, c in configs.items() if c["method"].iloc[0] not in OURS}
        if not ours or not theirs:
            continue
        best_ours = max(ours.values(), key=lambda c: c["auc"].mean())
        best_theirs = max(theirs.values(), key=lambda c: c["auc"].mean())
        c = compare(best_theirs["auc"], best_ours["auc"])
        words.append(verdict_word(c.sign))
        parts.append(f"{name}: best EBTL "
                     f"({label(best_ours)}) AUC {best_ours['auc'].mean():.3f} vs best other ({label(best_theirs)}) "
                     f"{best_theirs['auc'].mean():.3f} (difference {c.text()}; {len(best_ours)} / {len(best_theirs)} seeds"
                     + (f"; the best of {len(ours)} EBTL configurations" if len(ours) > 1 else "") + ")")
    if not words:
        return None
    return Verdict("C1", "; ".join(parts) + ".", combine(words),
                   "per teacher: agrees where EBTL's best configuration has a higher AUC than the best other "
                   "configuration; disagrees where it is lower; inconclusive otherwise. A comparison: "
                   f"{compare_rule(False)}")


#: the AUROC of a separation worth the name (Hosmer & Lemeshow, Applied Logistic Regression, 2000:
#: 0.7-0.8 "acceptable" discrimination, 0.5 none): C2's reference. An AUROC just above 0.5 is a
#: separation no threshold can use; the paper's histograms show two modes, an AUROC near 1
CLEAR_AUROC = 0.7


def separation_word(low: float, high: float) -> str:
    """C2's word for one 95% interval of AUROCs, against ``CLEAR_AUROC`` as every rule here reads an
    interval against its reference: above agrees, below disagrees, holding it (or no interval) inconclusive."""
    return verdict_word(side(low, high, CLEAR_AUROC))   # 0 without an interval (NaN bounds): inconclusive


SEPARATION_RULE = (f"agrees where the 95% t interval of the AUROC (familiar vs unfamiliar; 0.5 = no separation) lies "
                   f"above {CLEAR_AUROC:g}, a separation worth the name (Hosmer & Lemeshow's 'acceptable'); disagrees "
                   f"where it lies below {CLEAR_AUROC:g} (none, or one too faint for a threshold to use: 'faint' where "
                   f"it lies above 0.5); inconclusive where it holds {CLEAR_AUROC:g}, or with one value (no interval)")


def separates(aurocs: dict[str, list[float]], what: str) -> Verdict | None:
    """C2: per teacher (or teacher configuration), the word of the 95% t interval of its AUROCs."""
    parts, words = [], []
    for name, values in aurocs.items():
        point, low, high = _mean_ci(values, stats.SHARE)   # cut to [0, 1], where an AUROC lies
        if point != point:
            continue
        words.append(separation_word(low, high))
        faint = " (faint: above 0.5, below %g)" % CLEAR_AUROC if low > 0.5 and high < CLEAR_AUROC else ""
        parts.append(f"{name}: AUROC {fmt(point, low, high)}{faint} ({len(values)} {what})")
    if not words:
        return None
    return Verdict("C2", "; ".join(parts) + ".", combine(words), SEPARATION_RULE)


def regularisation(t: pd.DataFrame, keys: list[str]) -> Verdict | None:
    """C4: per configuration and pair of teachers, the 95% Welch t interval of AUC energy - plain; each
    interval is a part of the claim (EBTL's, EBTL-auto's: helped; a baseline's: not helped), and the
    parts combine as every verdict's do (``claims.combine``)."""
    ours: list[str] = []     # per EBTL-family difference: its word for "helps EBTL"
    theirs: list[str] = []   # per baseline difference: its word for "not the baselines"
    parts = []
    for key, g in _lines(t[t["method"] != "none"], keys):   # no transfer never asks its teacher
        regularised = g["regularised"].astype(bool)
        for _, plain in g[~regularised].groupby("teacher"):
            for _, energy in g[regularised].groupby("teacher"):
                c = compare(plain["auc"], energy["auc"])
                if key.get("method") in OURS:
                    ours.append(verdict_word(c.sign))
                else:   # a baseline it hurts is not helped either
                    theirs.append(verdict_word(-c.sign))
                parts.append(f"{_line_name(key)}: {c.text()}")
    if not parts:
        return None
    if not ours:
        word = "not tested"
    else:
        word = combine(ours + theirs)
        if word == "agrees" and not theirs:
            word = "agrees in part"
    note = "" if theirs else " No baseline ran with both kinds of teacher here, so the claim's \"not the baselines\" is untested."
    return Verdict("C4", "AUC with the energy teacher minus with the plain one, 95% Welch t: " + "; ".join(parts) + "." + note,
                   word, "each difference is a part: an EBTL configuration's agrees above 0 (helped) and disagrees "
                         "below; a baseline's agrees below 0 (not helped) and disagrees above; inconclusive where the "
                         "comparison cannot tell; the parts combine as every verdict's (agrees in part where no baseline "
                         "was measured); not tested without an EBTL configuration paired across the two kinds of "
                         f"teacher. A comparison: {compare_rule(False)}")


def margins(tests: pd.DataFrame, group_aurocs: dict[str, list[float]]) -> Verdict:
    """C5: every p > 0.1 agrees; vacuous where no (m_in, m_out) group's teachers separate (as C2: their
    OOD-set AUROC interval never lies above ``CLEAR_AUROC``): with nothing separated, the margins have
    nothing to change."""
    ps = pd.concat([tests["anova_p"], tests["kruskal_p"]]).astype(float)
    word = "agrees" if (ps > 0.1).all() else "disagrees"
    sep = {g: separation_word(*_mean_ci(v, stats.SHARE)[1:]) == "agrees" for g, v in group_aurocs.items()}
    if word == "agrees" and not any(sep.values()):
        word = "vacuous"
    groups = "; ".join(f"{g}: OOD-set AUROC {fmt(*_mean_ci(v, stats.SHARE))}" for g, v in group_aurocs.items())
    return Verdict("C5", f"p-values {ps.min():.3f}-{ps.max():.3f} over {len(tests)} tests; {groups}.", word,
                   "agrees where every ANOVA and Kruskal-Wallis p-value is above 0.1; disagrees otherwise; vacuous "
                   "where it agrees but no (m_in, m_out) group separates familiar from unfamiliar states (as C2: the "
                   f"95% t interval of its teachers' OOD-set AUROC above {CLEAR_AUROC:g}): the test then had no "
                   "separation to detect")


#: the paper's six Overcooked setups (Sec. 5.2): two rooms x three shifts, and the baselines C6 names
PAPER_ROOMS = ("Simple Room", "Ring Room")
PAPER_SETUPS = ("Recipe 2→3", "Recipe 1→3", "Recipe+Layout 2→2")
PAPER_SIX = {(room, setup) for room in PAPER_ROOMS for setup in PAPER_SETUPS}
PAPER_SHIFTS = {(0, 1), (0, 2), (1, 0)}   # their shift keys (the family's ``setup``), in the same order
BASELINES = ("none", "aa", "finetune", "ksrl", "jsrl")


def _horizon_text(ran: float, horizon: float) -> str:
    return (f"at {ran / 1e6:.3g}M of the {horizon / 1e6:.3g}M-step schedule ({ran / horizon:.0%})"
            if horizon == horizon and ran < horizon else "")


def outperforms_everywhere(setups: dict[str, dict], where: dict[str, dict] | None = None) -> Verdict | None:
    """C6: per setup (and teacher), EBTL's best configuration (by AUC, then judged by AUC and by final
    value: one q per setup, as the paper sets one) against the best baseline by each value (EBTL-auto
    is no baseline): their seed-paired difference by ``claims.compare_rule(True)`` (at the issue's 3 seeds the
    permutation test cannot decide, 3 pairs give p >= 0.25, so the t interval does). ``setups``:
    "setup, teacher NAME" -> configuration label -> (method, per-run values with ``seed``, ``auc``,
    ``final``, rows); ``where``: the same names -> {"room", "setup", "ran", "horizon"} (steps run, the
    schedule's steps), which counts only the paper's six setups and names a reduced horizon."""
    parts, words, measured, short = [], [], set(), False
    for name, configs in setups.items():
        at = (where or {}).get(name, {})
        reduced = _horizon_text(at["ran"], at["horizon"]) if at else ""
        valued = {v: {k: c for k, c in configs.items() if c[1][v].notna().any()} for v in ("auc", "final")}
        ours_auc = {k: c for k, c in valued["auc"].items() if c[0] == "ebtl"}
        best_ours = max(ours_auc, key=lambda k: ours_auc[k][1]["auc"].mean()) if ours_auc else None
        for value, what in (("auc", "AUC"), ("final", "final")):
            # configurations with a value (runs still before their first evaluation have none)
            ours = {k: c for k, c in valued[value].items() if c[0] == "ebtl"}
            theirs = {k: c for k, c in valued[value].items() if c[0] not in OURS}
            if not ours or not theirs:
                continue
            mine = best_ours if best_ours in ours else max(ours, key=lambda k: ours[k][1][value].mean())
            if not at:
                measured.add(name.split(", teacher ")[0])
            elif (at["room"], at["setup"]) in PAPER_SIX:
                measured.add((at["room"], at["setup"]))
            best_theirs = max(theirs, key=lambda k: theirs[k][1][value].mean())
            a, b = paired_by_seed(theirs[best_theirs][1], ours[mine][1], value)
            diff = compare(a, b, paired=True)
            words.append(verdict_word(diff.sign))
            means = (f"{b.mean():.2f}", f"{a.mean():.2f}") if len(a) else ("–", "–")
            missing = [m for m in BASELINES if m not in {c[0] for c in theirs.values()}]
            short |= bool(missing or reduced)
            parts.append(f"{name}: {what} {mine} {means[0]} minus the best baseline's ({best_theirs}) "
                         f"{means[1]}, same seed, {diff.text()} ({len(a)} pairs"
                         + (f"; EBTL's best of {len(ours)} configurations by AUC" if len(ours) > 1 else "")
                         + (f"; the best of {len(theirs)} baseline configurations" if len(theirs) > 1 else "")
                         + (f"; no {', '.join(method_name(m) for m in missing)} runs here" if missing else "")
                         + (f"; {reduced}" if reduced else "")
                         + ")")
    if not words:
        return None
    word = combine(words)
    if word == "agrees" and (len(measured) < 6 or short):
        word = "agrees in part"   # the claim is "all six", against every baseline, at the paper's horizons
    return Verdict("C6", "; ".join(parts) + f". {len(measured)} of the paper's six setups measured here.", word,
                   "per setup, for the AUC and for the final value: agrees where EBTL's best configuration (the "
                   "highest mean AUC, judged by both values) is above the best baseline, disagrees where below, "
                   f"inconclusive where the rule cannot tell or fewer than two seeds pair ({compare_rule(True)}); "
                   "'agrees in part' where every measured part agrees but fewer than the "
                   "paper's six setups were measured, a baseline is missing, or the runs stop before the paper's "
                   "horizon. Each best is the highest mean over its own seeds, chosen on the seeds it is then "
                   "judged on, which favours the side with more configurations (EBTL-auto is no baseline)")


def bimodal_and_shift(columns: list[dict]) -> Verdict | None:
    """C7, per setup and teacher (``columns``: one dict each with ``name``, ``room``, ``setup``,
    ``shift`` (the family's key: (layout changed, recipes added); () where unknown), ``regularised``,
    ``aurocs`` (per student run), ``kl`` (target / familiar / unfamiliar) and ``familiar_shift`` (the
    familiar target states' mean phi minus the source's, in source standard deviations)):
    - a recipe shift separates familiar from unfamiliar states (the AUROC's 95% t interval above 0.7, as C2);
    - the layout shift blurs the boundary: its AUROC below the same room and kind of teacher's recipe
      shifts (Welch 95% t interval of the difference), its familiar states shifted lower (point
      estimates); untested without a recipe shift to compare;
    - KL(source || target) grows with the shift within a room and kind of teacher."""
    parts, words = [], []
    groups: dict[tuple, list[dict]] = {}
    for c in columns:
        groups.setdefault((c["room"], c["regularised"]), []).append(c)
    recipe = [c for c in columns if not c["shift"] or c["shift"][0] == 0]
    sep = separates({c["name"]: c["aurocs"] for c in recipe}, "student run(s)' states")
    if sep is not None:
        parts.append(sep.measured.rstrip("."))
        words.append(sep.verdict)
    complete = False
    for (room, regularised), cols in groups.items():
        kind = f"{room or 'all'} ({'energy' if regularised else 'plain'} teacher)"
        shifts = [c for c in cols if c["shift"]]
        recipes = [c for c in shifts if c["shift"][0] == 0]
        for lay in (c for c in shifts if c["shift"][0] == 1):
            if not recipes:
                parts.append(f"{kind}, {lay['setup']}: no recipe shift of this room and teacher to compare its blur with")
                words.append("not tested")
                continue
            pooled = [a for c in recipes for a in c["aurocs"]]
            blur = compare(pooled, lay["aurocs"])
            words.append(verdict_word(-blur.sign))   # the claim: the layout shift's AUROC is the lower
            shifted = [c["familiar_shift"] for c in (lay, *recipes)]
            if all(v == v for v in shifted):   # every column has its familiar and source histograms
                words.append("agrees" if all(shifted[0] < v for v in shifted[1:]) else "disagrees")
            parts.append(f"{kind}, {lay['setup']}: AUROC minus the recipe shifts' {fmt(blur.point, blur.low, blur.high)} (Welch 95% t), "
                         f"{p_text(blur.p)}; "
                         f"familiar states' phi {lay['familiar_shift']:+.2f} source SDs from the source's mean against "
                         + ", ".join(f"{c['setup']} {c['familiar_shift']:+.2f}" for c in recipes))
        kls: dict[tuple, list[float]] = {}   # (shift, setup) -> its teachers' KLs, averaged per setup
        for c in shifts:
            kls.setdefault((c["shift"], c["setup"]), []).append(c["kl"]["target"])
        entries = sorted((shift, setup, float(np.mean(v))) for (shift, setup), v in kls.items())
        if len(entries) < 2:
            parts.append(f"{kind}: one setup, no trend to test")
            continue
        complete |= PAPER_SHIFTS <= {e[0] for e in entries}
        values = [kl for _, _, kl in entries]
        rises = all(b > a for a, b in zip(values, values[1:]))
        words.append("agrees" if rises else "disagrees")
        parts.append(f"{kind}: KL " + (" < " if rises else ", ").join(f"{s} {kl:.3f}" for _, s, kl in entries)
                     + (" (two setups: one comparison of two point estimates)" if len(entries) == 2 else ""))
    if not words:
        return None
    word = combine(words)
    if word == "agrees" and not complete:
        word = "agrees in part"   # no room had all three of the paper's setups: the trend is not tested whole
    return Verdict("C7", "; ".join(parts) + ".", word,
                   f"recipe shifts: separation as C2 (the AUROC's 95% t interval above {CLEAR_AUROC:g} agrees: a "
                   "separation, weaker than the paper's 'clearly bimodal'; below it disagrees, holding it inconclusive); "
                   "the layout shift "
                   "(the paper: familiar states score lower and the boundary blurs): agrees where its AUROC is below "
                   "the same room and kind of teacher's recipe shifts (the difference below 0, read as every "
                   "comparison: Welch's 95% t interval, the permutation test agreeing where it can; above "
                   "disagrees, neither inconclusive) and where its familiar states' mean phi, in "
                   "source SDs from the source's mean, is below each recipe shift's (point estimates); the trend "
                   "agrees where KL(source || target) rises strictly from the smallest shift to the largest within a "
                   "room and kind of teacher (one point estimate per setup, no interval; the setups' horizons and the "
                   "methods whose states are pooled differ too), disagrees otherwise, untested with one setup; "
                   "'agrees in part' where every tested part agrees but no room has all three of the paper's setups")


def _variance_p(a, b) -> float:
    """The two-sided p of the F test that two samples' variances are equal (1 where neither varies)."""
    from scipy.stats import f as f_dist
    va, vb = float(np.var(a, ddof=1)), float(np.var(b, ddof=1))
    if va == vb:
        return 1.0
    if vb == 0 or va == 0:
        return 0.0
    r = va / vb
    one = f_dist.sf(r, len(a) - 1, len(b) - 1) if r > 1 else f_dist.cdf(r, len(a) - 1, len(b) - 1)
    return float(min(1.0, 2 * one))


def spread_differs(a, b, alpha: float = 0.05) -> int:
    """-1 where sample ``a`` spreads less than ``b`` by the F test at ``alpha``, +1 where more, 0 otherwise."""
    if _variance_p(a, b) >= alpha:
        return 0
    return -1 if np.var(a, ddof=1) < np.var(b, ddof=1) else 1


def advising_falls(setups: dict[str, dict], where: dict[str, dict] | None = None) -> Verdict | None:
    """C8: per Ring Room setup, the slope of action advising's and EBTL's headline key over the second
    half of what each run trained (per run, per million steps), per configuration (``setups``: name ->
    configuration label -> (method, slopes[, late values])): AA falls where its slopes' 95% t interval
    lies below 0; EBTL stays stable where no EBTL configuration's interval does (the report passes one:
    EBTL's configuration with the highest mean AUC, the one C6 judges). The spread of the late
    values across seeds (the paper's "unstable" / "low variance") is compared by the F test of two
    variances (``spread_differs``).
    ``where``: name -> {"room", "setup", "ran", "horizon"}. Untested without both methods."""
    parts, words, ring, short = [], [], set(), False
    for name, configs in setups.items():
        aa = {k: (_mean_ci(v[1]), v[2:]) for k, v in configs.items() if v[0] == "aa" and len(v[1]) >= 2}
        eb = {k: (_mean_ci(v[1]), v[2:]) for k, v in configs.items() if v[0] == "ebtl" and len(v[1]) >= 2}
        if not aa or not eb:
            continue
        at = (where or {}).get(name, {})
        ring.add(at.get("setup", name))
        reduced = _horizon_text(at["ran"], at["horizon"]) if at else ""
        short |= bool(reduced)
        stable = all(side(ci[1], ci[2], 0.0) >= 0 for ci, _ in eb.values())
        lates = {k: late[0] for k, (_, late) in {**aa, **eb}.items() if late and len(late[0]) >= 2}
        spread = {k: float(np.std(v, ddof=1)) for k, v in lates.items()}
        pairs = [(e, a) for e in eb if e in lates for a in aa if a in lates]   # EBTL's spread against each AA one's
        signs = [spread_differs(lates[e], lates[a]) for e, a in pairs]
        for label, (ci, _) in aa.items():
            falls = side(ci[1], ci[2], 0.0)
            words.append("agrees" if falls < 0 and stable else "disagrees" if falls > 0 or not stable else "inconclusive")
        if signs:   # EBTL's spread below every AA one's, each by the F test; spreads it cannot tell apart tell nothing
            words.append("agrees" if all(d < 0 for d in signs) else "disagrees" if any(d > 0 for d in signs)
                         else "inconclusive")
        n = {k: len(v[1]) for k, v in configs.items() if k in aa or k in eb}
        parts.append(f"{name}: late slope per 1M steps over the second half of training"
                     + (f" ({reduced})" if reduced else "") + ", "
                     + ", ".join(f"{k} {fmt(*ci)} ({n[k]} runs)" for k, (ci, _) in {**aa, **eb}.items())
                     + ("; late values' SD across seeds " + ", ".join(f"{k} {v:.3f}" for k, v in spread.items())
                      + "".join(f" (EBTL vs {a}: F test p = {_variance_p(lates[e], lates[a]):.2f})" for e, a in pairs)
                      if spread else ""))
    if not words:
        return None
    word = combine(words)
    if word == "agrees" and (len(ring) < 3 or short):
        word = "agrees in part"   # the claim is all three Ring Room setups, as training goes on to the paper's horizon
    return Verdict("C8", "; ".join(parts) + f". {len(ring)} of the Ring Room's three setups measured here.", word,
                   "per Ring Room setup and action-advising configuration, the least-squares slope of each run's "
                   "evaluations over the second half of what it trained: agrees where action advising's 95% t "
                   "interval lies below 0 and EBTL's does not (EBTL's configuration with the highest mean AUC, as C6 "
                   "picks it); disagrees where action advising's lies above 0 or EBTL's below; inconclusive otherwise; "
                   "and the late values' spread across seeds (the SD of each run's mean over that half; 'unstable' vs "
                   "'low variance'): agrees where EBTL's is below every action-advising configuration's, disagrees "
                   "where it is above one, each by the two-sided F test of two variances at p < 0.05 (it assumes "
                   "normal values; at 3 vs 3 seeds it needs a variance ratio above 39), inconclusive where the test "
                   "cannot tell them apart; 'agrees in part' where fewer than the three Ring Room setups were measured or "
                   "the runs stop before the paper's horizon; untested without both methods' runs")
