"""`ebtl ui`: the read-only web view. Pages through Flask's test client (escaping, filters, sorting,
charts, reports, never a write), the command's one-line errors, and the real server in a real
headless browser (Chromium through Playwright; skipped, with the reason, where either is missing)."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from _tiny_runs import STUDENT_NAME, TEACHER_NAME, ebtl, tiny_db  # noqa: F401 - the fixture

flask = pytest.importorskip("flask", reason="ebtl ui needs Flask: pip install -e '.[ui]'")

CHROMIUM = os.environ.get("EBTL_TEST_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def _playwright_missing() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright; no browser download needed)"
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        return f"no Chromium at {CHROMIUM} (apt-get install chromium, or set EBTL_TEST_CHROMIUM)"
    return None


@pytest.fixture(scope="module")
def client(tiny_db, tmp_path_factory):
    from ebtl_cli.web.app import create_app
    from ebtl_core.store import Store
    url, _ = tiny_db
    reports = tmp_path_factory.mktemp("report")
    (reports / "index.html").write_text("<h1>study report</h1><img src='curves.png'>")
    (reports / "curves.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    store = Store.open(url, readonly=True)
    app = create_app(store, db_label="runs.db", reports=[reports], db_arg=url)
    yield app.test_client()
    store.close()


def _ids(html: str) -> list[int]:
    import re
    return [int(m) for m in re.findall(r'class="run-link" href="/run/(\d+)"', html)]


def test_runs_page_lists_filters_and_sorts(client):
    page = client.get("/")
    assert page.status_code == 200
    html = page.get_data(as_text=True)
    assert _ids(html) == [1, 2]
    assert "&lt;b&gt;teacher&lt;/b&gt;" in html and "<b>teacher</b>" not in html
    assert "Content-Security-Policy" in page.headers
    assert _ids(client.get("/?kind=transfer").get_data(as_text=True)) == [2]
    assert _ids(client.get("/?method=ebtl&env=alt_goal-target").get_data(as_text=True)) == [2]
    assert _ids(client.get("/?name=TEACH").get_data(as_text=True)) == [1]          # substring, any case
    assert _ids(client.get("/?name=ebtl-*").get_data(as_text=True)) == [2]         # a pattern
    assert _ids(client.get("/?status=finished&sort=id&order=desc").get_data(as_text=True)) == [2, 1]
    assert _ids(client.get("/?sort=name").get_data(as_text=True)) == [2, 1]        # 'ebtl-student' < 'tiny ...'
    assert "No run matches" in client.get("/?status=failed").get_data(as_text=True)
    assert _ids(client.get("/?tag=setup").get_data(as_text=True)) == [2]            # a tag key
    assert _ids(client.get("/?tag=owner%3D%3Cme%3E").get_data(as_text=True)) == [2]  # key=value
    assert _ids(client.get("/?tag=owner%3Dyou").get_data(as_text=True)) == []
    assert "owner=&lt;me&gt;" in html and "<me>" not in html
    # the sort links keep the filters
    assert 'href="/?kind=transfer&amp;sort=name&amp;order=asc"' in client.get("/?kind=transfer").get_data(as_text=True)


def test_bad_query_values_are_a_400_page_that_says_why(client):
    page = client.get("/?status=<bogus>")
    assert page.status_code == 400
    html = page.get_data(as_text=True)
    assert "unknown run status &#39;&lt;bogus&gt;&#39;" in html and "<bogus>" not in html
    assert client.get("/?sort=nope").status_code == 400
    assert client.get("/?tag=%3Dx").status_code == 400      # an empty tag key
    assert client.get("/run/99").status_code == 404
    assert client.get("/run/1/nope.png").status_code == 404
    assert client.post("/").status_code == 405     # nothing to submit: read-only


def test_teacher_page(client):
    html = client.get("/run/1").get_data(as_text=True)
    assert "tiny &lt;b&gt;teacher&lt;/b&gt; &amp; &#34;q&#34; &#39;s" in html and "<b>teacher</b>" not in html
    for text in ("Provenance", "recipe_hash", "git_rev", "Where it trained", "threads", "torch ",
                 "Energy scores", "512 training states", "Resolved recipe", "ppo:", "Checkpoints",
                 "Students of this teacher", STUDENT_NAME):
        assert text in html, text
    assert 'src="/run/1/evaluation.png"' in html and 'src="/run/1/energy.png"' in html
    assert 'src="/run/1/guidance.png"' not in html
    assert '<p class="note">first line\n&lt;i&gt;second&lt;/i&gt;</p>' in html
    # the render command quotes the name for a shell, then for HTML
    assert "ebtl render &#39;tiny &lt;b&gt;teacher&lt;/b&gt; &amp; &#34;q&#34; &#39;&#34;&#39;&#34;&#39;s&#39; --step 512" in html


def test_student_page(client):
    html = client.get("/run/2").get_data(as_text=True)
    for text in ("Guidance", "correct guidance", "tau (quantile", "teacher <a href=\"/run/1\">", "Evaluations"):
        assert text in html, text
    assert 'src="/run/2/evaluation.png"' in html and 'src="/run/2/guidance.png"' in html
    assert 'src="/run/2/energy.png"' not in html


@pytest.mark.parametrize("path", ["/run/1/evaluation.png", "/run/1/energy.png", "/run/2/evaluation.png", "/run/2/guidance.png"])
def test_charts_are_png_images(client, path):
    from PIL import Image
    import io
    res = client.get(path)
    assert res.status_code == 200 and res.mimetype == "image/png"
    im = Image.open(io.BytesIO(res.data))
    assert im.width > 300 and im.height > 200


def test_chart_not_there_is_404(client):
    assert client.get("/run/1/guidance.png").status_code == 404
    assert client.get("/run/2/energy.png").status_code == 404


def test_report_folders_are_served_and_nothing_outside(client):
    assert "report: " in client.get("/").get_data(as_text=True)
    assert b"study report" in client.get("/reports/0/").data
    assert client.get("/reports/0/curves.png").status_code == 200
    assert client.get("/reports/0/../runs.db").status_code == 404
    assert client.get("/reports/0/%2e%2e/runs.db").status_code == 404
    assert client.get("/reports/1/").status_code == 404


def test_guidance_is_downsampled():
    import numpy as np
    import pandas as pd

    from ebtl_core.analysis.runview import guidance_over_training
    n = 100_000
    g = np.repeat(np.arange(n // 4), 4)
    guided = (g % 2 == 0)
    familiar = np.ones(n, bool)
    familiar[::4] = False
    frame = pd.DataFrame({"global_step": g, "phi": np.linspace(0, 1, n), "guided": pd.array(guided, "boolean"),
                          "familiar": pd.array(familiar, "boolean")})
    out = guidance_over_training(frame, bins=50)
    assert len(out) == 50 and out["rows"].sum() == n
    assert np.allclose(out["guided_fraction"], 0.5, atol=0.01)
    assert np.allclose(out["correct_rate"], 0.75, atol=0.01)
    assert (np.diff(out["phi_mean"]) > 0).all()
    assert guidance_over_training(frame.iloc[:0]).empty


def _snapshot(folder: Path) -> dict:
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir() if p.is_file()}


def test_ui_reads_and_never_writes(tiny_db, client):
    url, folder = tiny_db
    before = _snapshot(folder)
    for path in ("/", "/?kind=teacher", "/run/1", "/run/2", "/run/1/evaluation.png", "/run/1/energy.png",
                 "/run/2/guidance.png"):
        assert client.get(path).status_code == 200
    assert _snapshot(folder) == before   # no -wal / -shm files, the database file untouched


def _one_error_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


def test_ui_command_errors_are_one_line(tmp_path, tiny_db, monkeypatch):
    url, _ = tiny_db
    assert "no database at" in _one_error_line(ebtl("ui", "--db", tmp_path / "none.db"))
    assert "--reports" in _one_error_line(ebtl("ui", "--db", url, "--reports", tmp_path / "nope"))
    assert not (tmp_path / "none.db").exists()
    monkeypatch.setitem(sys.modules, "flask", None)     # as if Flask were not installed
    line = _one_error_line(ebtl("ui", "--db", url))
    assert "needs Flask" in line and "ebtl[ui]" in line


def test_ui_port_in_use_is_one_line(tiny_db):
    url, _ = tiny_db
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "ebtl_cli.main", "ui", "--db", url, "--port", str(port)],
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: cannot listen on 127.0.0.1:{port}"), proc.stderr


@pytest.fixture
def server(tiny_db):
    """The real command, `ebtl ui --port 0`, in a subprocess; its URL from the line it prints."""
    url, _ = tiny_db
    proc = subprocess.Popen([sys.executable, "-m", "ebtl_cli.main", "ui", "--db", url, "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()   # blocks until the server prints its address (or exits)
        assert "http://127.0.0.1:" in line, line + proc.stderr.read()
        yield line.split(" at ", 1)[1].split()[0]
        proc.send_signal(signal.SIGINT)  # Ctrl-C: a quiet stop
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0 and out.strip() == "ebtl ui: stopped" and not err.strip(), (out, err)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_in_a_headless_browser(server, tmp_path):
    """Load the runs page, filter to the transfer runs, click through to the student, check every chart
    loaded, follow the teacher link, and take screenshots (EBTL_UI_SCREENSHOTS=DIR keeps them). Skipped
    without Chromium or Playwright; with EBTL_REQUIRE_BROWSER=1 (CI) that fails instead."""
    missing = _playwright_missing()
    if missing:
        if os.environ.get("EBTL_REQUIRE_BROWSER") == "1":
            pytest.fail(f"EBTL_REQUIRE_BROWSER=1 but {missing}")
        pytest.skip(missing)
    from playwright.sync_api import sync_playwright
    problems = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("console", lambda msg: problems.append(msg.text) if msg.type in ("error", "warning") else None)
            page.on("pageerror", lambda exc: problems.append(str(exc)))
            page.on("response", lambda r: problems.append(f"{r.status} {r.url}") if r.status >= 400 else None)
            page.goto(server, wait_until="load")
            assert page.title() == "runs · ebtl"
            assert page.locator("a.run-link").count() == 2
            assert page.locator("a.run-link").first.inner_text() == TEACHER_NAME   # shown as text, not markup
            page.screenshot(path=str(tmp_path / "runs.png"), full_page=True)

            page.select_option("#filter-kind", "transfer")
            page.click("#apply")
            page.wait_for_load_state("load")
            assert "kind=transfer" in page.url
            links = page.locator("a.run-link")
            assert links.count() == 1 and links.first.inner_text() == STUDENT_NAME

            links.first.click()
            page.wait_for_load_state("load")
            assert page.url.rstrip("/").endswith("/run/2")
            assert page.inner_text("#run-name") == STUDENT_NAME
            charts = page.locator("figure.chart img")
            assert charts.count() == 2
            for i in range(charts.count()):
                img = charts.nth(i)
                assert img.evaluate("el => el.complete && el.naturalWidth") > 0, img.get_attribute("src")
            page.screenshot(path=str(tmp_path / "student.png"), full_page=True)

            page.click(f"text={TEACHER_NAME}")
            page.wait_for_load_state("load")
            assert page.url.rstrip("/").endswith("/run/1")
            assert page.locator("#chart-energy").evaluate("el => el.naturalWidth") > 0
            page.screenshot(path=str(tmp_path / "teacher.png"), full_page=True)
        finally:
            browser.close()
    assert not problems, problems   # no CSP violation, no failed load, no script error
    keep = os.environ.get("EBTL_UI_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        for name in ("runs.png", "student.png", "teacher.png"):
            shutil.copy(tmp_path / name, Path(keep) / name)
    for name in ("runs.png", "student.png", "teacher.png"):
        assert (tmp_path / name).stat().st_size > 10_000
