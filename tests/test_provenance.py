"""The provenance a report page names: a checkout counts as dirty for changed code, not for the
committed report pages a rebuild rewrites under docs/."""
import subprocess

from ebtl_core import provenance


def test_a_checkout_is_dirty_for_changed_code_but_not_for_rebuilt_pages(tmp_path, monkeypatch):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)
    git("init", "-q")
    (tmp_path / "docs" / "report").mkdir(parents=True)
    (tmp_path / "docs" / "report" / "index.html").write_text("old page")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")

    def in_tmp(*args):
        out = subprocess.run(["git", *args], capture_output=True, text=True, cwd=tmp_path)
        return out.stdout if out.returncode == 0 else None
    monkeypatch.setattr(provenance, "_git", in_tmp)
    for f in (provenance.git_revision, provenance.git_dirty):
        f.cache_clear()
    try:
        assert provenance.git_revision() and provenance.git_dirty() is False
        (tmp_path / "docs" / "report" / "index.html").write_text("rebuilt page")
        provenance.git_dirty.cache_clear()
        assert provenance.git_dirty() is False            # a rebuilt page changes no result
        (tmp_path / "code.py").write_text("x = 2\n")
        provenance.git_dirty.cache_clear()
        assert provenance.git_dirty() is True
    finally:
        for f in (provenance.git_revision, provenance.git_dirty):
            f.cache_clear()
