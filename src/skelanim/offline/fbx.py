"""FBX through ``ufbx`` (PyPI 0.0.5), run in a child process.

ufbx 0.0.5's Python wrappers can crash the interpreter when a temporary element wrapper is
collected and the element is fetched again, so the whole import runs in ``python -m
skelanim.offline._fbx_worker``: it keeps every wrapper it touches alive, copies everything into
NumPy at once, writes an .npz and leaves with ``os._exit``. A native crash there becomes an
ImporterError here, never a dead interpreter.

What is imported: the skeleton (bone nodes, skin-cluster bone nodes and their ancestors below the
scene root), every anim stack as a clip with clip-local 0 at the stack's start, sampled at the scene
frame rate (or ``fps``); bind pose from the skin clusters (inverse bind = inverse of each cluster's
bind_to_world, mesh vertices taken to model space through bind_to_world · geometry_to_bone, which
includes geometry transforms and the mesh node's transform); the 4 heaviest influences per vertex.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..asset import Asset, Mesh, Skin, top_k_influences
from ..clip import Clip
from ..errors import ImporterError, MissingDependencyError
from ..skeleton import Skeleton

TIMEOUT_S = 300


def run_worker(mode, path, extra=(), timeout=TIMEOUT_S):
    """Run the worker in a child process; returns the loaded npz dict."""
    try:
        import ufbx  # noqa: F401  (fail here with a clear message if missing)
    except ImportError:
        raise MissingDependencyError("FBX import needs ufbx: pip install ufbx==0.0.5") from None
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "out.npz"
        cmd = [sys.executable, "-m", "skelanim.offline._fbx_worker", mode, os.fspath(path), os.fspath(out), *map(str, extra)]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ImporterError(f"the FBX parser did not finish within {timeout} s", path) from None
        if r.returncode != 0 or not out.exists():
            msg = (r.stderr or "").strip().splitlines()
            tail = msg[-1] if msg else ""
            if r.returncode < 0:
                raise ImporterError(f"the FBX parser crashed (signal {-r.returncode}); the file may be corrupt", path)
            if tail.startswith("ERROR:"):
                raise ImporterError(tail[6:].strip(), path)
            raise ImporterError(f"the FBX parser failed (exit {r.returncode}): {tail}", path)
        with np.load(out, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


def load_fbx(path, fps=None) -> Asset:
    """Import an FBX file through ufbx in a child process (a crash there is an ImporterError, not
    a crash here): skeleton nodes, every anim stack as a clip sampled at the scene rate (or ``fps``),
    skinned meshes with 4 influences, diffuse colours. Units: the file's (``meta['unit_cm']``)."""
    z = run_worker("import", path, [fps or 0])
    info = json.loads(str(z["info"]))
    if info.get("componentwise_scale"):
        import warnings
        warnings.warn(f"{path}: joints {', '.join(info['componentwise_scale'][:5])} use componentwise scale "
                      "inheritance, which skelanim composes as normal inheritance", stacklevel=2)
    J = len(info["names"])
    sk, order = Skeleton.build(info["names"], z["parents"], z["rest_t"], z["rest_r"], z["rest_s"],
                               inverse_bind=z["inverse_bind"], path=path, scale_compensate=z["scale_compensate"])
    new = np.empty(J, np.int64)
    new[order] = np.arange(J)
    clips = []
    for k, c in enumerate(info["clips"]):
        T, R, S = z[f"clip{k}_t"], z[f"clip{k}_r"], z[f"clip{k}_s"]
        if not (np.isfinite(T).all() and np.isfinite(R).all() and np.isfinite(S).all()):
            raise ImporterError(f"anim stack {c['name']!r} evaluates to NaN or inf", path)
        clips.append(Clip(c["name"], c["fps"], T[:, order], R[:, order], S[:, order]))
    meshes, skins = [], []
    for k, m in enumerate(info["meshes"]):
        mesh = Mesh(m["name"], z[f"mesh{k}_p"], z[f"mesh{k}_tri"], group=m["name"], color=m.get("color"),
                    vertex_colors=z[f"mesh{k}_vcol"] if f"mesh{k}_vcol" in z else None)
        meshes.append(mesh)
        jj = new[z[f"mesh{k}_joints"]]
        skins.append(Skin(m["name"], *top_k_influences(jj, z[f"mesh{k}_weights"], 4)))
    meta = {"format": "fbx", "unit_cm": info["unit_meters"] * 100.0, "fps": info["scene_fps"], "axes": info["axes"],
            "source_influences": info.get("max_influences", 0),
            "scale_compensated": [info["names"][k] for k in np.nonzero(z["scale_compensate"])[0]],
            "clip_starts": [c["start"] for c in info["clips"]]}
    return Asset(sk, clips, meshes, skins, source=str(path), meta=meta)


def reference_evaluate(path, stack_index, times):
    """ufbx's own evaluation (for tests): node world matrices of the imported joints (by name) and
    ufbx's skinned positions of the first skinned mesh, at absolute scene times."""
    z = run_worker("reference", path, [stack_index, ",".join(repr(float(t)) for t in times)])
    return z
