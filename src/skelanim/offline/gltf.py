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
  channel steps. LINEAR and STEP are exact at every time; CUBICSPLINE is resampled adaptively to
  within 1e-5 of the skeleton size (see :mod:`.gltf_sampling` and docs/fidelity.md). A clip whose
  rows are uniform keeps the uniform fast path (``times=None``).
- **Morph targets**: POSITION / NORMAL deltas (sparse too), default weights (node, then mesh),
  ``extras.targetNames``, and animated ``weights`` channels into ``Clip.morph_weights``.
- **Extensions**: KHR_draco_mesh_compression (DracoPy), KHR_mesh_quantization,
  KHR_texture_transform (``Mesh.uvs`` = the base colour texture's UV set, transformed); any other
  *required* extension is refused.
A file without animations is a static asset (no clips: commands use the rest pose).

``asset.meta`` keeps the links to the source: ``clip_starts`` (source time of each clip's 0),
``clip_animations`` (its glTF animation index), ``source_nodes`` (glTF node of each joint; a helper
joint names its joint's node) and ``source_meshes`` ([node, mesh, primitive] of each Mesh).
"""
from __future__ import annotations

import warnings

import numpy as np

from ..asset import Asset, Mesh, Skin, top_k_influences
from ..clip import Clip
from ..math import mat_to_trs, qnormalize, trs_to_mat, invert_affine
from ..errors import HierarchyError
from ..resample import resample_times
from ..skeleton import Skeleton
from .gltf_document import GltfDocument
from .gltf_sampling import Channel, clip_rows, evaluate, uniform_rate
from .gltf_tracks import read_tracks

__all__ = ["load_gltf", "CURVE_TOLERANCE"]

# CUBICSPLINE curves are resampled until the reconstruction is within this fraction of the
# skeleton's size (joint positions, by a conservative local bound per channel)
CURVE_TOLERANCE = 1e-5
_TRS = ("translation", "rotation", "scale")
_WIDTH = {"translation": 3, "rotation": 4, "scale": 3}


def _node_trs(n):
    m = n.get("matrix")
    if m is not None and len(m) == 16:
        return mat_to_trs(np.array(m, np.float64).reshape(4, 4).T)
    t = np.array(n.get("translation", [0, 0, 0]), np.float64)
    r = np.array(n.get("rotation", [0, 0, 0, 1]), np.float64)
    s = np.array(n.get("scale", [1, 1, 1]), np.float64)
    if t.shape != (3,) or r.shape != (4,) or s.shape != (3,):
        raise ValueError("translation / rotation / scale have the wrong length")
    if not np.isfinite(np.concatenate([t, r, s])).all() or np.linalg.norm(r) < 1e-12:
        raise ValueError("translation / rotation / scale are not finite (or a zero rotation)")
    return t, qnormalize(r), s


def _hierarchy(d, nodes):
    parent = np.full(len(nodes), -1, np.int64)
    for i, n in enumerate(nodes):
        for c in n.get("children") or []:
            if not isinstance(c, int) or not 0 <= c < len(nodes):
                raise d.fail(f"node {i} has child {c!r}, out of range")
            if parent[c] >= 0:
                raise d.fail(f"node {c} has two parents")
            parent[c] = i
    return parent


def _with_ancestors(d, parent, seeds):
    used = set()
    for j in seeds:
        k, guard = j, 0
        while k >= 0 and k not in used:
            used.add(k)
            k = int(parent[k])
            guard += 1
            if guard > len(parent):
                raise d.fail("node hierarchy has a cycle")
    return sorted(used)


def _unique_names(raw):
    names, seen = [], set()
    for nm, key in raw:
        if nm in seen:
            nm = f"{nm}_{key}"
        k = 1
        base = nm
        while nm in seen:
            nm = f"{base}#{k}"; k += 1
        seen.add(nm)
        names.append(nm)
    return names


def _triangles(d, mode, idx, where):
    if mode == 4:
        if len(idx) % 3:
            raise d.fail(f"{where}: {len(idx)} indices is not a multiple of 3")
        return idx.reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), np.int64)
    k = np.arange(len(idx) - 2)
    if mode == 5:    # strip: (i, i+1, i+2), every second one flipped to keep the winding
        even = k % 2 == 0
        t = np.stack([idx[k], np.where(even, idx[k + 1], idx[k + 2]), np.where(even, idx[k + 2], idx[k + 1])], 1)
    else:            # fan: (0, i+1, i+2)
        t = np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], 1)
    return t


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
    tols = _CurveTolerances(sk, meshes, node_cols, bind64)
    clips, starts, clip_anims, names_used = [], [], [], set()
    tracks = {}
    for ai, an in enumerate(anims):
        label = an.get("name") or f"animation_{ai}"
        chans = _channels(d, an, label, node_joint, node_cols, tols)
        if not chans:
            continue
        times, vals, ok = clip_rows(chans)
        if not ok:
            warnings.warn(f"{d.path}: clip {label!r}: a CUBICSPLINE curve did not reach the tolerance "
                          f"{CURVE_TOLERANCE:g} of the skeleton size", stacklevel=2)
        t0 = float(times[0])
        if fps is not None:
            rate = float(fps)
            if not np.isfinite(rate) or rate <= 0:
                raise d.fail(f"frame rate {fps!r} is not a positive number")
            # the same grid as every importer's --fps (skelanim.resample): the last key is the last
            # grid time at or before the clip's end, never a held pose past it
            grid = t0 + resample_times(float(times[-1] - t0), rate)
            vals = [evaluate(c, grid) for c in chans]
            key_times = None
        else:
            local_t = times - t0
            rate = uniform_rate(local_t, t0)
            if rate is not None:
                key_times = None
            else:
                key_times = local_t
                rate = _nominal_rate(local_t)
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
        tr = read_tracks(d, ai, label, name, t0, clips[-1].duration, _targets_and_ancestors(an, nodes, parent))
        if tr is not None:
            tracks[name] = tr
        starts.append(t0)
        clip_anims.append(ai)
    meta = {"format": "gltf", "unit_cm": 100.0, "up": "Y",
            "source_influences": int(max((len(s.weights[0]) for s in skinned if len(s.weights)), default=0)),
            "clip_starts": starts, "clip_animations": clip_anims, "source_nodes": [int(src_nodes[o]) for o in order],
            "source_meshes": src_meshes}
    return Asset(sk, clips, meshes, skinned, source=str(path), meta=meta, tracks=tracks)


def _targets_and_ancestors(an, nodes, parent):
    """{node: name} of the nodes animation ``an`` targets and their ancestors (whose ``extras`` may
    hold the clip's events and curves, see :mod:`.gltf_tracks`)."""
    out = {}
    for ch in an.get("channels") or []:
        n = (ch.get("target") or {}).get("node") if isinstance(ch, dict) else None
        while isinstance(n, int) and 0 <= n < len(nodes) and n not in out:
            out[n] = nodes[n].get("name") or f"node_{n}"
            n = int(parent[n])
    return out


class _CurveTolerances:
    """Per-channel tolerances (value units) that keep joints within CURVE_TOLERANCE of the skeleton size.

    Translation error e moves the joint by e * (parent's world scale); rotation error a (radians)
    and scale error e move what hangs below the joint by about a * reach and e * reach, where reach
    is the farthest descendant joint (at least a tenth of the skeleton size, for skinned vertices
    around leaf joints). Morph weight error e moves vertices by e * |delta|.
    """

    def __init__(self, sk, meshes, node_cols, bind64):
        self.sk, self.meshes, self.node_cols, self.bind64 = sk, meshes, node_cols, bind64
        self._reach = None

    def _setup(self):
        sk = self.sk
        self.size = sk.height()
        w = self.bind64
        p = w[:, :3, 3]
        scale = np.linalg.norm(w[:, :3, :3], axis=-2).max(-1)
        par = sk.parents
        self.parent_scale = np.where(par >= 0, scale[np.maximum(par, 0)], 1.0)
        reach = np.zeros(sk.num_joints)
        for j in range(sk.num_joints - 1, 0, -1):    # children after parents: accumulate upwards
            q = par[j]
            if q >= 0:
                reach[q] = max(reach[q], reach[j] + float(np.linalg.norm(p[j] - p[q])))
        self._reach = np.maximum(reach, 0.1 * self.size)
        self.morph_span = [float(np.abs(m.morph_targets).max()) if m.num_morphs else 0.0 for m in self.meshes]
        self.diag = [m.bbox_diagonal() for m in self.meshes]

    def joint(self, j, path):
        if self._reach is None:
            self._setup()
        e = 0.5 * CURVE_TOLERANCE * self.size       # half each: errors of a chain's curves add up
        if path == "translation":
            return e / max(self.parent_scale[j], 1e-12)
        return e / self._reach[j]

    def weights(self, cols):
        if self._reach is None:
            self._setup()
        tol = np.inf
        by_col = np.concatenate([[0], np.cumsum([m.num_morphs for m in self.meshes])])
        for c0, _ in cols:
            mi = int(np.searchsorted(by_col, c0, side="right") - 1)
            span = self.morph_span[mi]
            if span > 0:
                tol = min(tol, CURVE_TOLERANCE * self.diag[mi] / span)
        return tol if np.isfinite(tol) else 1e-5


def _channels(d, an, label, node_joint, node_cols, tols):
    samplers = an.get("samplers") or []
    out = []
    for ci, ch in enumerate(an.get("channels") or []):
        tg = ch.get("target") or {}
        node, path = tg.get("node"), tg.get("path")
        if path in _TRS:
            if node not in node_joint:
                continue
            target = (path, node_joint[node])
            width = _WIDTH[path]
        elif path == "weights":
            if node not in node_cols:
                continue                              # a node without morph targets: nothing to drive
            width = sum(m for _, m in node_cols[node]) // len(node_cols[node])
            target = ("weights", node)
        else:
            continue                                  # e.g. KHR_animation_pointer targets
        where = f"animation {label!r} channel {ci}"
        si = ch.get("sampler")
        if not isinstance(si, int) or not 0 <= si < len(samplers):
            raise d.fail(f"{where}: sampler {si!r} does not exist")
        smp = samplers[si]
        interp = smp.get("interpolation", "LINEAR")
        if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
            raise d.fail(f"{where}: unknown interpolation {interp!r}")
        tk = d.floats(smp.get("input"), f"{where} key times")
        if tk.shape[1] != 1 or not len(tk):
            raise d.fail(f"{where}: key times must be a non-empty SCALAR accessor")
        tk = tk[:, 0]
        if (np.diff(tk) < 0).any():
            i = int(np.nonzero(np.diff(tk) < 0)[0][0])
            raise d.fail(f"{where}: key times decrease at key {i + 1} ({tk[i]:g} -> {tk[i + 1]:g} s)")
        vals = d.floats(smp.get("output"), f"{where} key values")
        n = len(tk)
        per = 3 if interp == "CUBICSPLINE" else 1
        if interp == "CUBICSPLINE" and n < 2:
            raise d.fail(f"{where}: a CUBICSPLINE sampler needs at least 2 keys, has {n}")
        if vals.size != n * per * width or (path != "weights" and vals.shape[1] != width):
            raise d.fail(f"{where}: {n} key times need {n * per} output values of {width} components "
                         f"({'in-tangent, value, out-tangent per key' if per == 3 else 'one per key'}), "
                         f"the output accessor has {vals.shape[0]} x {vals.shape[1]}")
        v = vals.reshape(n, per, width)
        rot = path == "rotation"
        key = v[:, 1] if per == 3 else v[:, 0]
        if rot:
            nrm = np.linalg.norm(key, axis=-1, keepdims=True)
            if (nrm < 1e-12).any():
                raise d.fail(f"{where}: a rotation key has zero length")
            if per == 1:
                key = key / nrm
        c = Channel(tk.copy(), np.ascontiguousarray(key), interp, rotation=rot, target=target)
        if per == 3:
            c.in_tangents, c.out_tangents = np.ascontiguousarray(v[:, 0]), np.ascontiguousarray(v[:, 2])
            c.tol = tols.weights(node_cols[node]) if path == "weights" else tols.joint(target[1], path)
        out.append(c)
    return out


def _base_color_uv(d, prim):
    """(UV set, 2x3 transform or None) the base colour texture of ``prim`` is sampled with.

    The set is the textureInfo's ``texCoord`` (default 0), overridden by its KHR_texture_transform
    ``texCoord``; the transform is that extension's ``offset * rotation * scale`` (spec README: UV
    (0, 0) is the image's top-left corner and a positive rotation turns the UVs counter-clockwise,
    i.e. u' = cos*u + sin*v, v' = -sin*u + cos*v before the offset).
    """
    mi = prim.get("material")
    mats = d.json.get("materials") or []
    if not isinstance(mi, int) or not 0 <= mi < len(mats) or not isinstance(mats[mi], dict):
        return 0, None
    info = (mats[mi].get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
    uv_set = info.get("texCoord", 0)
    tt = (info.get("extensions") or {}).get("KHR_texture_transform")
    if not isinstance(tt, dict):
        return (uv_set if isinstance(uv_set, int) else 0), None
    uv_set = tt.get("texCoord", uv_set)
    try:
        ox, oy = (float(x) for x in tt.get("offset", (0.0, 0.0)))
        sx, sy = (float(x) for x in tt.get("scale", (1.0, 1.0)))
        r = float(tt.get("rotation", 0.0))
    except (TypeError, ValueError):
        raise d.fail(f"material {mi}: KHR_texture_transform offset / scale / rotation are not numbers") from None
    c, sn = np.cos(r), np.sin(r)
    m = np.array([[c * sx, sn * sy, ox], [-sn * sx, c * sy, oy]])
    return (uv_set if isinstance(uv_set, int) else 0), m


def _nominal_rate(times):
    """A representative key rate for a non-uniform clip (its median key spacing, near-whole snapped)."""
    steps = np.diff(times)
    steps = steps[steps > 1e-6]
    if not len(steps):
        return 30.0
    rate = 1.0 / float(np.median(steps))
    return float(round(rate)) if abs(rate - round(rate)) < 0.05 * rate / 24 else rate


def _topo(par):
    order, done = [], set()
    for i in range(len(par)):
        chain = []
        k = i
        while k >= 0 and k not in done:
            chain.append(k)
            k = par[k]
            if len(chain) > len(par):
                raise HierarchyError("node hierarchy has a cycle")
        for c in reversed(chain):
            done.add(c)
            order.append(c)
    return order


def _material(d, prim, colors, V):
    """Display material of a primitive (glTF 2.0 §3.9): pbrMetallicRoughness.baseColorFactor (linear,
    kept as display sRGB values), baseColorTexture (an image in a buffer view, a data URI or a file
    next to the glTF) and COLOR_0 vertex colours (linear -> sRGB). Unreadable images are skipped."""
    out = {}
    if colors is not None:
        c = np.asarray(colors, np.float64)
        if c.ndim == 2 and c.shape[1] in (3, 4) and len(c) == V and np.isfinite(c).all():
            c = c.copy()
            c[:, :3] = np.clip(c[:, :3], 0, 1) ** (1 / 2.2)
            out["vertex_colors"] = c.astype(np.float32)
    mi = prim.get("material")
    mats = d.json.get("materials") or []
    if not isinstance(mi, int) or not isinstance(mats, list) or not 0 <= mi < len(mats) or not isinstance(mats[mi], dict):
        return out
    pbr = mats[mi].get("pbrMetallicRoughness") or {}
    f = pbr.get("baseColorFactor")
    if isinstance(f, list) and len(f) == 4:
        try:
            f = np.clip(np.asarray(f, np.float64), 0, 1)
            if np.isfinite(f).all():
                out["color"] = np.append(f[:3] ** (1 / 2.2), f[3]).astype(np.float32)
        except (TypeError, ValueError):
            pass
    ti = pbr.get("baseColorTexture")
    if isinstance(ti, dict) and ti.get("index") is not None and ti.get("texCoord", 0) == 0:
        img = _image(d, ti["index"])
        if img is not None:
            out["texture"] = img
    return out


def _image(d, tex_index):
    import base64
    from urllib.parse import unquote
    try:
        im = d.get("images", d.get("textures", tex_index, "texture").get("source"), "image")
        if im.get("bufferView") is not None:
            data, off, n, _ = d.view_bytes(im["bufferView"])
            data = data[off:off + n]
        elif str(im.get("uri", "")).startswith("data:"):
            data = base64.b64decode(im["uri"].split(",", 1)[1])
        elif im.get("uri"):
            data = (d.path.parent / unquote(im["uri"])).read_bytes()
        else:
            return None
        from .textures import decode_image
        return decode_image(data)
    except Exception as e:          # a missing or broken image only costs the texture
        warnings.warn(f"{d.path}: texture {tex_index} not loaded ({type(e).__name__}: {e})")
        return None
