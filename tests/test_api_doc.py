"""docs/api.md cannot rot: its `ebtl ...` commands build the tiny database (through the real CLI), then
its Python cells run in order in one namespace, and each cell's printed output must match the text
block after it, numbers aside (platform noise in the last digit of a float is not rot; a renamed
column, a changed shape of a frame or a failing call is). `EBTL_WRITE_DOCS=1` rewrites the outputs
from this run instead."""
import contextlib
import io
import os
import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```\n", re.S | re.M)
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?|\bnan\b|\bNaN\b|<NA>")


def blocks(text: str) -> list[tuple[str, str, tuple[int, int]]]:
    """(language, body, (start, end) of the body in text) of every fenced block."""
    return [(m.group(1), m.group(2), m.span(2)) for m in FENCE.finditer(text)]


def shape(text: str) -> list[str]:
    """The output with every number masked and runs of spaces collapsed: what must not change."""
    return [" ".join(NUMBER.sub("#", line).split()) for line in text.strip().splitlines()]


def test_api_doc_runs_as_written(tmp_path, monkeypatch):
    text = DOC.read_text()
    found = blocks(text)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "artifacts"))
    monkeypatch.delenv("EBTL_DB", raising=False)
    commands = [line for lang, body, _ in found if lang == "bash" for line in body.splitlines() if line.startswith("ebtl ")]
    assert len(commands) >= 5
    runner = CliRunner()
    for line in commands:
        res = runner.invoke(app, shlex.split(line)[1:])
        assert res.exit_code == 0, f"{line}\n{res.output}"

    namespace: dict = {}
    outputs = []   # (span of the expected text block, printed)
    for i, (lang, body, _) in enumerate(found):
        if lang != "python":
            continue
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(body, f"{DOC.name} cell {i}", "exec"), namespace)  # noqa: S102 - the doc's own code
        after = found[i + 1] if i + 1 < len(found) else None
        assert after is not None and after[0] == "text", f"cell {i} of {DOC.name} has no text block after it"
        outputs.append((after[2], out.getvalue()))
    assert len(outputs) >= 8

    if os.environ.get("EBTL_WRITE_DOCS"):
        for (start, end), printed in reversed(outputs):
            text = text[:start] + printed.rstrip("\n") + "\n" + text[end:]
        DOC.write_text(text)
        return
    for (start, end), printed in outputs:
        expected = text[start:end]
        assert shape(printed) == shape(expected), f"{DOC.name} shows\n{expected}\nbut the cell now prints\n{printed}"


@pytest.mark.parametrize("call, message", [
    ("api.open(str(tmp / 'nothing.db'))", "no database at"),
    ("api.runs(api.open(db), columns=['name', 'ppo.lrr'])", "did you mean 'ppo.lr'"),
    ("api.curves(api.open(db), 'no-such-run')", "no run 'no-such-run'"),
    ("api.runs(api.open(db), tags=['=x'])", "non-empty key"),
])
def test_api_mistakes_are_one_line_errors(tmp_path, call, message):
    from ebtl_core import api
    from ebtl_core.store import Store
    db = str(tmp_path / "a.db")
    with Store.open(db) as store:
        store.create_run(kind="teacher", name="t", env="minigrid-alt_goal-source", seed=0, recipe_text="ppo: {lr: 0.1}\n",
                         recipe_hash="h", total_steps=1)
    with pytest.raises(Exception) as info:
        eval(call, {"api": api, "db": db, "tmp": tmp_path})  # noqa: S307
    assert message in str(info.value) and "\n" not in str(info.value)
