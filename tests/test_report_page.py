"""The report page as a reader sees it (issue 26's "Done when"): a small study trained and reported
through the real CLI; its index.html has as many header cells as data cells in every table row, no
literal markdown markup, no figure with more than 3 panels a row, its git revision and its rebuild
command, a verdict per section; and in headless Chromium every figure loads and nothing is wider than
the page. EBTL_REPORT_SCREENSHOTS=DIR keeps the screenshot (DIR/report.png)."""
import json
import os
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from test_paper import _cells_per_row, ebtl, small_study


class _Text(HTMLParser):
    """The page's text outside <code> (what a reader reads as prose)."""

    def __init__(self):
        super().__init__()
        self.depth, self.parts = 0, []

    def handle_starttag(self, tag, attrs):
        self.depth += tag == "code"

    def handle_endtag(self, tag):
        self.depth -= tag == "code"

    def handle_data(self, data):
        if not self.depth:
            self.parts.append(data)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("page")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "art"))
        db = f"sqlite:///{d / 'p.db'}"
        study = small_study(d / "alt_goal.yaml", "alt_goal")
        res = ebtl("study", "run", study, "--db", db)
        assert res.exit_code == 0, res.output
        res = ebtl("report", "paper", study, "--out", d / "report", "--db", db)
        assert res.exit_code == 0, res.output
    return d / "report", study, db


def test_page_tables_markup_layout_and_provenance(report):
    out, study, db = report
    page = (out / "index.html").read_text()
    tables = _cells_per_row(page)
    assert len(tables) >= 8
    for head, rows in tables:
        assert rows and all(n == head for n in rows), (head, rows)
    parser = _Text()
    parser.feed(page)
    prose = "".join(parser.parts)
    assert "**" not in prose and "`" not in prose and "](" not in prose    # no markdown left unrendered
    images = re.findall(r"<img alt='([^']*)'([^>]*) src=", page)
    assert len(images) >= 7
    assert len({alt for alt, _ in images}) == len(images)    # each figure its own alt text ("figure k of n")
    for alt, attrs in images:
        cols = re.search(r"data-cols='(\d+)'", attrs)
        assert cols and 1 <= int(cols.group(1)) <= 3, (alt, attrs)
    for side in (out / "figures").glob("*.layout.json"):
        layout = json.loads(side.read_text())
        assert layout["cols"] <= 3 and layout["rows"] * layout["cols"] >= layout["panels"], (side.name, layout)
    from ebtl_core.provenance import git_revision
    rev = git_revision()
    assert "git revision" in page and (rev is None or rev in page)
    assert f"rebuild this page: <code>ebtl report paper {study} --out {out}" in page
    # every item's own command names the study and the database it was built from
    commands = re.findall(r"Rebuilt by <code>(ebtl report [^<]*)</code>", page)
    assert len(commands) >= 8 and all(str(study) in c and f"--db {db}" in c for c in commands), commands
    # a verdict per section that has data: the claim, the measurement and the verdict, with the link
    filled = len(re.findall(r"<h2>", page)) - page.count("class='missing'")
    assert page.count("class='verdict'") >= filled - 3   # the environments, the networks and the appendix tables claim nothing
    assert "Fig. 2" in page and "The environments" in page
    assert "The networks: trunk and heads" in page and "43,960 parameters" in page and (out / "figures" / "networks.png").is_file()
    # the label-free separation of the EBTL-family students, beside the AUROC (issue 29)
    assert "separation D, label-free" in page and list((out / "figures").glob("separation_*.png"))


def test_page_in_a_headless_browser(report, tmp_path):
    from test_ui import CHROMIUM, CHROMIUM_ARGS, _playwright_missing   # (test_ui skips itself without Flask)
    missing = _playwright_missing()
    if missing:
        if os.environ.get("EBTL_REQUIRE_BROWSER") == "1":
            pytest.fail(f"EBTL_REQUIRE_BROWSER=1 but {missing}")
        pytest.skip(missing)
    from playwright.sync_api import sync_playwright
    out, _, _ = report
    keep = Path(os.environ.get("EBTL_REPORT_SCREENSHOTS", tmp_path))
    keep.mkdir(parents=True, exist_ok=True)
    problems = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("pageerror", lambda exc: problems.append(str(exc)))
            page.on("requestfailed", lambda r: problems.append(f"failed {r.url}"))
            page.goto((out / "index.html").resolve().as_uri(), wait_until="load")
            images = page.locator("img")
            assert images.count() >= 7
            for i in range(images.count()):
                assert images.nth(i).evaluate("el => el.complete && el.naturalWidth > 0")
                # a figure is shown at a readable size: never shrunk below a third of the column
                assert images.nth(i).evaluate("el => el.getBoundingClientRect().width") > 300
            assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")   # no sideways scroll
            assert page.locator(".verdict").count() >= 5 and page.locator(".provenance").count() == 1
            page.screenshot(path=str(keep / "report.png"), full_page=True)
            page.screenshot(path=str(keep / "report_top.png"))
        finally:
            browser.close()
    assert not problems, problems


def test_a_figure_title_stays_above_its_panels_titles(tmp_path):
    """``_save`` lays panels out below the figure's title: tight_layout alone packs the top row's
    (two-line) titles into the title's band on a tall figure of many panels."""
    from ebtl_core.analysis.figures import _panels, _save
    fig, axes = _panels(18, 5.2, 3.8)
    for i, ax in enumerate(axes):
        ax.plot([0, 1], [0, i])
        ax.set_title(f"a long teacher name number {i}\n(energy-regularised teacher), 1 runs", fontsize=8)
    fig.suptitle("target: energy scores under each teacher", fontsize=9)
    _save(fig, tmp_path, "many")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    renderer = FigureCanvasAgg(fig).get_renderer()   # _save closed the figure: measure on a fresh canvas
    title = fig._suptitle.get_window_extent(renderer)
    tops = [ax.title.get_window_extent(renderer) for ax in axes[:3]]
    assert all(box.y1 <= title.y0 for box in tops), (title, tops)
