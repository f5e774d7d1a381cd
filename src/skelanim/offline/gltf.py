"""glTF 2.0 importer (.gltf with embedded or external buffers, .glb), faithful to the file's timing.

The skeleton is every node that matters to motion: the joints of every skin, every node an
animation moves, every node that carries an unskinned mesh, and all their ancestors (so world
matrices are scene-space, as glTF skinning defines them). Node ``matrix`` or TRS.

- **Skins.** Each skinned primitive is bound to its own skin's joints (JOINTS_n index that
  skin's ``joints``), with that skin's inverse bind matrices. A joint listed by two skins with
  different inverse binds gets, for the second skin, a helper joint: a child with an identity
  local transform (so the same world matrix) holding that skin's inverse bind; the second skin's
  vertices use it. Skinning is exactly ``sum_i w_i * World(joint_i) * IBM_i``.
- **Unskinned meshes** (a robot arm, a door, a prop) are bound rigidly to their node: one
  influence of weight 1; their vertices are stored in that node's bind space.
- **Clips** keep the source timing: one key row per distinct key time of any channel (shifted so
  the clip starts at 0 at its earliest key; a channel holds its first value before its first key
  and its last after its last), each channel evaluated exactly there; a row is doubled where a
  channel steps. LINEAR and STEP are exact at every time; CUBICSPLINE gets keys placed greedily
  between those rows until lerp / slerp follows the curves within 1e-4 of the length scale in world
  space, the FBX importer's rule (see :mod:`.gltf_curves` and docs/fidelity.md). A clip whose
  rows are uniform keeps the uniform fast path (``times=None``).
- **Morph targets**: POSITION / NORMAL deltas (sparse too), default weights (node, then mesh),
  ``extras.targetNames``, and animated ``weights`` channels into ``Clip.morph_weights``.
- **Extensions**: KHR_draco_mesh_compression (DracoPy), KHR_mesh_quantization,
  KHR_texture_transform (``Mesh.uvs`` = the base colour texture's UV set, transformed),
  EXT_meshopt_compression (gltfpack ``-c``; :mod:`.gltf_meshopt`); any other *required* extension
  is refused.
A file without animations is a static asset (no clips: commands use the rest pose).

``asset.meta`` keeps the links to the source: ``clip_starts`` (source time of each clip's 0),
``clip_animations`` (its glTF animation index), ``source_nodes`` (glTF node of each joint; a helper
joint names its joint's node) and ``source_meshes`` ([node, mesh, primitive] of each Mesh).

Its parts: :mod:`.gltf_document` (the checked file, accessors, Draco), :mod:`.gltf_hierarchy`
(the node forest), :mod:`.gltf_meshes` (primitives, materials), :mod:`.gltf_channels` (animation
channels), :mod:`.gltf_sampling` (evaluating them), :mod:`.gltf_curves` (keys for CUBICSPLINE), :mod:`.gltf_tracks`
(events and user curves); :func:`load_gltf` puts them together.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..asset import Asset, Mesh, Skin, top_k_influences
from ..clip import Clip
from ..math import trs_to_mat, invert_affine
from ..resample import resample_times, uniform_on
from ..skeleton import Skeleton
# the importer's parts, one idea each; their names stay importable from here
from .gltf_channels import _TRS, _WIDTH, _channels, _nominal_rate  # noqa: F401
from .gltf_curves import CURVE_TOLERANCE, curve_rows
from .gltf_document import GltfDocument
from .gltf_hierarchy import (_hierarchy, _node_trs, _targets_and_ancestors, _topo, _unique_names,
                             _with_ancestors)
from .gltf_meshes import _base_color_uv, _image, _material, _triangles  # noqa: F401
from .gltf_sampling import clip_rows, evaluate, uniform_rate
from .gltf_tracks import read_tracks

__all__ = ["load_gltf", "CURVE_TOLERANCE"]


def load_gltf(path, fps=None) -> Asset:
    """Import a .gltf / .glb file into an :class:`~skelanim.asset.Asset` (see the module doc).

    ``fps`` (optional) resamples every clip onto a uniform grid of that rate instead of keeping
    the source's key times. Units: metres (``meta['unit_cm'] = 100``), Y up; meshes carry their
    display material (base colour factor and texture, COLOR_0).
    """
    d = GltfDocument(path)
    nodes = d.items("nodes")
    if not all(isinstance(n, dict) for n in nodes):
        raise d.fail("'nodes' holds a non-object")
    parent = _hierarchy(d, nodes)
    skins = d.items("skins")
    anims = d.items("animations")

    # ---------------------------------------------------------------- which nodes are joints
    seeds = set()
    skin_joints = []
    for si, s in enumerate(skins):
        js = s.get("joints") or []
        if not js:
            raise d.fail(f"skin {si} has no joints")
        for j in js:
            if not isinstance(j, int) or not 0 <= j < len(nodes):
                raise d.fail(f"skin {si} lists joint node {j!r}, out of range")
        if len(set(js)) != len(js):
            raise d.fail(f"skin {si} lists a joint node twice")
        skin_joints.append(list(js))
        seeds.update(js)
    for ai, an in enumerate(anims):
        for ch in an.get("channels") or []:
            tg = ch.get("target") or {}
            n = tg.get("node")
            if tg.get("path") in _TRS and isinstance(n, int) and 0 <= n < len(nodes):
                seeds.add(n)
    mesh_nodes = [i for i, n in enumerate(nodes) if n.get("mesh") is not None]
    for i in mesh_nodes:
        if nodes[i].get("skin") is None:
            seeds.add(i)                            # rigidly bound to its node
    if not seeds:
        raise d.fail("has nothing to import: no skin, no mesh and no animated node")
    sel = _with_ancestors(d, parent, seeds)
    pos = {n: i for i, n in enumerate(sel)}
    trs = []
    for n in sel:
        try:
            trs.append(_node_trs(nodes[n]))
        except ValueError as e:
            raise d.fail(f"node {n}: {e}") from None
    rest_t = np.array([x[0] for x in trs]); rest_r = np.array([x[1] for x in trs]); rest_s = np.array([x[2] for x in trs])
    par = [pos[int(parent[n])] if parent[n] >= 0 else -1 for n in sel]
    local = trs_to_mat(rest_t, rest_r, rest_s)
    world = np.empty_like(local)
    for i in _topo(par):
        world[i] = local[i] if par[i] < 0 else world[par[i]] @ local[i]
    ibm = list(invert_affine(world))               # rest-pose binds for nodes no skin lists
    raw_names = [(nodes[n].get("name") or f"node_{n}", n) for n in sel]
    src_nodes = list(sel)
    owner = {}
    skin_slot = []                                  # per skin: skin joint k -> pre-build joint index
    for si, js in enumerate(skin_joints):
        s = skins[si]
        if s.get("inverseBindMatrices") is not None:
            m = d.floats(s["inverseBindMatrices"], f"skin {si} inverse bind matrices")
            if m.shape[1] != 16 or len(m) != len(js):
                raise d.fail(f"skin {si} has {len(js)} joints but {len(m)} inverse bind matrices")
            m = m.reshape(-1, 4, 4).transpose(0, 2, 1)
        else:
            m = np.broadcast_to(np.eye(4), (len(js), 4, 4))   # spec: identity when undefined
        slots = []
        for k, j in enumerate(js):
            i = pos[j]
            if i not in owner:
                owner[i] = si
                ibm[i] = m[k]
                slots.append(i)
            elif np.allclose(ibm[i], m[k], rtol=1e-6, atol=1e-6 * max(1.0, float(np.abs(m[k]).max()))):
                slots.append(i)
            else:                                   # another skin binds this joint differently
                raw_names.append((f"{raw_names[i][0]}@skin{si}", j))
                par.append(i)
                rest_t = np.vstack([rest_t, [0, 0, 0]]); rest_r = np.vstack([rest_r, [0, 0, 0, 1]])
                rest_s = np.vstack([rest_s, [1, 1, 1]])
                ibm.append(m[k])
                src_nodes.append(j)
                slots.append(len(par) - 1)
        skin_slot.append(np.array(slots, np.int64))
    names = _unique_names(raw_names)
    sk, order = Skeleton.build(names, par, rest_t, rest_r, rest_s, inverse_bind=np.array(ibm), path=path)
    J = sk.num_joints
    new_of = np.empty(J, np.int64)
    new_of[order] = np.arange(J)
    node_joint = {n: int(new_of[pos[n]]) for n in sel}
    skin_to_new = [new_of[s] for s in skin_slot]
    bind64 = invert_affine(sk.inverse_bind.astype(np.float64))

    # ---------------------------------------------------------------- meshes
    meshes, skinned, src_meshes = [], [], []
    node_cols = {}                                 # node -> [(first morph column, count)]
    ncols = 0
    skipped_modes = set()
    for ni in mesh_nodes:
        n = nodes[ni]
        mi = n["mesh"]
        gm = d.get("meshes", mi, "mesh")
        mname = gm.get("name") or f"mesh_{mi}"
        prims = gm.get("primitives") or []
        ntargets = {len(p.get("targets") or []) for p in prims}
        if len(ntargets) > 1:
            raise d.fail(f"mesh {mname!r}: its primitives have different numbers of morph targets {sorted(ntargets)}")
        M = ntargets.pop() if ntargets else 0
        defaults = n.get("weights", gm.get("weights"))
        if M and defaults is not None and len(defaults) != M:
            raise d.fail(f"mesh {mname!r}: {len(defaults)} default weights for {M} morph targets")
        tnames = (gm.get("extras") or {}).get("targetNames") if isinstance(gm.get("extras"), dict) else None
        if not (isinstance(tnames, list) and len(tnames) == M):
            tnames = [f"target_{k}" for k in range(M)]
        si = n.get("skin")
        if si is not None and not (isinstance(si, int) and 0 <= si < len(skins)):
            raise d.fail(f"node {ni} uses skin {si!r}, which does not exist")
        for pi, prim in enumerate(prims):
            where = f"mesh {mname!r} primitive {pi}"
            at = prim.get("attributes") or {}
            mode = prim.get("mode", 4)
            if mode not in (4, 5, 6):
                skipped_modes.add(mode)
                continue
            ext = (prim.get("extensions") or {}).get("KHR_draco_mesh_compression")
            if ext is not None:
                dattrs, tris = d.draco(mi, pi, prim)

                def attr(name, _da=dattrs, _at=at, _nv=len(dattrs["POSITION"])):
                    if name in _da:
                        return np.asarray(_da[name])
                    if _at.get(name) is None:
                        return None
                    v = d.accessor(_at[name])
                    if len(v) != _nv:
                        raise d.fail(f"{where}: attribute {name} has {len(v)} elements, its Draco data {_nv} vertices")
                    return v
                P = attr("POSITION")
            else:
                if at.get("POSITION") is None:
                    continue

                def attr(name, _at=at):
                    return None if _at.get(name) is None else d.accessor(_at[name])
                P = attr("POSITION")
                V = len(P)
                idx = (d.accessor(prim["indices"])[:, 0].astype(np.int64) if prim.get("indices") is not None
                       else np.arange(V, dtype=np.int64))
                tris = _triangles(d, mode, idx, where)
            P = np.asarray(P, np.float64)
            V = len(P)
            if P.shape[1] != 3 or not np.isfinite(P).all():
                raise d.fail(f"{where}: POSITION is not finite VEC3 data")
            if tris.size and (tris.min() < 0 or tris.max() >= V):
                raise d.fail(f"{where}: index {int(tris.max())} out of range for {V} vertices")
            N = attr("NORMAL")
            uv_set, uv_xform = _base_color_uv(d, prim)
            UV = attr(f"TEXCOORD_{uv_set}")
            if UV is not None and uv_xform is not None:
                UV = np.asarray(UV, np.float64) @ uv_xform[:, :2].T + uv_xform[:, 2]
            for nm, a in (("NORMAL", N), ("TEXCOORD_0", UV)):
                if a is not None and len(a) != V:
                    raise d.fail(f"{where}: {nm} has {len(a)} elements for {V} vertices")
            dP = dN = None
            if M:
                dP = np.zeros((M, V, 3)); dN = None
                for k, tg in enumerate(prim.get("targets") or []):
                    for key in ("POSITION", "NORMAL"):
                        if tg.get(key) is None:
                            continue
                        v = d.floats(tg[key], f"{where} morph target {k} {key}")
                        if v.shape != (V, 3):
                            raise d.fail(f"{where}: morph target {k} {key} has {v.shape[0]} elements for {V} vertices")
                        if key == "POSITION":
                            dP[k] = v
                        else:
                            if dN is None:
                                dN = np.zeros((M, V, 3))
                            dN[k] = v
            jsets, wsets = [], []
            for k in range(8):
                ja, wa = attr(f"JOINTS_{k}"), attr(f"WEIGHTS_{k}")
                if ja is None or wa is None:
                    break
                jsets.append(np.asarray(ja).astype(np.int64))
                wsets.append(np.asarray(wa, np.float64))
            name = mname if len(prims) == 1 else f"{mname}/{pi}"
            base, k = name, 1
            while any(m.name == name for m in meshes):
                name = f"{base}#{k}"; k += 1
            if si is not None and jsets:
                js = skin_joints[si]
                jj, ww = np.concatenate(jsets, 1), np.concatenate(wsets, 1)
                if len(jj) != V or len(ww) != V:
                    raise d.fail(f"{where}: JOINTS / WEIGHTS have {len(jj)} / {len(ww)} elements for {V} vertices")
                if (jj < 0).any() or (jj >= len(js)).any():
                    bad = jj[(jj < 0) | (jj >= len(js))][0]
                    raise d.fail(f"mesh {mname!r}: joint index {int(bad)} out of range for {len(js)} skin joints")
                neg = ww < -1e-6             # glTF 2.0 3.7.3.3: weights MUST be non-negative (rounding: 0)
                if neg.any():
                    raise d.fail(f"mesh {mname!r}: skin weight {float(ww[neg][0]):g} is negative "
                                 f"(vertex {int(np.nonzero(neg.any(1))[0][0])}); glTF weights must be >= 0")
                unbound = int((ww.sum(1) <= 0).sum())
                if unbound:                  # (they MUST sum to 1: renormalized; all-zero cannot be)
                    import warnings
                    warnings.warn(f"{d.path}: mesh {mname!r}: {unbound} of {V} vertices have all skin weights 0; "
                                  f"bound to their first listed joint", stacklevel=2)
                jn, wn = top_k_influences(skin_to_new[si][jj], ww, 4)
                Pm, Nm = P, N
            else:                                   # rigid: one influence on the node, in its bind space
                j = node_joint[ni]
                B = bind64[j]
                L = B[:3, :3]
                Lit = np.linalg.inv(L).T
                Pm = P @ L.T + B[:3, 3]
                Nm = None if N is None else np.asarray(N, np.float64) @ Lit.T
                if Nm is not None:
                    Nm /= np.maximum(np.linalg.norm(Nm, axis=1, keepdims=True), 1e-30)
                if dP is not None:
                    dP = dP @ L.T
                if dN is not None:
                    dN = dN @ Lit.T
                jn = np.zeros((V, 4), np.uint16); jn[:, 0] = j
                wn = np.zeros((V, 4), np.float32); wn[:, 0] = 1
            if M:
                node_cols.setdefault(ni, []).append((ncols, M))
                ncols += M
            meshes.append(Mesh(name, Pm, tris, Nm, UV, group=f"{mname}#{ni}", morph_targets=dP, morph_normals=dN,
                               **_material(d, prim, attr("COLOR_0"), V),
                               morph_names=tuple(str(x) for x in tnames) if M else (),
                               morph_defaults=(np.asarray(defaults, np.float64) if defaults is not None else None) if M else None))
            skinned.append(Skin(name, jn, wn))
            src_meshes.append([ni, mi, pi])
    if skipped_modes:
        warnings.warn(f"{d.path}: primitives with mode {sorted(skipped_modes)} (points / lines) are not imported",
                      stacklevel=2)

    # ---------------------------------------------------------------- clips
    asset_defaults = np.concatenate([m.morph_defaults for m in meshes] + [np.zeros(0, np.float32)]).astype(np.float64)
    clips, starts, clip_anims, names_used = [], [], [], set()
    tracks = {}
    resampling = {}         # clip name -> how its keys relate to the file's (meta["resampling"])
    for ai, an in enumerate(anims):
        label = an.get("name") or f"animation_{ai}"
        chans = _channels(d, an, label, node_joint, node_cols)
        if not chans:
            continue
        times, vals = clip_rows(chans)
        report = {"curve_keys": int(len(times)), "max_error": 0.0, "method": "exact"}
        if fps is None and any(c.interpolation == "CUBICSPLINE" and len(c.times) > 1 for c in chans):
            times, vals, worst = curve_rows(sk, meshes, chans, node_cols, asset_defaults, times, vals)
            report.update(max_error=float(worst), method="cubic")
            if worst > CURVE_TOLERANCE:
                warnings.warn(f"{d.path}: clip {label!r}: CUBICSPLINE curves are followed within {worst:.2g} "
                              f"of the length scale, not {CURVE_TOLERANCE:g} (intervals too short to split)",
                              stacklevel=2)
        t0 = float(times[0])
        if fps is not None:
            rate = float(fps)
            if not np.isfinite(rate) or rate <= 0:
                raise d.fail(f"frame rate {fps!r} is not a positive number")
            # the same keys as every importer's --fps (skelanim.resample): every 1/fps, and a last
            # key at the clip's end (a shorter last interval, explicit key times) when it is off the grid
            local = resample_times(float(times[-1] - t0), rate, bytes_per_frame=2 * 32 * len(chans))
            vals = [evaluate(c, t0 + local) for c in chans]
            key_times = None if uniform_on(local, rate) else local
            report.update(max_error=None, method="fps")       # the source's values at the grid only
        else:
            local_t = times - t0
            rate = uniform_rate(local_t, t0)
            if rate is not None:
                key_times = None
            else:
                key_times = local_t
                # the nominal rate skelanim's export writes (extras.fps), else one estimated from the keys
                given = (an.get("extras") or {}).get("fps") if isinstance(an.get("extras"), dict) else None
                ok = isinstance(given, (int, float)) and not isinstance(given, bool) and np.isfinite(given) and given > 0
                rate = float(given) if ok else _nominal_rate(local_t)
        F = len(vals[0])
        T = np.broadcast_to(sk.rest_translations, (F, J, 3)).copy()
        R = np.broadcast_to(sk.rest_rotations, (F, J, 4)).copy()
        S = np.broadcast_to(sk.rest_scales, (F, J, 3)).copy()
        W = None
        for c, v in zip(chans, vals):
            kind, j = c.target
            if kind == "weights":
                if W is None:
                    W = np.broadcast_to(asset_defaults, (F, ncols)).copy()
                for c0, m in node_cols[j]:
                    W[:, c0:c0 + m] = v
            else:
                {"translation": T, "rotation": R, "scale": S}[kind][:, j] = v
        name, k = label, 1
        while name in names_used:
            name = f"{label}#{k}"; k += 1
        names_used.add(name)
        clips.append(Clip(name, rate, T, R, S, times=key_times, morph_weights=W))
        resampling[name] = {"keys": int(F), **report}
        tr = read_tracks(d, ai, label, name, t0, clips[-1].duration, _targets_and_ancestors(an, nodes, parent))
        if tr is not None:
            tracks[name] = tr
        starts.append(t0)
        clip_anims.append(ai)
    meta = {"format": "gltf", "unit_cm": 100.0, "up": "Y",
            "source_influences": int(max((len(s.weights[0]) for s in skinned if len(s.weights)), default=0)),
            "clip_starts": starts, "clip_animations": clip_anims, "source_nodes": [int(src_nodes[o]) for o in order],
            "source_meshes": src_meshes,
            # per clip: its key rows, the file's own key rows (every channel's, steps doubled), and the
            # largest deviation from the file's curves in world space, in units of the length scale:
            # 0 for LINEAR / STEP (the file's keys, exact), measured for CUBICSPLINE (within tolerance),
            # None with --fps (the file's values at the grid; between them the runtime's lerp / slerp)
            "resampling": {"tolerance": CURVE_TOLERANCE, "clips": resampling}}
    return Asset(sk, clips, meshes, skinned, source=str(path), meta=meta, tracks=tracks)
