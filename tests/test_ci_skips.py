"""Under CI (CI=true) a skipped test is a failure (tests/conftest.py), whatever the skip's reason."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def test_skips_fail_under_ci_and_name_the_reason(tmp_path):
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_x.py").write_text(
        "import pytest\n"
        "def test_needs_gl():\n    pytest.skip('no OpenGL 4.3 context: frobnicated')\n"
        "@pytest.mark.skipif(True, reason='xdotool is needed')\ndef test_marked():\n    pass\n"
        "def test_fine():\n    pass\n")
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", str(tmp_path)],
        cwd=tmp_path, capture_output=True, text=True,
        env={**os.environ, "CI": "true"})
    assert r.returncode == 1, r.stdout
    assert "no OpenGL 4.3 context: frobnicated" in r.stdout and "xdotool is needed" in r.stdout
    assert "1 failed, 1 passed, 1 error" in r.stdout


def test_ci_flag_values(monkeypatch):
    import conftest
    for v, on in (("true", True), ("1", True), ("yes", True), ("", False), ("0", False), ("false", False)):
        monkeypatch.setenv("CI", v)
        assert conftest._ci() is on, v
    monkeypatch.delenv("CI")
    assert not conftest._ci()                      # a developer's machine: skips stay skips
