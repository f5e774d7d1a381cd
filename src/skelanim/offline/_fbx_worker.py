"""Child-process side of the FBX importer (see fbx.py). Usage:

    python -m skelanim.offline._fbx_worker import PATH OUT.npz TOL
    python -m skelanim.offline._fbx_worker reference PATH OUT.npz STACK T1,T2,...

Prints ``ERROR: <problem>`` and exits 3 on a file it cannot use.

Everything is read from ufbx's own model of the scene: its local TRS (``evaluate_transform``: curves,
extrapolation, layers composed), its inheritance modes, its rest world matrices, its skin clusters and
blend channels. Clips are resampled adaptively against that evaluation (see ``resample``).
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

KEEP = []  # every ufbx wrapper we touch stays alive until os._exit
STEP_EPS = 1e-7          # seconds: the left limit of a key is read this far before it
MIN_SPAN = 1e-5          # seconds: intervals are not split below this
MAX_ROUNDS = 40
AXIS_REACH = 0.1         # joint axes are measured at this fraction of the length scale


def keep(x):
    KEEP.append(x)
    return x


def v3(v):
    return [v.x, v.y, v.z]


def mat(m):
    out = np.eye(4)
    for c, col in enumerate((m.c0, m.c1, m.c2, m.c3)):
        out[:3, c] = v3(col)
    return out


def fail(msg):
    print(f"ERROR: {msg}", file=sys.stderr, flush=True)
    os._exit(3)


def load(path):
    import ufbx
    try:
        return keep(ufbx.load_file(path))
    except Exception as e:  # ufbx.Error and friends
        fail(f"not a valid FBX file ({type(e).__name__}: {e})")


def node_names(nodes):
    """A unique name for every node (file order), shared by import and reference."""
    names, seen = [], set()
    for i, n in enumerate(nodes):
        nm = n.name or f"node_{i}"
        if nm in seen:
            nm = f"{nm}_{i}"
        seen.add(nm)
        names.append(nm)
    return names


class SceneInfo:
    """The scene's nodes, meshes, skins and which nodes become joints."""

    def __init__(self, scene):
        self.scene = scene
        self.nodes = keep(list(scene.nodes))
        for n in self.nodes:
            keep(n)
        self.ids = {n.element_id: i for i, n in enumerate(self.nodes)}
        self.parent = []
        for n in self.nodes:
            p = keep(n.parent)
            self.parent.append(-1 if p is None else self.ids[p.element_id])
        self.root = self.ids[keep(scene.root_node).element_id]
        self.names = node_names(self.nodes)
        self.stacks = keep(list(scene.anim_stacks))
        self.meshes = []          # (mesh index, mesh, instance node index, skin deformer or None)
        for mi, m in enumerate(keep(list(scene.meshes))):
            keep(m)
            sd = keep(list(m.skin_deformers))
            inst = keep(list(m.instances))
            for k, node in enumerate(inst):
                keep(node)
                if sd and k > 0:
                    continue  # a skinned mesh is deformed once, in world space
                self.meshes.append((mi, m, self.ids[node.element_id], keep(sd[0]) if sd else None))
        bones = {i for i, n in enumerate(self.nodes) if keep(n.bone) is not None}
        cluster_nodes = set()
        for c in keep(list(scene.skin_clusters)):
            b = keep(keep(c).bone_node)
            if b is not None:
                cluster_nodes.add(self.ids[b.element_id])
        wanted = bones | cluster_nodes
        rigged = bool(wanted)
        for mi, m, ni, sd in self.meshes:
            if sd is None or self.unweighted(m, sd).any():
                wanted.add(ni)      # plain meshes, and skinned meshes with unweighted vertices, ride their node
        if not rigged:
            wanted |= self.animated_nodes()
        sel = set()
        for i in wanted:
            k = i
            while k >= 0 and k not in sel and (k != self.root or k in cluster_nodes):
                sel.add(k)
                k = self.parent[k]
        self.sel = sorted(sel)
        self.pos = {n: k for k, n in enumerate(self.sel)}

    def animated_nodes(self):
        out = set()
        for st in self.stacks:
            for layer in keep(list(keep(keep(st).anim).layers)):
                for ap in keep(list(keep(layer).anim_props)):
                    el = keep(keep(ap).element)
                    if el is not None and el.element_id in self.ids:
                        out.add(self.ids[el.element_id])
        return out

    def unweighted(self, m, sd):
        V = int(m.num_vertices)
        w = np.zeros(V)
        for c in keep(list(sd.clusters)):
            vv = np.array(keep(keep(c).vertices), np.int64)
            ww = np.array(keep(c.weights), np.float64)
            if len(vv) and vv.max() >= V:
                fail(f"skin cluster {c.name!r} references vertex {int(vv.max())} of {V}")
            np.add.at(w, vv, np.abs(ww))
        return w <= 0


# ---------------------------------------------------------------------------------------- evaluation
def eval_locals(ufbx, anim, nodes, times):
    """ufbx's local TRS of ``nodes`` at ``times``: (n, J, 3), (n, J, 4), (n, J, 3) float64."""
    n, J = len(times), len(nodes)
    T = np.zeros((n, J, 3)); R = np.zeros((n, J, 4)); S = np.zeros((n, J, 3))
    for f, t in enumerate(times):
        for k, node in enumerate(nodes):
            tr = ufbx.evaluate_transform(anim, node, float(t))
            a, q, s = tr.translation, tr.rotation, tr.scale
            T[f, k] = (a.x, a.y, a.z)
            R[f, k] = (q.x, q.y, q.z, q.w)
            S[f, k] = (s.x, s.y, s.z)
    return T, R, S


def eval_morphs(ufbx, scene, anim, channel_keys, times):
    """Effective weight of every blend keyframe (in-between shapes included) at ``times``: (n, W)."""
    W = np.zeros((len(times), len(channel_keys)))
    if not channel_keys:
        return W
    for f, t in enumerate(times):
        ev = keep(ufbx.evaluate_scene(scene, anim, float(t)))
        chans = keep(list(ev.blend_channels))
        for col, (ci, ki) in enumerate(channel_keys):
            ks = keep(list(keep(chans[ci]).keyframes))
            W[f, col] = keep(ks[ki]).effective_weight
    return W


def curve_times(si, stack, t0, t1):
    """Key times of every curve in the stack's layers, and their repeats / mirrors where a curve
    extrapolates cyclically into [t0, t1]."""
    out = [t0, t1]
    for layer in keep(list(keep(stack.anim).layers)):
        for av in keep(list(keep(layer).anim_values)):
            for c in keep(keep(av).curves):
                if c is None:
                    continue
                keep(c)
                kt = np.array([k.time for k in keep(c.keyframes)], np.float64)
                if not len(kt):
                    continue
                out.extend(kt.tolist())
                span = kt[-1] - kt[0]
                cyclic = {int(keep(c.pre_extrapolation).mode), int(keep(c.post_extrapolation).mode)} & {1, 2, 4}
                if cyclic and span > 0:
                    lo = int(np.floor((t0 - kt[-1]) / span)) - 1
                    hi = int(np.ceil((t1 - kt[0]) / span)) + 1
                    if hi - lo <= 1000:
                        for r in range(lo, hi + 1):
                            out.extend((kt + r * span).tolist())
                            out.extend((kt[0] + r * span + (kt[-1] - kt)).tolist())
    t = np.unique(np.array(out))
    t = t[(t > t0 + 1e-9) & (t < t1 - 1e-9)]
    if len(t):
        t = t[np.r_[True, np.diff(t) > 1e-9]]
    return np.r_[t0, t, t1] if t1 > t0 else np.array([t0])


class Evaluator:
    """Local TRS (and morph weights) from ufbx, world matrices with skelanim's composition.
    Nodes the stack does not animate are evaluated once."""

    def __init__(self, ufbx, scene, anim, nodes, skeleton, order, channel_keys, size, animated, t0):
        self.u, self.scene, self.anim, self.nodes = ufbx, scene, anim, nodes
        self.sk, self.order, self.ck, self.size = skeleton, order, channel_keys, size
        self.live = np.array(sorted(animated), np.int64)
        self.rest = eval_locals(ufbx, anim, nodes, [t0])

    def __call__(self, times):
        n = len(times)
        T, R, S = (np.repeat(x, n, 0) for x in self.rest)
        if len(self.live):
            t, r, s = eval_locals(self.u, self.anim, [self.nodes[k] for k in self.live], times)
            T[:, self.live], R[:, self.live], S[:, self.live] = t, r, s
        return T, R, S, eval_morphs(self.u, self.scene, self.anim, self.ck, times)

    def world(self, T, R, S):
        from skelanim.runtime.local_to_world import inherit_to_world
        from skelanim.runtime import Pose
        o = self.order
        return inherit_to_world(self.sk, Pose(T[:, o], R[:, o], S[:, o]))

    def error(self, a, b):
        """Per sample, the largest deviation between two evaluations, in units of the length scale:
        joint world positions, and the world axes of each joint at AXIS_REACH of the length scale
        (the 3x3 part relative to its magnitude, times AXIS_REACH); morph weights as they are."""
        wa, wb = self.world(*a[:3]), self.world(*b[:3])
        ep = np.abs(wa[..., :3, 3] - wb[..., :3, 3]).max(axis=(1, 2), initial=0) / self.size
        m = np.maximum(np.abs(wb[..., :3, :3]).max(axis=(2, 3)), 1.0)
        er = AXIS_REACH * (np.abs(wa[..., :3, :3] - wb[..., :3, :3]).max(axis=(2, 3)) / m).max(axis=1, initial=0)
        ew = np.abs(a[3] - b[3]).max(axis=1, initial=0)
        return np.maximum(np.maximum(ep, er), ew)


def interpolate(a, b, u):
    """What the runtime reconstructs between two samples: lerp T, S, weights; slerp R (short way)."""
    (Ta, Ra, Sa, Wa), (Tb, Rb, Sb, Wb) = a, b
    u3 = u[:, None, None]
    d = (Ra * Rb).sum(-1, keepdims=True)
    Rb = np.where(d < 0, -Rb, Rb)
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1, 1))
    sn = np.sin(th)
    small = sn < 1e-9
    wa = np.where(small, 1 - u3, np.sin((1 - u3) * th) / np.where(small, 1, sn))
    wb = np.where(small, u3, np.sin(u3 * th) / np.where(small, 1, sn))
    R = wa * Ra + wb * Rb
    R /= np.linalg.norm(R, axis=-1, keepdims=True)
    return (Ta + (Tb - Ta) * u3, R, Sa + (Sb - Sa) * u3, Wa + (Wb - Wa) * u[:, None])


def take(x, idx):
    return tuple(a[idx] for a in x)


def cat(parts):
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))


def resample(ev, cand, tol):
    """Keys that reproduce ufbx's evaluation within ``tol``.

    Start from the candidate times (curve keys); where the evaluation jumps at one (constant keys,
    either side of the key), keep a step: two keys at that time, the left and the right limit.
    Then, while lerp / slerp between neighbouring keys deviates from ufbx at an interval's midpoint
    by err > tol, split that interval evenly into ceil(1.2·sqrt(err / tol)) parts (the deviation of a
    smooth curve from its chord falls with the square of the span), and finally check every interval
    at 1/4, 1/2 and 3/4. Returns the key times, the (T, R, S, W) arrays at them, and the largest
    deviation measured at the last check points."""
    cand = np.asarray(cand, np.float64)
    mid = ev(cand)
    if len(cand) == 1:
        return cand, mid, 0.0
    left = ev(np.r_[cand[0], cand[1:] - STEP_EPS])
    right = ev(np.r_[cand[:-1] + STEP_EPS, cand[-1]])
    jl = ev.error(left, mid) > tol                    # jumps into the key
    jr = ev.error(mid, right) > tol                   # jumps right after it (constant-next keys)
    times, vals = [], []
    for k in range(len(cand)):
        if jl[k] or jr[k]:
            times += [cand[k], cand[k]]
            vals += [take(left if jl[k] else mid, slice(k, k + 1)), take(right if jr[k] else mid, slice(k, k + 1))]
        else:
            times.append(cand[k]); vals.append(take(mid, slice(k, k + 1)))
    t = np.array(times)
    v = cat(vals)
    # per interval: 0 unchecked, 1 midpoint within tol, 2 also 1/4 and 3/4 within tol (done)
    level = np.where(np.diff(t) > MIN_SPAN, 0, 2)
    worst = 0.0
    for _ in range(MAX_ROUNDS):
        todo = np.nonzero(level == 0)[0]
        final = not len(todo)
        if final:
            todo = np.nonzero(level == 1)[0]
            if not len(todo):
                break
        ta, tb = t[todo], t[todo + 1]
        us = np.array([0.25, 0.75]) if final else np.array([0.5])
        tt = (ta[:, None] + (tb - ta)[:, None] * us).ravel()
        rep = np.repeat(todo, len(us))
        lin = interpolate(take(v, rep), take(v, rep + 1), np.tile(us, len(ta)))
        err = ev.error(lin, ev(tt)).reshape(-1, len(us)).max(1)
        bad = err > tol
        if final:                              # intervals that pass their last check
            worst = max(worst, float(err[~bad].max(initial=0)))
        level[todo[~bad]] += 1
        span = tb - ta
        parts = np.clip(np.ceil(1.2 * np.sqrt(err / tol)), 2, 64).astype(np.int64)
        parts = np.minimum(parts, (span / MIN_SPAN).astype(np.int64))
        split = bad & (parts >= 2)
        level[todo[bad & ~split]] = 2          # too short to split: keep (and report) its deviation
        if (bad & ~split).any():
            worst = max(worst, float(err[bad & ~split].max()))
        if not split.any():
            continue
        todo, parts, ta, span = todo[split], parts[split], ta[split], span[split]
        new_t = np.concatenate([ta[i] + span[i] * np.arange(1, parts[i]) / parts[i] for i in range(len(todo))])
        where = np.repeat(todo + 1, parts - 1)
        new_v = ev(new_t)
        t = np.insert(t, where, new_t)
        v = tuple(np.insert(x, where, y, axis=0) for x, y in zip(v, new_v))
        # the split intervals and their new pieces start unchecked
        lv = np.insert(level, where, 0)
        lv[todo + np.arange(len(todo)) * 0 + np.concatenate([[0], np.cumsum(parts - 1)[:-1]])] = 0
        level = lv
    worst = max(worst, 0.0)
    return t, v, worst


# ---------------------------------------------------------------------------------------- user curves
USER_DEFINED = 2         # ufbx PropFlags.USER_DEFINED


def user_curves(ufbx, si, anim, t0, t1, tol, arrays, key):
    """Float tracks from the stack's animated user-defined node properties (custom attributes:
    Maya's "A+U" properties, Blender's and MotionBuilder's custom properties): one curve per
    animated component, named ``<node>.<property>`` (``.x`` / ``.y`` / ``.z`` for vectors), keyed at
    its curves' key times in [t0, t1] (clip-local: minus t0), a step where ufbx's value jumps
    (constant keys), and midpoints until the lerp is within ``tol`` × max(1, value range) of
    ``ufbx.evaluate_prop`` (layers composed). Writes ``<key>_ucurve<k>_t`` / ``_v`` into
    ``arrays``; returns [{"name", "keys", "max_error"}]."""
    out, seen = [], set()
    for layer in keep(list(anim.layers)):
        for ap in keep(list(keep(layer).anim_props)):
            keep(ap)
            el = keep(ap.element)
            name = str(ap.prop_name)
            if el is None or el.element_id not in si.ids or (el.element_id, name) in seen:
                continue
            prop = keep(keep(el.props).find_prop(name))
            if prop is None or not int(prop.flags) & USER_DEFINED:
                continue
            seen.add((el.element_id, name))
            node = si.nodes[si.ids[el.element_id]]
            knots, comps, slots = [t0, t1], set(), set()
            for lay in keep(list(anim.layers)):      # key times of this property in every layer
                for ap2 in keep(list(keep(lay).anim_props)):
                    keep(ap2)
                    e2 = keep(ap2.element)
                    if e2 is None or e2.element_id != el.element_id or str(ap2.prop_name) != name:
                        continue
                    for c, cv in enumerate(keep(keep(ap2.anim_value).curves)):
                        if cv is None:
                            continue
                        slots.add(c)
                        kt = [k.time for k in keep(list(keep(cv).keyframes))]
                        if kt:
                            comps.add(c)
                            knots.extend(kt)
            if not comps:
                continue                          # a curve node without curves: a constant
            comps = sorted(comps)

            def ev(times, _n=node, _p=name, _c=comps):
                vals = []
                for t in times:
                    v = keep(keep(ufbx.evaluate_prop_flags(anim, _n, _p, float(t), 0)).value_vec4)
                    vals.append([(v.x, v.y, v.z, v.w)[c] for c in _c])
                return np.array(vals, np.float64).reshape(len(times), len(_c))
            kn = np.unique(np.clip(np.array(knots, np.float64), t0, t1))
            kv = ev(kn)
            scale = max(1.0, float(kv.max() - kv.min()))
            T, V, worst = _refine_curve(ev, kn, kv, tol * scale)
            suffix = [""] if len(slots) == 1 else ["." + "xyzw"[c] for c in comps]
            for c, sfx in enumerate(suffix):
                k = len(out)
                arrays[f"{key}_ucurve{k}_t"] = np.maximum(T - t0, 0.0)
                arrays[f"{key}_ucurve{k}_v"] = V[:, c]
                out.append({"name": f"{si.names[si.ids[el.element_id]]}.{name}{sfx}", "keys": int(len(T)),
                            "max_error": worst / scale})
    return out


def _refine_curve(ev, kn, kv, tol):
    """(times, values (n, C), largest deviation measured): keys at ``kn`` (each segment from the right
    limit at its start to the left limit at its end, read STEP_EPS inside, so a constant key's jump
    is seen wherever ufbx puts the instant), a doubled key where the value jumps (the left limit
    first: right-continuous like the clips' keys), midpoints where the lerp misses ``ev`` by > tol."""
    n = len(kn)
    if n == 1:
        return kn.copy(), kv.copy(), 0.0
    right = ev(np.r_[kn[:-1] + STEP_EPS, kn[-1]])
    left = ev(np.r_[kn[0], kn[1:] - STEP_EPS])
    T, V, worst = [kn[0]], [right[0]], 0.0
    for k in range(n - 1):
        stack = [(kn[k], kn[k + 1], right[k], left[k + 1])]
        while stack:                      # depth-first, so the keys come out in time order
            x0, x1, v0, v1 = stack.pop()
            u = np.array([0.25, 0.5, 0.75])
            probe = x0 + (x1 - x0) * u
            pv = ev(probe)
            err = float(np.abs(v0 + (v1 - v0) * u[:, None] - pv).max())
            if err > tol and x1 - x0 > MIN_SPAN:
                stack.append((probe[1], x1, pv[1], v1))
                stack.append((x0, probe[1], v0, pv[1]))
            else:
                worst = max(worst, err)
                T.append(x1)
                V.append(v1)
        if k + 1 < n - 1 and np.abs(left[k + 1] - right[k + 1]).max() > tol:
            T.append(kn[k + 1])           # a jump: the value from here on
            V.append(right[k + 1])
    return np.array(T), np.array(V), worst


# ---------------------------------------------------------------------------------------- import
def _diffuse(mt, textured=False):
    """Display colour of an FBX material (RGBA): diffuse colour x diffuse factor (a diffuse texture
    replaces the colour, so only the factor remains), else ufbx's PBR base colour x base factor
    (Maya standardSurface, Blender principled); None when the file sets none of them."""
    f = keep(mt.fbx)
    dc, df = keep(f.diffuse_color), keep(f.diffuse_factor)
    if dc.has_value or df.has_value:
        v = keep(dc.value_vec4)
        c = [float(v.x), float(v.y), float(v.z)] if dc.has_value and not textured else [1.0, 1.0, 1.0]
        k = float(keep(df.value_vec4).x) if df.has_value else 1.0
    else:
        pb = keep(mt.pbr)
        bc, bf = keep(pb.base_color), keep(pb.base_factor)
        if not bc.has_value:
            return None
        v = keep(bc.value_vec4)
        c = [float(v.x), float(v.y), float(v.z)] if not textured else [1.0, 1.0, 1.0]
        k = float(keep(bf.value_vec4).x) if bf.has_value else 1.0
    return [min(max(x * k, 0.0), 1.0) if np.isfinite(x * k) else 1.0 for x in c] + [1.0]


def material_texture(mt):
    """The file texture on a material's diffuse colour (else its PBR base colour), or None. Layered
    and shader textures give their first file texture."""
    tex = keep(keep(keep(mt.fbx).diffuse_color).texture)
    if tex is None:
        tex = keep(keep(keep(mt.pbr).base_color).texture)
    if tex is not None and int(tex.type) != 0:
        files = keep(list(tex.file_textures))
        tex = keep(files[0]) if files else None
    return tex


def mesh_uvs(m, tex):
    """Per polygon-vertex UVs (N, 2) float64 of the UV set ``tex`` names (else set 0), V flipped to
    point down (FBX stores V up, origin at the image's bottom-left; skelanim and glTF: top-left);
    None when the mesh has none."""
    vu = None
    want = tex.uv_set if tex is not None else ""
    for us in keep(list(m.uv_sets)):
        keep(us)
        if want and us.name == want:
            vu = keep(us.vertex_uv)
    if vu is None:
        vu = keep(m.vertex_uv)
    if not vu.exists:
        return None
    vals = np.array([[c.x, c.y] for c in keep(list(vu.values))], np.float64).reshape(-1, 2)
    ind = np.array(keep(list(vu.indices)), np.int64)
    if not len(vals) or ind.max(initial=0) >= len(vals) or ind.min(initial=0) < 0:
        return None
    uv = np.where(np.isfinite(vals[ind]), vals[ind], 0.0)     # a NaN / inf UV samples the corner
    uv[:, 1] = 1.0 - uv[:, 1]
    return uv


def split_vertices(vidx, uv, V):
    """Vertices for per-corner UVs: one per distinct (control point, UV) pair.

    ``vidx`` (N,) the control point of each polygon corner, ``uv`` (N, 2) its UV. The first pair
    met for a control point keeps the control point's index, so vertices 0 .. V-1 are the control
    points in their own order; every further pair (a UV seam) is a new vertex V, V+1, ... in the
    order its first corner comes. Returns (src (V',) the control point each vertex copies,
    corner (N,) the vertex of each corner, uvs (V', 2); control points no corner uses get UV 0)."""
    if not len(vidx):
        return np.arange(V), vidx.copy(), np.zeros((V, 2))
    key = np.column_stack([vidx, np.ascontiguousarray(uv).view(np.int64).reshape(-1, 2)])
    pairs, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(first, kind="stable")          # pairs in the order their first corner comes
    cp = pairs[order, 0]
    _, lead = np.unique(cp, return_index=True)        # the first pair of each control point
    primary = np.zeros(len(order), bool)
    primary[lead] = True
    vid = np.empty(len(order), np.int64)
    vid[primary] = cp[primary]
    vid[~primary] = V + np.arange(int((~primary).sum()))
    pair_vertex = np.empty(len(pairs), np.int64)
    pair_vertex[order] = vid
    corner = pair_vertex[inv]
    src = np.concatenate([np.arange(V), cp[~primary]])
    uvs = np.zeros((len(src), 2))
    uvs[corner] = uv
    return src, corner, uvs


def mesh_material(m, mats, texs, V, vidx, corner, src, arrays, k):
    """Display colours of a mesh (or of one material's part of it: ``mats``, ``texs`` its materials
    and their textures): one material's diffuse colour (returned), several materials' colours per
    vertex (from the faces using it), and colour set 0 as vertex colours (corners averaged per
    control point). ``corner`` (N,) is the vertex of each polygon corner, ``src`` (V',) the control
    point of each vertex (the identity unless UV seams split vertices). Vertex colours go to
    ``arrays[f"mesh{k}_vcol"]`` (V', 4). Returns (colour or None, the texture element or None,
    the colour to use when that texture is shown)."""
    tex = next((t for t in texs if t is not None), None)
    cols = [_diffuse(mt) for mt in mats]
    vcol = None
    sets = keep(list(m.color_sets))
    if sets:
        vc = keep(sets[0].vertex_color)
        vals = np.array([[c.x, c.y, c.z, c.w] for c in keep(list(vc.values))], np.float64).reshape(-1, 4)
        ind = np.array(keep(list(vc.indices)), np.int64)
        if len(ind) == len(vidx) and len(vals) and ind.max(initial=0) < len(vals):
            acc = np.zeros((V, 4))
            np.add.at(acc, vidx, vals[ind])
            n = np.bincount(vidx, minlength=V)[:, None]
            vcol = np.where(n > 0, acc / np.maximum(n, 1), 1.0)[src]
    if len(mats) > 1 and all(c is not None for c in cols):
        fm = np.array(keep(list(m.face_material)), np.int64) if m.face_material is not None else np.zeros(0, np.int64)
        faces = keep(m.faces)
        if len(fm) == len(faces):
            per = np.ones((len(src), 4))
            table = np.array(cols, np.float64)
            for fi, face in enumerate(faces):          # offline import, not a hot path
                b, n = face.index_begin, face.num_indices
                if 0 <= fm[fi] < len(table):
                    per[corner[b:b + n]] = table[fm[fi]]
            vcol = per if vcol is None else vcol * per
            cols = [None]
    if vcol is not None:
        arrays[f"mesh{k}_vcol"] = np.clip(np.where(np.isfinite(vcol), vcol, 1.0), 0, 1)
    one = len(cols) == 1
    return (cols[0] if one else None), tex, (_diffuse(mats[0], True) if one and tex is not None else None)


def fan_corners(m, faces_too=False):
    """(T, 3) polygon-corner indices of the mesh's triangles: each face fanned from its first corner
    (and, with ``faces_too``, the (T,) face of each triangle)."""
    out, face_of = [], []
    for fi, face in enumerate(keep(m.faces)):
        b, n = face.index_begin, face.num_indices
        for k in range(1, n - 1):
            out.append((b, b + k, b + k + 1))
            face_of.append(fi)
    tri = np.array(out, np.int64).reshape(-1, 3)
    return (tri, np.array(face_of, np.int64)) if faces_too else tri


def mesh_parts(m, mats, texs, tri_face):
    """How a mesh is cut for display: [(None, every material)] (one Mesh; several untextured
    materials become per-vertex colours), or, when its materials show different textures, one
    part per material its faces use: [(triangle mask, [material]), ...] in material order."""
    if len(mats) < 2 or all(t is None for t in texs):
        return [(None, list(range(len(mats))))]
    fm = np.array(keep(list(m.face_material)), np.int64) if m.face_material is not None else np.zeros(0, np.int64)
    if len(fm) != int(m.num_faces):
        return [(None, list(range(len(mats))))]
    fm = np.clip(fm, 0, len(mats) - 1)[tri_face]
    used = np.unique(fm)
    if len({None if texs[u] is None else texs[u].element_id for u in used}) < 2:
        return [(None, list(range(len(mats))))]
    return [(fm == u, [int(u)]) for u in used]


def compact(src, corner, uvs, ptri):
    """Keep only the vertices the corner triangles ``ptri`` use (in the order their first corner
    comes): (src, corner, uvs) renumbered."""
    flat = corner[ptri].ravel()
    _, first = np.unique(flat, return_index=True)
    used = flat[np.sort(first)]
    remap = np.full(len(src), -1, np.int64)
    remap[used] = np.arange(len(used))
    return src[used], remap[corner], None if uvs is None else uvs[used]


def texture_entry(tex, table, arrays):
    """Index of ``tex`` in the import's texture table (added once): its file names and, when the
    FBX embeds the image, its bytes in ``arrays[f"tex{i}"]``."""
    if tex.element_id in table["ids"]:
        return table["ids"][tex.element_id]
    i = len(table["list"])
    table["ids"][tex.element_id] = i
    content = bytes(tex.content or b"")
    if not content:
        video = keep(tex.video)
        if video is not None:
            content = bytes(video.content or b"")
    if content:
        arrays[f"tex{i}"] = np.frombuffer(content, np.uint8)
    table["list"].append({"name": tex.name, "relative": tex.relative_filename, "filename": tex.filename,
                          "absolute": tex.absolute_filename, "embedded": bool(content)})
    return i


def do_import(path, out, tol):
    import ufbx
    from skelanim.skeleton import Skeleton
    scene = load(path)
    si = SceneInfo(scene)
    if not si.sel:
        fail("has no nodes to animate (no bones, skin clusters, meshes or animated nodes)")
    sel, pos, nodes = si.sel, si.pos, si.nodes
    sel_nodes = [nodes[i] for i in sel]
    settings = keep(scene.settings)
    scene_fps = float(settings.frames_per_second) or 30.0
    names = [si.names[i] for i in sel]
    par = [pos.get(si.parent[i], -1) for i in sel]
    rt, rr, rs = [], [], []
    for i in sel:
        t = keep(nodes[i].local_transform)
        rt.append(v3(t.translation)); rr.append([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]); rs.append(v3(t.scale))
    J = len(sel)
    modes = [int(nodes[i].inherit_mode) for i in sel]   # ufbx: 0 normal, 1 ignore parent scale, 2 componentwise
    isn = []
    for i in sel:
        x = keep(nodes[i].inherit_scale_node)
        isn.append(-1 if x is None else pos.get(si.ids[x.element_id], -2))
    # bind pose: the cluster's bind matrix where a joint has one, else ufbx's own rest world
    ibm = np.linalg.inv(np.array([mat(keep(nodes[i].node_to_world)) for i in sel]))
    for c in keep(list(scene.skin_clusters)):
        b = keep(c.bone_node)
        if b is not None and si.ids[b.element_id] in pos:
            ibm[pos[si.ids[b.element_id]]] = np.linalg.inv(mat(keep(c.bind_to_world)))
    arrays = {"inherit_mode": np.array(modes, np.uint8), "ufbx_inherit_source": np.array(isn, np.int64),
              "parents": np.array(par, np.int64), "rest_t": np.array(rt), "rest_r": np.array(rr),
              "rest_s": np.array(rs), "inverse_bind": ibm}
    sk, order = Skeleton.build(names, par, rt, rr, rs, inverse_bind=ibm, inherit_mode=modes)

    # ------------------------------------------------------------------ meshes
    meshes_info, channel_keys, max_infl = [], [], 0
    textures = {"ids": {}, "list": []}
    chan_index = {keep(c).element_id: k for k, c in enumerate(keep(list(scene.blend_channels)))}
    for mi, m, ni, sd in si.meshes:
        V = int(m.num_vertices)
        verts = np.array([v3(v) for v in keep(m.vertices)], np.float64).reshape(-1, 3)
        vidx = np.array(keep(m.vertex_indices), np.int64)
        ctri, tri_face = fan_corners(m, faces_too=True)
        node = nodes[ni]
        # rigid binding to the mesh's node: model = inverse(ibm) · geometry_to_node · v
        rigid = None
        if ni in pos:
            rigid = np.linalg.inv(ibm[pos[ni]]) @ mat(keep(node.geometry_to_node))
        A = np.repeat(np.eye(4)[None], V, 0)       # per vertex: geometry -> model space
        method, dqw = 0, np.zeros(V)
        if sd is None:
            W = np.ones((V, 1)); jmap = np.array([pos[ni]])
            A[:] = rigid
        else:
            cl = keep(list(sd.clusters))
            W = np.zeros((V, len(cl) + 1))
            jmap = np.zeros(len(cl) + 1, np.int64)
            best = np.full(V, -1.0)
            for ci, c in enumerate(cl):
                keep(c)
                b = keep(c.bone_node)
                if b is None or si.ids[b.element_id] not in pos:
                    continue
                jmap[ci] = pos[si.ids[b.element_id]]
                vv = np.array(keep(c.vertices), np.int64)
                ww = np.array(keep(c.weights), np.float64)
                np.add.at(W[:, ci], vv, ww)
                # model = bind_to_world · geometry_to_bone · v, so ibm · model = geometry_to_bone · v exactly
                G = mat(keep(c.bind_to_world)) @ mat(keep(c.geometry_to_bone))
                heavier = ww > best[vv]
                A[vv[heavier]] = G
                best[vv[heavier]] = ww[heavier]
            none = W[:, :-1].sum(1) <= 0
            if none.any():               # ufbx leaves these at the mesh node's transform
                W[none, -1] = 1.0
                jmap[-1] = pos[ni]
                A[none] = rigid
            max_infl = max(max_infl, int((W > 0).sum(1).max(initial=0)))
            method = int(sd.skinning_method)
            if method == 3:              # ufbx's per-vertex DQ share (SkinVertex.dq_weight)
                sv = keep(list(sd.vertices))
                if len(sv) == V:
                    dqw[:] = [x.dq_weight for x in sv]
            elif method == 2:
                dqw[:] = 1.0
        P = np.einsum("vij,vj->vi", A[:, :3, :3], verts) + A[:, :3, 3]
        order_w = np.argsort(-W, axis=1, kind="stable")[:, :8]
        joints_cp, weights_cp = jmap[order_w], np.take_along_axis(W, order_w, 1)
        # blend shapes: one morph target per blend keyframe (in-between shapes each get their own),
        # deltas taken to model space by each vertex's linear map
        morphs = []         # (deltas (V, 3), name, default weight, channel key)
        for bd in keep(list(m.blend_deformers)):
            for ch in keep(list(keep(bd).channels)):
                keep(ch)
                kfs = keep(list(ch.keyframes))
                for kk, kf in enumerate(kfs):
                    keep(kf)
                    shape = keep(kf.shape)
                    d = np.zeros((V, 3))
                    ov = np.array(keep(shape.offset_vertices), np.int64)
                    if len(ov):
                        d[ov] = np.array([v3(x) for x in keep(shape.position_offsets)]).reshape(-1, 3)
                    morphs.append((np.einsum("vij,vj->vi", A[:, :3, :3], d),
                                   ch.name if len(kfs) == 1 else f"{ch.name}@{kf.target_weight:g}",
                                   kf.effective_weight, (chan_index[ch.element_id], kk)))
        mats = keep(list(m.materials))
        texs = [material_texture(mt) for mt in mats]
        parts = mesh_parts(m, mats, texs, tri_face)
        names_used = {x["name"] for x in meshes_info}
        for sel, mat_ids in parts:
            k = len(meshes_info)
            pm, pt = [mats[i] for i in mat_ids], [texs[i] for i in mat_ids]
            ptri = ctri if sel is None else ctri[sel]
            # a textured mesh gets one vertex per (control point, UV) pair: split at UV seams, every
            # per-vertex array copied from the control point, normals those of the unsplit mesh
            src, corner, uvs = np.arange(V), vidx, None
            tex = next((t for t in pt if t is not None), None)
            uv = mesh_uvs(m, tex) if tex is not None else None
            if uv is not None and len(uv) == len(vidx):
                src, corner, uvs = split_vertices(vidx, uv, V)
            if sel is not None:           # one material's faces: only the vertices they use
                src, corner, uvs = compact(src, corner, uvs, ptri)
            if uvs is not None or sel is not None:
                from skelanim.asset import vertex_normals
                arrays[f"mesh{k}_n"] = vertex_normals(P, vidx[ctri])[src]
            if uvs is not None:
                arrays[f"mesh{k}_uv"] = uvs
            arrays[f"mesh{k}_p"] = P[src]
            arrays[f"mesh{k}_tri"] = corner[ptri].reshape(-1, 3)
            arrays[f"mesh{k}_joints"] = joints_cp[src]
            arrays[f"mesh{k}_weights"] = weights_cp[src]
            arrays[f"mesh{k}_dq"] = dqw[src]
            if morphs:
                arrays[f"mesh{k}_morph"] = np.array([d[src] for d, _, _, _ in morphs])
                arrays[f"mesh{k}_morph_default"] = np.array([w for _, _, w, _ in morphs])
                channel_keys.extend(key for _, _, _, key in morphs)
            color, tex, tex_color = mesh_material(m, pm, pt, V, vidx, corner, src, arrays, k)
            extra = {"color": color} if color is not None else {}
            if tex is not None and uvs is not None:
                extra["texture"] = texture_entry(tex, textures, arrays)
                if tex_color is not None:
                    extra["texture_color"] = tex_color
            name = si.names[ni]
            if sel is not None:           # "<node>:<material>", unique among the meshes
                name = f"{name}:{pm[0].name or mat_ids[0]}"
                while name in names_used:
                    name += f"_{mat_ids[0]}"
            names_used.add(name)
            meshes_info.append({"name": name, "group": si.names[ni], "mesh_index": mi, "method": method,
                                "morph_names": [nm for _, nm, _, _ in morphs], "node": si.names[ni],
                                "control_points": V, "materials": [int(i) for i in mat_ids], **extra})

    # ------------------------------------------------------------------ clips
    from skelanim.offline.fbx import length_scale
    size = length_scale(sk, [arrays[f"mesh{k}_p"] for k in range(len(meshes_info))])
    clips_info = []
    for sidx, st in enumerate(si.stacks):
        keep(st)
        anim = keep(st.anim)
        t0, t1 = float(st.time_begin), float(st.time_end)
        if not t1 >= t0:
            t1 = t0
        animated = set()
        for layer in keep(list(anim.layers)):
            for ap in keep(list(keep(layer).anim_props)):
                el = keep(keep(ap).element)
                if el is not None and si.ids.get(el.element_id) in pos:
                    animated.add(pos[si.ids[el.element_id]])
        ev = Evaluator(ufbx, scene, anim, sel_nodes, sk, order, channel_keys, size, animated, t0)
        cand = curve_times(si, st, t0, t1)
        times, (T, R, S, Wm), worst = resample(ev, cand, tol)
        arrays[f"clip{sidx}_times"] = np.maximum(times - t0, 0.0)
        arrays[f"clip{sidx}_t"], arrays[f"clip{sidx}_r"], arrays[f"clip{sidx}_s"] = T, R, S
        if channel_keys:
            arrays[f"clip{sidx}_w"] = Wm
        clips_info.append({"name": st.name or f"stack_{sidx}", "fps": scene_fps, "start": t0, "end": t1,
                           "keys": int(len(times)), "curve_keys": int(len(cand)), "max_error": worst,
                           "user_curves": user_curves(ufbx, si, anim, t0, t1, tol, arrays, f"clip{sidx}")})
    axes = settings.axes
    info = {"names": names, "clips": clips_info, "meshes": meshes_info, "scene_fps": scene_fps,
            "unit_meters": float(settings.unit_meters or 0.01),
            "axes": [axes.right.name, axes.up.name, axes.front.name], "max_influences": max_infl,
            "textures": textures["list"]}
    arrays["info"] = np.array(json.dumps(info))
    with open(out, "wb") as f:
        np.savez(f, **arrays)


def do_reference(path, out, stack, times):
    """ufbx's own evaluation at absolute times: every node's world matrix (by unique node name) and,
    for every mesh instance, its deformed control points in world space (skinning and blend shapes
    on) and the control point of each fanned triangle corner (``corner_cp<k>``)."""
    import ufbx
    scene = load(path)
    si = SceneInfo(scene)
    stacks = si.stacks
    anim = keep(keep(stacks[int(stack)]).anim)
    times = [float(t) for t in times.split(",") if t]
    worlds, skinned = [], {k: [] for k in range(len(si.meshes))}
    for t in times:
        ev = keep(ufbx.evaluate_scene(scene, anim, t, evaluate_skinning=True))
        en = keep(list(ev.nodes))
        worlds.append([mat(keep(keep(n).node_to_world)) for n in en])
        emeshes = keep(list(ev.meshes))
        for k, (mi, m, ni, sd) in enumerate(si.meshes):
            em = keep(emeshes[mi])
            sp = keep(em.skinned_position)
            vals = np.array([v3(v) for v in keep(sp.values)]).reshape(-1, 3)
            idx = np.array(keep(sp.indices), np.int64)
            vidx = np.array(keep(em.vertex_indices), np.int64)
            per_v = np.zeros((int(em.num_vertices), 3))
            per_v[vidx] = vals[idx]
            bds = keep(list(em.blend_deformers))
            if bds and sd is None:
                # ufbx does not deform a mesh without a skin here: add its blend offsets as ufbx
                # evaluates them (ufbx_get_blend_vertex_offset at the evaluated channel weights)
                per_v = np.array([v3(v) for v in keep(em.vertices)]).reshape(-1, 3)
                for bd in bds:
                    keep(bd)
                    per_v += np.array([v3(bd.get_vertex_offset(v)) for v in range(len(per_v))]).reshape(-1, 3)
            if em.skinned_is_local:
                g = mat(keep(en[ni].geometry_to_world))
                per_v = per_v @ g[:3, :3].T + g[:3, 3]
            skinned[k].append(per_v)
    arr = {"world": np.array(worlds), "names": np.array(si.names),
           "mesh_names": np.array([si.names[ni] for _, _, ni, _ in si.meshes] or [""])}
    for k, (mi, m, ni, sd) in enumerate(si.meshes):     # the control point of each triangle corner
        arr[f"corner_cp{k}"] = np.array(keep(m.vertex_indices), np.int64)[fan_corners(m)]
    for k, v in skinned.items():
        arr[f"skinned{k}"] = np.array(v)
    with open(out, "wb") as f:
        np.savez(f, **arr)


def main(argv):
    try:
        mode, path, out = argv[:3]
        if mode == "import":
            do_import(path, out, float(argv[3]) if len(argv) > 3 else 1e-5)
        elif mode == "reference":
            do_reference(path, out, argv[3], argv[4])
        else:
            fail(f"unknown mode {mode}")
    except SystemExit:
        raise
    except BaseException as e:  # report, never hang or dump a traceback to the user
        import traceback
        traceback.print_exc()
        fail(f"import failed ({type(e).__name__}: {e})")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
