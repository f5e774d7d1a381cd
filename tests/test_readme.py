"""The README's Python example runs as written (from the repository root)."""
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_example(monkeypatch):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README has no Python example"
    if not (ROOT / ".." / "shared" / "assets" / "gltf" / "Fox.glb").exists():
        pytest.skip("../shared/assets not found")
    monkeypatch.chdir(ROOT)
    ns = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)
    assert ns["verts"].shape[0] == 10 and ns["frame"].world.shape[0] == 1000
