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
    run = lambda ci: subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", str(tmp_path)],
        cwd=tmp_path, capture_output=True, text=True,
        env={**{k: v for k, v in os.environ.items() if k != "CI"}, **({"CI": ci} if ci else {})})
    r = run("true")
    assert r.returncode == 1, r.stdout
    assert "no OpenGL 4.3 context: frobnicated" in r.stdout and "xdotool is needed" in r.stdout
    assert "1 failed, 1 passed, 1 error" in r.stdout
    r = run(None)                                  # a developer's machine: skips stay skips
    assert r.returncode == 0 and "1 passed, 2 skipped" in r.stdout, r.stdout
