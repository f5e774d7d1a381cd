"""A shared headless OpenGL 4.3+ context (EGL; Mesa llvmpipe works without a GPU)."""
from __future__ import annotations

from importlib import resources

from ..errors import BackendError, MissingDependencyError

_ctx = None


def create_context(require=430):
    """The process-wide standalone context (created once)."""
    global _ctx
    if _ctx is not None:
        return _ctx
    try:
        import moderngl
    except ImportError:
        raise MissingDependencyError("the GPU backend needs moderngl: pip install 'skelanim[render]'") from None
    errors = []
    for kw in ({"backend": "egl"}, {}):
        try:
            ctx = moderngl.create_context(standalone=True, require=require, **kw)
            _ctx = ctx
            return ctx
        except Exception as e:  # noqa: BLE001 - each backend fails differently
            errors.append(f"{kw.get('backend', 'default')}: {e}")
    raise BackendError("cannot create an OpenGL 4.3 context (" + "; ".join(errors) +
                       "). Install Mesa's EGL (apt-get install libegl1 libgl1-mesa-dri) or use --backend cpu")


def shader_source(name: str) -> str:
    """A compute shader with the version line and common.glsl prepended (package data); a line
    ``// #include other.glsl`` is replaced by that file."""
    pkg = resources.files("skelanim.gpu") / "shaders"
    common = (pkg / "common.glsl").read_text()
    body = "".join((pkg / ln.split()[-1]).read_text() if ln.startswith("// #include ") else ln
                   for ln in (pkg / name).read_text().splitlines(keepends=True))
    lines = body.splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("layout(local_size"))
    # common code comes after the work-group size so gl_WorkGroupSize is a constant there
    return "#version 430\n" + "".join(lines[:k + 1]) + common + "\n" + "".join(lines[k + 1:])
