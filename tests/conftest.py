import os
from pathlib import Path

import pytest
from hypothesis import settings

# first calls compile Numba kernels (seconds on a fresh checkout): no per-example deadline
settings.register_profile("skelanim", deadline=None)
settings.load_profile("skelanim")

ASSETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "assets"
ASSETS = ASSETS.resolve()


def asset(rel):
    p = ASSETS / rel
    if not p.exists():
        pytest.skip(f"shared asset {rel} not found at {p}")
    return p


def all_assets(kind=None):
    if not ASSETS.exists():
        return []
    exts = {"bvh": (".bvh",), "gltf": (".gltf", ".glb"), "fbx": (".fbx",)}
    out = []
    for sub in ("bvh", "gltf", "fbx"):
        if kind and sub != kind:
            continue
        out += sorted(str(p.relative_to(ASSETS)) for p in (ASSETS / sub).glob("*") if p.suffix.lower() in exts[sub])
    return out


@pytest.fixture(scope="session")
def builtin():
    from skelanim.builtin import character
    return character()


_gl = {}


def gl_context():
    """A standalone moderngl EGL context, or skip with the reason."""
    if "ctx" not in _gl:
        try:
            from skelanim.gpu.context import create_context
            _gl["ctx"] = create_context()
        except Exception as e:  # noqa: BLE001 - skip reason
            _gl["ctx"] = None
            _gl["why"] = str(e)
    if _gl["ctx"] is None:
        pytest.skip(f"no OpenGL 4.3 context: {_gl['why']}")
    return _gl["ctx"]
