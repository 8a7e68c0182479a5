"""The report page: its sections (``Section``), markdown tables with escaped cells, the provenance and
study blocks under the title, and ``write_report``: ``report.md`` and a self-contained ``index.html``
(markdown-it-py, raw HTML off; figures embedded as data URIs with their panel layout)."""
from __future__ import annotations

import base64
import html
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ebtl_core.analysis import claims, stats

#: the interval method of every aggregate of the report (``stats.METHODS``): "t" holds its 95% coverage
#: with 3 to 10 seeds, where the percentile bootstrap covers 0.75 / 0.83 / 0.89 (tests/test_stats.py)
INTERVALS = "t"
INTERVALS_TEXT = ("95% t intervals (Student's t over the seeds' standard error; the IQM's from 2000 bootstrap "
                  "resamples), a value's cut to the range it lies in (a share, an AUROC: [0, 1]; an evaluation "
                  "return, its AUC and bands: the env family's range), never a difference's")


@dataclass
class Section:
    key: str
    title: str
    paper: str
    body: str = ""
    figures: list[Path] = field(default_factory=list)
    runs: list[str] = field(default_factory=list)
    command: str = ""
    missing: str | None = None
    rows: list[dict] = field(default_factory=list)   # the table, for --format json/csv
    verdicts: list = field(default_factory=list)     # claims.Verdict: the paper's claim, what we measure, the verdict
    data: dict = field(default_factory=dict)         # what a later item draws from this one's (setups: energy histograms)


#: the p-value column of a configuration against no transfer, paired by seed (transfer grid, setups, curves)
P_PAIRED = "p vs no transfer (paired by seed)"
#: the seed-paired AUC difference column beside it (setups, curves)
PAIRED_AUC = "AUC − no transfer's, same seed [95% CI]"


def paired_difference(a: pd.DataFrame, b: pd.DataFrame) -> tuple[tuple, float, int]:
    """(mean [95% t] of b's AUC minus a's by seed, paired permutation p, pairs) of two configurations'
    runs (frames with ``seed`` and ``auc``)."""
    x, y = claims.paired_by_seed(a, b)
    return stats.interval(y - x, "mean", method=INTERVALS), stats.permutation_p(x, y, paired=True), len(x)


def paired_to_none(none: pd.DataFrame | None, rows: pd.DataFrame) -> dict[str, str]:
    """A configuration's two cells against its no-transfer baseline (``paired_difference``): the mean
    [95% t] of its AUC minus the same seed's no-transfer AUC, and the paired permutation p ("–" without
    a baseline or a pair)."""
    if none is None or not len(none):
        return {PAIRED_AUC: "–", P_PAIRED: "–"}
    ci, p, _ = paired_difference(none, rows)
    return {PAIRED_AUC: _fmt_ci(*ci), P_PAIRED: claims.p_cell(p)}


def _fmt_ci(point, low, high, digits=3) -> str:
    if point is None or point != point:
        return "–"
    if low != low or high != high:
        return f"{point:.{digits}f}"
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _cell_text(value) -> str:
    """A table cell's markdown: one line, its pipes escaped (``\\|``) so that a ``|`` in a header, a
    value or a run name never splits the row."""
    return " ".join(str(value).splitlines()).replace("\\", "\\\\").replace("|", "\\|")


def _table(rows: list[dict], columns: list[str]) -> str:
    head = "| " + " | ".join(map(_cell_text, columns)) + " |\n|" + "|".join("---" for _ in columns) + "|\n"
    return head + "".join("| " + " | ".join(_cell_text(r.get(c, "")) for c in columns) + " |\n" for r in rows)


def run_ref(run: dict) -> str:
    """``name (#id, recipe <hash>)``: a run as the page lists it, findable by id and recipe."""
    digest = str(run.get("recipe_hash") or "")[:12]
    return f"{run['name']} (#{run['id']}" + (f", recipe {digest})" if digest else ")")


def _code(text: str) -> str:
    """``text`` as a markdown code span (a longer fence where it holds backticks)."""
    fence = "``" if "`" in text else "`"
    return f"{fence} {text} {fence}" if fence == "``" else f"`{text}`"


def provenance(store, runs: pd.DataFrame, command: str, pool_teacher_seeds: bool = False,
               generated: str | None = None) -> str:
    """The page's provenance, as a markdown list: ebtl's version and git revision, the database (its
    password masked), the machine (``provenance.platform_summary``), the date, the one command that
    rebuilds the whole page, what the intervals are, and what they cover."""
    import datetime

    from ebtl_core.provenance import git_revision, numeric_platform, platform_summary, version_text
    rev = git_revision()
    when = generated or datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"- version and git revision: {version_text()}" + ("" if rev else " (not a git checkout: no revision)"),
             f"- database: {_code(store.display_url)}" + (" (password masked)" if ":***@" in store.display_url else ""),
             f"- machine: {platform_summary(numeric_platform())}",
             f"- generated: {when}",
             f"- rebuild this page: {_code(command)}",
             f"- intervals: {INTERVALS_TEXT}; p-values: permutation tests (`scipy.stats.permutation_test`)",
             f"- verdicts: {claims.COMBINING}"]
    from ebtl_core.analysis.paper import seed_note   # (paper imports this module)
    note = seed_note(store, runs, pool_teacher_seeds)
    if note:
        lines.append(f"- {note}")
    return "**Provenance**\n\n" + "\n".join(lines) + "\n"


def _yaml_value(v) -> str:
    return json.dumps(v) if isinstance(v, (list, dict)) else str(v)


def _description(text: str) -> str:
    """A study file's leading comment, up to its first command line (``#   ebtl ...``) or key; a list's
    indented continuation lines are text and stay."""
    lines = []
    for line in text.splitlines():
        if not line.startswith("#") or re.match(r"#\s{2,}(ebtl|\.venv/|python|nohup)\b", line):
            break
        lines.append(line[1:].strip())
    return " ".join(lines)


def study_summary(paths: list[str], counts: dict[str, tuple[int, int]] | None = None) -> str:
    """What the studies run, as markdown: per study file its leading comment, what it changes from its
    recipes (``set:`` of every run, the teacher's ``set:``) and what its grids vary; with ``counts``
    (path -> finished, planned runs) how many of its runs the page holds, in bold where not all. An
    ablation's page says what was ablated by the file's own settings, not by a word on the page."""
    import yaml

    from ebtl_core.shipped import resolve
    out = ["**What these studies run** (from the study files)\n"]
    for arg in paths:
        try:
            path = resolve(arg, "study")
            text = path.read_text(encoding="utf-8")
            spec = yaml.safe_load(text) or {}
        except Exception:  # noqa: BLE001 - the page still builds; it says the file could not be read
            out.append(f"- {_code(str(arg))}: the study file could not be read again")
            continue
        teacher = spec.get("teacher") if isinstance(spec.get("teacher"), dict) else {}
        changes = [f"{k}={_yaml_value(v)}" for k, v in (spec.get("set") or {}).items()]
        changes += [f"teacher {k}={_yaml_value(v)}" for k, v in (teacher.get("set") or {}).items()]
        axes: dict[str, list] = {}
        for grid in spec.get("grids") or []:
            for k, values in grid.items():
                axes.setdefault(k, [])
                axes[k] += [v for v in values if v not in axes[k]]
        line = f"- {_code(str(arg))} ({html.escape(str(spec.get('name', '?')), quote=False)})"   # text, not HTML
        desc = _description(text)
        if desc:
            line += f": {html.escape(desc, quote=False)}"
        line += ("\n  - changes from its recipes: " + (", ".join(map(_code, changes)) if changes else "nothing (the recipes as shipped)"))
        if axes:
            line += "\n  - varies: " + "; ".join(f"{_code(k)} over {', '.join(_yaml_value(v) for v in vs)}" for k, vs in axes.items())
        if counts and arg in counts:
            done, planned = counts[arg]
            line += (f"\n  - runs: all {planned} planned runs finished" if done >= planned else
                     f"\n  - runs: **{done} of its {planned} planned runs finished when this page was built** (the study "
                     f"was still running: `ebtl study status {arg}`)")
        out.append(line)
    return "\n".join(out) + "\n"


def write_report(sections: list[Section], out: Path, title: str, definitions: str,
                 provenance: str = "") -> tuple[Path, Path]:
    """``report.md`` and ``index.html`` of ``sections``; ``provenance`` (markdown, see :func:`provenance`)
    under the title. The HTML is the markdown rendered by markdown-it-py (CommonMark and its tables,
    raw HTML off: a name from the database is text)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    def text(value: str) -> str:   # names come from the database: no raw HTML in the markdown either
        return html.escape(value, quote=False)
    href = claims.results_href(out)
    md = [f"# {text(title)}\n", *([provenance] if provenance else []), definitions, ""]
    parts = [f"<h1>{html.escape(title)}</h1>",
             *([f"<div class='provenance'>{_md_to_html(provenance)}</div>"] if provenance else []),
             f"<div class='defs'>{_md_to_html(definitions)}</div>"]
    for s in sections:
        md.append(f"## {text(s.title)}\n\n*Paper: {text(s.paper)}. Rebuilt by `{s.command}`.*\n")
        parts.append(f"<h2>{html.escape(s.title)}</h2><p><em>Paper: {html.escape(s.paper)}. Rebuilt by "
                     f"<code>{html.escape(s.command)}</code>.</em></p>")
        block = claims.markdown(s.verdicts, href)
        if block:
            md.append(text(block))
            parts.append(f"<div class='verdict'>{_md_to_html(block)}</div>")
        if s.missing and not s.figures:
            md.append(f"> Not filled by these studies: {text(s.missing)}\n")
            parts.append(f"<p class='missing'>Not filled by these studies: {_md_inline(s.missing)}</p>")
            continue
        for k, fig in enumerate(s.figures, 1):
            rel = fig.relative_to(out)
            alt = s.title + (f" (figure {k} of {len(s.figures)})" if len(s.figures) > 1 else "")
            md.append(f"![{text(alt)}]({rel.as_posix()})  \n[PDF]({rel.with_suffix('.pdf').as_posix()})\n")
            data = base64.b64encode(fig.read_bytes()).decode()
            side = fig.with_suffix(".layout.json")
            layout = json.loads(side.read_text(encoding="utf-8")) if side.is_file() else {}
            attrs = "".join(f" data-{k}='{int(v)}'" for k, v in layout.items())   # panels, rows, cols
            parts.append(f"<img alt='{html.escape(alt)}'{attrs} src='data:image/png;base64,{data}'>")
        if s.body:
            md.append(text(s.body))
            parts.append(_md_to_html(s.body))
        if s.runs:
            md.append(f"<details><summary>{len(s.runs)} runs</summary>\n\n{text(', '.join(s.runs))}\n\n</details>\n")
            parts.append(f"<details><summary>{len(s.runs)} runs</summary><p>{html.escape(', '.join(s.runs))}</p></details>")
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}img{max-width:100%}"
             "table{border-collapse:collapse;font-size:.85em}td,th{border:1px solid #ccc;padding:2px 6px}"
             ".missing{color:#a40}code{background:#f4f4f4}th{background:#f4f4f4}"
             ".provenance{font-size:.85em;background:#fafafa;border:1px solid #ddd;padding:0 1em}"
             "table{display:block;overflow-x:auto}"
             ".verdict{background:#f3f7fc;border-left:4px solid #4a7ab5;padding:0 1em;margin:.5em 0}")
    (out / "index.html").write_text(encoding="utf-8", data=f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                                    f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
    return out / "index.html", out / "report.md"


def _md_inline(text: str) -> str:
    """One line of the report's markdown (code spans, emphasis) as inline HTML, raw HTML escaped."""
    from markdown_it import MarkdownIt
    return MarkdownIt("commonmark", {"html": False}).renderInline(text)


def _md_to_html(text: str) -> str:
    """The report's markdown as HTML: markdown-it-py's CommonMark with GFM tables (``\\|`` in a cell is
    a pipe, not a column), raw HTML off (escaped as text)."""
    from markdown_it import MarkdownIt
    return MarkdownIt("commonmark", {"html": False}).enable("table").render(text)
