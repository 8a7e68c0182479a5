"""The paper's claims beside what a report measures, and a verdict computed by a stated rule.

``CLAIMS`` is the small table of what the paper claims (C1-C5, docs/results.md's claims table); each
report item measures its own numbers and asks a rule here for the verdict: an interval against a
reference value (``side``), or two samples of per-seed values compared by their difference's t
interval and a permutation test (``compare``, ``compare_rule``). Nothing here knows an item's text: the items pass numbers and labels.

Verdict words: ``agrees`` / ``disagrees`` (the data decide it, by the rule; ``agrees in part`` /
``disagrees in part``: the part of a claim the data decide goes that way, the rest was not measured or
cannot be told), ``inconclusive`` (the
rule cannot tell at these seeds), ``mixed`` (parts of the selection go each way), ``vacuous`` (the
test passes but could not have failed: nothing for it to detect), ``not tested`` (the data cannot
answer the claim)."""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ebtl_core.analysis import stats

#: a p-value below this decides a comparison
ALPHA = 0.05
#: where the claims are discussed (relative to the repository)
RESULTS = "docs/results.md"
CLAIMS_SECTION = "The paper's claims, measured"

#: claim id -> what the paper claims
CLAIMS = {
    "C1": "EBTL is the most sample-efficient method: its AUC is above every baseline's, no transfer's included",
    "C1 (vs no transfer)": "EBTL learns faster than learning from scratch: its AUC is above no transfer's "
                           "(relative transfer performance above 0)",
    "C2": "the teacher's energy score separates familiar from unfamiliar target states (less on Locked Room)",
    "C3": "performance over the threshold q is mountain-shaped: it rises to a peak and falls past q > 0.7; "
          "a higher q gives more correct guidance",
    "C4": "energy regularisation of the teacher helps EBTL (most on Locked Room) and not the baselines",
    "C5": "the separation is insensitive to the energy margins (m_in, m_out): ANOVA / Kruskal-Wallis p > 0.1",
    "C6": "in all six Overcooked setups EBTL outperforms every baseline in sample efficiency and final return",
    "C7": "in the recipe shifts the target's energy scores are clearly bimodal (familiar / unfamiliar); under the "
          "layout shift familiar states score lower and the boundary blurs; the KL divergence between source and "
          "target scores grows with the shift (Recipe 2→3, 1→3, Recipe+Layout 2→2)",
    "C8": "in all three Ring Room setups action advising becomes unstable and falls as training goes on, while EBTL "
          "stays stable with low variance across seeds",
    # this project's own goals (not the paper's claims): "Our goal" on the page
    "A1": "EBTL-auto, which needs no q, is within the 95% interval of the best fixed-q EBTL cell chosen after the "
          "fact, and never significantly below no transfer where that best cell is not (issue 29)",
}
#: the ids in CLAIMS that are this project's goals rather than the paper's claims
OWN_GOALS = {"A1"}


def slug(title: str) -> str:
    """A markdown heading's anchor as GitHub writes it (lower case, punctuation dropped, spaces -> -)."""
    return re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")


def results_href(out) -> str | None:
    """The relative path from a page written to ``out`` to the repository's docs/results.md, where
    ``out`` lies in an ebtl checkout (docs/results.md beside a pyproject.toml that names ebtl;
    docs/report/X/ -> ../../results.md); None elsewhere."""
    import os
    from pathlib import Path
    out = Path(out).resolve()
    for root in (out, *out.parents):
        project = root / "pyproject.toml"
        if (root / RESULTS).is_file() and project.is_file() and 'name = "ebtl"' in project.read_text(encoding="utf-8"):
            return Path(os.path.relpath(root / RESULTS, out)).as_posix()
    return None


def link(href: str | None, section: str = CLAIMS_SECTION) -> str:
    """The claims section of docs/results.md: a link where the page can reach it (``href``), its path
    in the ebtl repository where it cannot (a page written outside a checkout)."""
    if href is None:
        return f"{RESULTS}, section \"{section}\" (the ebtl repository)"
    return f"[{RESULTS}: {section}]({href}#{slug(section)})"


@dataclass
class Verdict:
    claim: str      # the claim's id in CLAIMS
    measured: str   # what the data say (numbers)
    verdict: str    # one of the verdict words
    rule: str       # how the verdict follows from the numbers

    def markdown(self) -> str:
        whose = "Our goal" if self.claim in OWN_GOALS else "The paper claims"
        return (f"- **{whose}** ({self.claim}): {CLAIMS[self.claim]}.\n"
                f"- **We measure**: {self.measured}\n"
                f"- **Verdict: {self.verdict}**. Rule: {self.rule}\n")


def markdown(verdicts: list[Verdict], href: str | None = None) -> str:
    """The verdict block of a section (empty without verdicts), with the link to docs/results.md
    (``href``, see :func:`results_href`)."""
    if not verdicts:
        return ""
    return "\n".join(v.markdown() for v in verdicts) + f"\nDiscussed in {link(href)}.\n"


def fmt(point, low, high, digits: int = 3) -> str:
    if point != point:
        return "–"
    if low != low:
        return f"{point:.{digits}f}"
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def side(low: float, high: float, ref: float) -> int:
    """+1 where the interval [low, high] lies above ``ref``, -1 below it, 0 where it holds it (or is NaN)."""
    if low != low or high != high:
        return 0
    return 1 if low > ref else -1 if high < ref else 0


def verdict_word(sign: int) -> str:
    """The verdict of one decided part: +1 agrees, -1 disagrees, 0 inconclusive (negate ``sign``
    where the claim is that a difference lies below 0)."""
    return "agrees" if sign > 0 else "disagrees" if sign < 0 else "inconclusive"


def compare_rule(paired: bool) -> str:
    """How :func:`compare` reads a comparison (``paired``: by seed, else two independent groups), said
    in each verdict's rule."""
    how, floor = (("seed-paired", "2 / 2^n for n pairs (0.25 at 3)") if paired else
                  ("Welch's", "2 / C(n + m, n) for n and m seeds (0.10 at 3 vs 3)"))
    return (f"the 95% t interval of the difference ({how}) decides, and the permutation test (exact up to "
            f"9,999 arrangements) must agree (p < {ALPHA}) where it can: its smallest p is {floor}, more with "
            "ties, so at so few seeds the interval decides alone")


def decided(low: float, high: float, p: float, smallest_p: float) -> int:
    """+1 / -1 where a difference is above / below 0 by :func:`compare_rule` (its 95% t interval [low,
    high], its permutation ``p``, the smallest p that test could give over these values), 0 where not."""
    if smallest_p < ALPHA and not p < ALPHA:
        return 0   # the test could have decided and did not
    return side(low, high, 0.0)


@dataclass
class Comparison:
    """Two samples of per-seed values compared by :func:`compare_rule`: ``sign`` +1 (the second's mean above
    the first's), -1 (below), 0 (cannot tell); the difference's 95% t interval; the permutation p."""
    sign: int
    point: float
    low: float
    high: float
    p: float

    def text(self) -> str:
        return f"{fmt(self.point, self.low, self.high)}, {p_text(self.p)}"


def compare(a, b, paired: bool = False) -> Comparison:
    """``b`` against ``a`` (per-seed values) by :func:`compare_rule`; ``paired``: ``a[i]`` and ``b[i]``
    are one seed's (pairs with a NaN dropped), else Welch's interval and an unpaired permutation test."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    nan = float("nan")
    if paired:
        if len(a) != len(b):
            raise ValueError(f"paired samples need as many values each, not {len(a)} and {len(b)}")
        keep = ~(np.isnan(a) | np.isnan(b))
        a, b = a[keep], b[keep]
        if len(a) < 2:
            return Comparison(0, nan, nan, nan, nan)
        point, low, high = stats.interval(b - a, "mean", method="t")
    else:
        a, b = a[~np.isnan(a)], b[~np.isnan(b)]
        if len(a) < 2 or len(b) < 2:
            return Comparison(0, nan, nan, nan, nan)
        point, low, high = stats.difference_interval(a, b, "mean", method="t")
    p, smallest = stats.permutation_p(a, b, paired=paired, floor=True)
    return Comparison(decided(low, high, p, smallest), point, low, high, p)


def paired_by_seed(a, b, value: str = "auc") -> tuple[np.ndarray, np.ndarray]:
    """``value`` of two configurations' runs (frames with ``seed``) matched by seed: (a's, b's), the
    seeds both have, NaNs dropped; a seed with several runs on a side (it should not) keeps its mean."""
    left = a.groupby("seed")[value].mean()
    right = b.groupby("seed")[value].mean()
    both = pd.concat([left, right], axis=1, keys=["a", "b"], join="inner").dropna()
    return both["a"].to_numpy(float), both["b"].to_numpy(float)


#: how a verdict of several parts (setups, teachers, configurations) reads, said in each page's provenance
COMBINING = ("A verdict of several parts is their word where they share one, 'agrees in part' (or 'disagrees in "
             "part') where the parts the data decide go one way and the rest cannot be told, 'mixed' where they "
             "go both ways, 'inconclusive' where none is decided.")


def combine(words: list[str]) -> str:
    """One verdict of several parts (``not tested`` parts aside): theirs when they are one word;
    ``agrees in part`` / ``disagrees in part`` where the parts the data decide go one way and the rest
    cannot be told (inconclusive, vacuous, or agreeing / disagreeing only in part); ``mixed`` where they
    go both ways."""
    tested = [w for w in words if w != "not tested"]
    if not tested:
        return "not tested"
    if len(set(tested)) == 1:
        return tested[0]
    decided = set(tested) - {"inconclusive", "vacuous"}
    if not decided:
        return "inconclusive"
    if decided <= {"agrees", "agrees in part"}:
        return "agrees in part"
    if decided <= {"disagrees", "disagrees in part"}:
        return "disagrees in part"
    return "mixed"


def p_cell(p: float, digits: int = 3) -> str:
    """A p-value as a table shows it: ``digits`` decimals, "< 0.001" below them (never "0.000": a
    p-value is never 0), "–" for none."""
    if p != p:
        return "–"
    return f"< {10.0 ** -digits:.{digits}f}" if p < 0.5 * 10.0 ** -digits else f"{p:.{digits}f}"


def p_text(p: float) -> str:
    cell = p_cell(p)
    return f"p {cell}" if cell.startswith(("<", "–")) else f"p = {cell}"
