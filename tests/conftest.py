import os
from pathlib import Path

import pytest
from hypothesis import settings

# first calls compile Numba kernels (seconds on a fresh checkout): no per-example deadline
settings.register_profile("skelanim", deadline=None)
settings.load_profile("skelanim")

def _ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


# Under CI (CI=true, as .ci/run is run) a skip is a failure: a skip means something the suite needs
# (a GL context, Xvfb, an asset, a package) is missing, and a broken install step must not hide as
# "passed, N skipped". Generic: whatever the reason, the message names it.
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and not hasattr(rep, "wasxfail") and _ci():
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = (f"skipped under CI={os.environ['CI']}, which counts as a failure: {reason}\n"
                        f"(install what is missing in .ci/run or the test extra)")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and _ci():
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = f"{collector.nodeid} skipped under CI={os.environ['CI']}, which counts as a failure: {reason}"


ASSETS = Path(__file__).resolve().parents[1] / ".." / "shared" / "assets"
ASSETS = ASSETS.resolve()


# a 2-joint BVH for tests that write one: 3 channels + 3 rotations on the root, 3 rotations on the
# child; FRAMES is the frame count to fill in, the rows follow
TWO_JOINT_BVH_HEAD = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: FRAMES
Frame Time: 0.033333
"""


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


def vertex_feedback(ctx, vao, n):
    """(n, 6) float32: the v_pos and v_nrm a vertex shader writes for n vertices, read back with
    transform feedback. A framebuffer is bound first: a surfaceless EGL context has no default
    one, and Mesa skips a draw (transform feedback included) while none is complete, so the
    output stayed zeros unless an earlier test had bound one."""
    import moderngl
    import numpy as np
    if "fbo" not in _gl:
        _gl["fbo"] = ctx.simple_framebuffer((1, 1))
    _gl["fbo"].use()
    out = ctx.buffer(reserve=n * 24)
    vao.transform(out, mode=moderngl.POINTS, vertices=n)
    return np.frombuffer(out.read(), np.float32).reshape(-1, 6)


def toc_entries(data: bytes) -> dict:
    """{(type, name): (offset, length)} of a .spu package, read with plain struct from
    docs/format.md's layout (independent of skelanim's reader)."""
    import struct
    n = struct.unpack_from("<I", data, 12)[0]
    out, pos = {}, 32
    for _ in range(n):
        t, nlen, off, length, _, _ = struct.unpack_from("<4sIQQII", data, pos)
        out[(t.decode(), data[pos + 32:pos + 32 + nlen].decode())] = (off, length)
        pos += 32 + nlen + (-nlen) % 8
    return out


def patch_bench(monkeypatch, name, value):
    """Set ``name`` in every module of the ``skelanim.bench`` package that holds it (its modules
    import their helpers by name, so a stub must replace each binding)."""
    import importlib
    import pkgutil
    import skelanim.bench as b
    mods = [b] + [importlib.import_module(f"skelanim.bench.{m.name}") for m in pkgutil.iter_modules(b.__path__)]
    hit = [m for m in mods if hasattr(m, name)]
    assert hit, f"skelanim.bench has no {name}"
    for m in hit:
        monkeypatch.setattr(m, name, value)


@pytest.fixture
def threads2(monkeypatch):
    """Two threads, and the split taken even for these small calls."""
    import skelanim
    from skelanim.runtime import _parallel_kernels, skinning
    monkeypatch.setattr(_parallel_kernels, "MIN_PER_THREAD", 4)
    monkeypatch.setattr(skinning, "MIN_SKIN_VERTICES", 1024)
    prev = skelanim.get_threads()
    skelanim.set_threads(2)
    yield
    skelanim.set_threads(prev)
