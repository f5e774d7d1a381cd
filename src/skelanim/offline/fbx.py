"""FBX through ``ufbx`` (PyPI 0.0.5), run in a child process.

ufbx 0.0.5's Python wrappers can crash the interpreter when a temporary element wrapper is
collected and the element is fetched again, so the whole import runs in ``python -m
skelanim.offline._fbx_worker``: it keeps every wrapper it touches alive, copies everything into
NumPy at once, writes an .npz and leaves with ``os._exit``. A native crash there becomes an
ImporterError here, never a dead interpreter.

What is imported (ufbx's scene model is the reference for all of it):

- joints: bone nodes, skin-cluster bone nodes (the scene root too, if a cluster uses it), the nodes
  of plain meshes (bound rigidly: one influence, weight 1) and of skinned meshes with unweighted
  vertices (ufbx leaves those at the mesh node's transform), and their ancestors; in a file without
  bones or clusters, every animated node. Each joint keeps ufbx's inheritance mode (normal, ignore
  parent scale, componentwise scale: ``Skeleton.inherit_mode``).
- clips: one per anim stack, clip-local 0 at the stack's start, with explicit key times
  (``Clip.times``): every curve key time (and its cyclic repeats where a curve extrapolates), a step
  where ufbx's evaluation jumps (constant keys), and between them only the keys lerp / slerp of the
  local TRS needs to stay within ``tolerance`` (default :data:`TOLERANCE`, 1e-4) of
  ``ufbx.evaluate_transform`` (layers, pre/post extrapolation and cubic tangents included), placed
  greedily: joint world positions within tolerance × the length scale, world axes and morph weights
  within tolerance. ``asset.meta["resampling"]`` gives each clip's key count and the largest
  deviation measured.
- bind pose: inverse bind = inverse of each cluster's bind_to_world (ufbx's rest world for joints
  without a cluster); skinned vertices in model space through bind_to_world · geometry_to_bone of
  their heaviest cluster, so the skinned result is bone_world · geometry_to_bone · v as in ufbx;
  the 4 heaviest influences per vertex, renormalized (ufbx normalizes too).
- skinning method of the skin deformer (linear, dual quaternion, blended with per-vertex DQ
  weights): ``Skin.method``, ``Skin.dq_weights``.
- user curves: every animated user-defined node property (custom attributes) becomes a float
  curve ``<node>.<property>`` of its clip's :class:`~skelanim.tracks.ClipTracks` (``asset.tracks``),
  resampled like the joints against ufbx's own evaluation (within ``tolerance`` × max(1, the
  curve's value range)); ``meta["resampling"]`` lists them. ufbx exposes no timeline markers, so
  no events come from FBX.
- blend shapes: one morph target per blend keyframe (in-between shapes too), weights = ufbx's
  effective keyframe weights, animated in ``Clip.morph_weights``. Normal offsets are not imported
  (mesh normals are recomputed from positions).
- materials: the diffuse colour × factor (else ufbx's PBR base colour), per-material vertex colours,
  colour set 0; the diffuse (else base colour) file texture, embedded in the FBX or a file inside its
  folder (:func:`skelanim.offline.textures.find_texture_file`; ``--allow-dir`` for others), with its
  UVs (V flipped to a top-left origin). A textured mesh has one vertex per (control point, UV) pair:
  vertices 0..V-1 are the control points, UV seams add copies after them carrying the same weights,
  morph deltas, colours and (unsplit-mesh) normals. A mesh whose materials show different
  textures becomes one Mesh per material (``<node>:<material>``, group = the node). See
  docs/fidelity.md.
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
from ._fbx_scene import MEMORY_ENV
from ..errors import ImporterError, MissingDependencyError, UsageError
from ..resample import resample_clip
from ..skeleton import Skeleton
from .key_placement import length_scale  # noqa: F401  (the length tolerances are relative to; shared with glTF)

TIMEOUT_S = 300
TOLERANCE = 1e-4        # of the length scale: 0.19 mm on a 1.86 m character (docs/fidelity.md)


def memory_cap() -> int:
    """The FBX worker's memory cap: three quarters of this machine's memory (0: none known). A file
    that makes ufbx allocate past it is refused with a message rather than swapping the machine."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") * 3 // 4)
    except (AttributeError, ValueError, OSError):
        return 0


def _memory_env(path) -> int:
    """The worker's cap in bytes: ``$SKELANIM_FBX_MEMORY_BYTES`` read as ``--max-memory`` sizes are
    (``123456``, ``512M``, ``8G``; ``none`` / ``0``: no cap, sent as 0), else :func:`memory_cap`."""
    text = os.environ.get(MEMORY_ENV, "").strip()
    if not text:
        return memory_cap()
    from ..memory import parse_size
    try:
        v = parse_size(text)
    except UsageError as e:
        raise UsageError(f"${MEMORY_ENV}: {e.problem}", path) from None
    return 0 if v == float("inf") else int(min(v, 2 ** 62))


def run_worker(mode, path, extra=(), timeout=TIMEOUT_S):
    """Run the worker in a child process; returns the loaded npz dict."""
    try:
        import ufbx  # noqa: F401  (fail here with a clear message if missing)
    except ImportError:
        raise MissingDependencyError("FBX import needs ufbx: pip install ufbx==0.0.5") from None
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "out.npz"
        # -P: the current folder is not put first on the worker's module path (a ufbx.py or numpy.py
        # beside a downloaded model ran when it was opened there); this skelanim's folder is
        # put first instead, so the worker is the same skelanim however it was found
        cmd = [sys.executable, "-P", "-m", "skelanim.offline._fbx_worker", mode, os.fspath(path), os.fspath(out),
               *map(str, extra)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(Path(__file__).resolve().parents[2])] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
        env[MEMORY_ENV] = str(_memory_env(path))
        env.setdefault("OPENBLAS_NUM_THREADS", "1")     # one BLAS buffer, made before the cap (the work is small)
        r = _run_saying(cmd, env, timeout, path)
        if r.returncode != 0 or not out.exists():
            msg = (r.stderr or "").strip().splitlines()
            tail = msg[-1] if msg else ""
            if r.returncode < 0:
                raise ImporterError(f"the FBX parser crashed (signal {-r.returncode}); the file may be corrupt", path)
            if tail.startswith("ERROR:"):
                raise ImporterError(tail[6:].strip(), path)
            if "memory allocation" in tail.lower() or "out of memory" in tail.lower():
                from ._fbx_scene import out_of_memory
                raise ImporterError(out_of_memory(env[MEMORY_ENV]), path)
            raise ImporterError(f"the FBX parser failed (exit {r.returncode}): {tail}", path)
        with np.load(out, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


SAY_AFTER_S = 1.5       # a worker still running by then is said (ozz's cubic curves: ~4 s)


def _run_saying(cmd, env, timeout, path):
    """subprocess.run of the worker, saying on stderr what it does once it has taken SAY_AFTER_S
    (a big FBX's curves are evaluated and resampled for seconds, and nothing was said)."""
    import time
    from ..console import say
    t0 = time.perf_counter()
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) as p:
        try:
            try:
                out, err = p.communicate(timeout=min(SAY_AFTER_S, timeout))
            except subprocess.TimeoutExpired:
                say(f"skelanim: reading {Path(path).name}: ufbx evaluates its curves in a child process, and "
                    f"skelanim keeps the keys they need (a few seconds for a large file)")
                out, err = p.communicate(timeout=max(timeout - (time.perf_counter() - t0), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise ImporterError(f"the FBX parser did not finish within {timeout} s", path) from None
        return subprocess.CompletedProcess(cmd, p.returncode, out, err)


METHODS = {0: "linear", 1: "linear", 2: "dual_quaternion", 3: "blended"}   # ufbx skinning_method


def load_fbx(path, fps=None, tolerance=TOLERANCE) -> Asset:
    """Import an FBX file (see the module docstring). ``fps`` is kept as the clips' nominal rate
    (the keys are the file's own); ``tolerance`` is the resampling bound in units of the skeleton's
    size (joint positions) and of unit axes / weights."""
    z = run_worker("import", path, [tolerance])
    info = json.loads(str(z["info"]))
    J = len(info["names"])
    sk, order = Skeleton.build(info["names"], z["parents"], z["rest_t"], z["rest_r"], z["rest_s"],
                               inverse_bind=z["inverse_bind"], path=path, inherit_mode=z["inherit_mode"])
    new = np.empty(J, np.int64)
    new[order] = np.arange(J)
    src = z["ufbx_inherit_source"][order]
    ours = np.where(sk.inherit_source >= 0, order[np.maximum(sk.inherit_source, 0)], -1)
    if not np.array_equal(np.where(src >= 0, src, -1), ours):
        import warnings
        warnings.warn(f"{path}: ufbx's scale inheritance chain (inherit_scale_node) differs from skelanim's; "
                      "poses may differ from ufbx's", stacklevel=2)
    meshes, skins = [], []
    images = {}
    for k, m in enumerate(info["meshes"]):
        morph = z.get(f"mesh{k}_morph")
        ti = m.get("texture")
        if ti is not None and ti not in images:
            images[ti] = _texture(path, info["textures"][ti], z.get(f"tex{ti}"))
        img = images.get(ti)
        mesh = Mesh(m["name"], z[f"mesh{k}_p"], z[f"mesh{k}_tri"], z.get(f"mesh{k}_n"),
                    z.get(f"mesh{k}_uv") if img is not None else None, group=m.get("group", m["name"]),
                    morph_targets=morph,
                    morph_names=tuple(m["morph_names"]) if morph is not None else (),
                    morph_defaults=z.get(f"mesh{k}_morph_default"),
                    color=m.get("texture_color", m.get("color")) if img is not None else m.get("color"),
                    vertex_colors=z.get(f"mesh{k}_vcol"), texture=img)
        meshes.append(mesh)
        jj = new[z[f"mesh{k}_joints"]]
        method = METHODS.get(m["method"], "linear")
        skins.append(Skin(m["name"], *top_k_influences(jj, z[f"mesh{k}_weights"], 4), method=method,
                          dq_weights=np.clip(z[f"mesh{k}_dq"], 0, 1) if method == "blended" else None))
    clips = []
    for k, c in enumerate(info["clips"]):
        T, R, S = z[f"clip{k}_t"], z[f"clip{k}_r"], z[f"clip{k}_s"]
        W = z.get(f"clip{k}_w")
        if not (np.isfinite(T).all() and np.isfinite(R).all() and np.isfinite(S).all()
                and (W is None or np.isfinite(W).all())):
            raise ImporterError(f"anim stack {c['name']!r} evaluates to NaN or inf", path)
        clip = Clip(c["name"], c["fps"], T[:, order], R[:, order], S[:, order], times=z[f"clip{k}_times"],
                    morph_weights=W)
        clips.append(clip if not fps else resample_clip(clip, float(fps)))
    tracks = user_tracks(z, info, path)
    meta = {"format": "fbx", "unit_cm": info["unit_meters"] * 100.0, "fps": info["scene_fps"], "axes": info["axes"],
            "source_influences": info.get("max_influences", 0),
            "scale_compensated": [sk.names[k] for k in np.nonzero(sk.inherit_mode == 1)[0]],
            "componentwise_scale": [sk.names[k] for k in np.nonzero(sk.inherit_mode == 2)[0]],
            "clip_starts": [c["start"] for c in info["clips"]],
            "length_scale": length_scale(sk, [m.positions for m in meshes]),
            "resampling": {"tolerance": tolerance,
                           "clips": {c["name"]: {"keys": c["keys"], "curve_keys": c["curve_keys"],
                                                 "max_error": c["max_error"],
                                                 **({"user_curves": c["user_curves"]} if c.get("user_curves") else {})}
                                     for c in info["clips"]}}}
    return Asset(sk, clips, meshes, skins, source=str(path), meta=meta, tracks=tracks)


def user_tracks(z, info, path):
    """{clip name: ClipTracks} of the float curves the worker read from animated user-defined
    properties (``<node>.<property>``, see ``_fbx_worker.user_curves``). ufbx exposes no take markers
    or timeline events, so FBX clips import no events."""
    from ..tracks import ClipTracks
    from ..errors import DataError
    out = {}
    for k, c in enumerate(info["clips"]):
        curves = c.get("user_curves") or []
        if not curves:
            continue
        tr = ClipTracks(c["name"])
        for i, uc in enumerate(curves):
            try:
                tr.set_curve(uc["name"], z[f"clip{k}_ucurve{i}_t"], z[f"clip{k}_ucurve{i}_v"])
            except DataError as e:
                raise ImporterError(f"anim stack {c['name']!r}: {e}", path) from None
        out[c["name"]] = tr
    return out


def _texture(path, entry, content):
    """Pixels (H, W, 4) uint8 of an FBX texture: the image embedded in the file, else the file it
    names inside the asset's folder (see :func:`skelanim.offline.textures.find_texture_file`);
    None, with a warning, when neither can be read."""
    import warnings
    from ..files import read_input
    from ..errors import SkelanimError
    from .gltf_checks import allowed_dirs
    from .textures import MAX_TEXTURE_BYTES, decode_image, find_texture_file
    label = entry.get("name") or "texture"
    data, where = None, "embedded"
    if content is not None and len(content):
        data = content.tobytes()
    else:
        f, why = find_texture_file([entry.get("relative"), entry.get("filename"), entry.get("absolute")],
                                   Path(path).parent, allowed_dirs())
        if f is None:
            warnings.warn(f"{path}: texture {label!r} not loaded: {why}", stacklevel=3)
            return None
        where = f.name
        try:
            data = read_input(f, MAX_TEXTURE_BYTES, expected="texture file")
        except SkelanimError as e:
            warnings.warn(f"{path}: texture {label!r} not loaded: {f.name}: {e.problem}", stacklevel=3)
            return None
    try:
        return decode_image(data)
    except Exception as e:          # a broken image only costs the texture
        warnings.warn(f"{path}: texture {label!r} ({where}) not loaded: not a readable image "
                      f"({type(e).__name__})", stacklevel=3)
        return None


def reference_evaluate(path, stack_index, times):
    """ufbx's own evaluation (for tests), at absolute scene times: ``world`` (n, nodes, 4, 4) of every
    node, ``names`` (nodes,) the node names the importer gives joints, ``skinned<k>`` (n, V, 3)
    the deformed control points (skinning, blend shapes) of the importer's mesh k, ``mesh_names``,
    and ``corner_cp<k>`` (T, 3) the control point of each triangle corner (faces fanned from their
    first corner, the importer's triangle order)."""
    z = run_worker("reference", path, [stack_index, ",".join(repr(float(t)) for t in times)])
    return z


def reference_joints(path, stack_index, times):
    """ufbx's own evaluation of every node at absolute scene times, without skinning (faster than
    :func:`reference_evaluate`; for tests and tools): ``world`` (n, nodes, 4, 4), ``local_t`` (n,
    nodes, 3), ``local_r`` (n, nodes, 4) x, y, z, w, ``local_s`` (n, nodes, 3), ``names`` (nodes,)."""
    return run_worker("joints", path, [stack_index, ",".join(repr(float(t)) for t in times)])
