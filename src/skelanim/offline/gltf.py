"""glTF 2.0 (.gltf with embedded or external buffers, .glb) through pygltflib.

The skeleton is the first skin's joints plus every ancestor node of them (so the joints' world
matrices are scene-space, as glTF skinning defines them). Node ``matrix`` or TRS, samplers LINEAR,
STEP and CUBICSPLINE, clips starting at any time (clip-local 0 at their first key), several
primitives and several JOINTS_n / WEIGHTS_n sets. Clips are resampled on a uniform grid whose
step is the clip's own key spacing unless ``fps`` is given.
"""
from __future__ import annotations

import base64
import struct
from pathlib import Path

import numpy as np

from ..asset import Asset, Mesh, Skin, top_k_influences
from ..clip import Clip
from ..errors import ImporterError, MissingDependencyError
from ..math import mat_to_trs, qnormalize, slerp, trs_to_mat, invert_affine
from ..skeleton import Skeleton

_COMP = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}


class _Doc:
    def __init__(self, path):
        try:
            import pygltflib
        except ImportError:
            raise MissingDependencyError("glTF import needs pygltflib: pip install pygltflib") from None
        self.path = Path(path)
        try:
            self.g = pygltflib.GLTF2().load(str(path))
        except Exception as e:  # pygltflib raises many types on bad input
            raise ImporterError(f"not a valid glTF file ({type(e).__name__}: {e})", path) from None
        if self.g is None:
            raise ImporterError("not a valid glTF file", path)
        self._buffers = {}

    def fail(self, msg):
        return ImporterError(msg, self.path)

    def buffer(self, i):
        if i not in self._buffers:
            b = self.g.buffers[i]
            uri = b.uri
            if uri is None:
                data = self.g.binary_blob()
                if data is None:
                    raise self.fail(f"buffer {i} has no data (GLB BIN chunk missing)")
            elif uri.startswith("data:"):
                try:
                    data = base64.b64decode(uri.split(",", 1)[1])
                except (ValueError, IndexError):
                    raise self.fail(f"buffer {i}: bad data URI") from None
            else:
                p = self.path.parent / uri
                try:
                    data = p.read_bytes()
                except OSError:
                    raise self.fail(f"buffer {i}: cannot read external file {uri!r}") from None
            if len(data) < b.byteLength:
                raise self.fail(f"buffer {i} is truncated: {len(data)} of {b.byteLength} bytes")
            self._buffers[i] = data
        return self._buffers[i]

    def accessor(self, idx):
        try:
            a = self.g.accessors[idx]
        except (IndexError, TypeError):
            raise self.fail(f"accessor {idx} does not exist") from None
        dt = _COMP.get(a.componentType)
        nc = _NCOMP.get(a.type)
        if dt is None or nc is None:
            raise self.fail(f"accessor {idx}: unsupported component type {a.componentType} / {a.type}")
        count = a.count
        if a.bufferView is None:
            out = np.zeros((count, nc), dt)
        else:
            bv = self.g.bufferViews[a.bufferView]
            data = self.buffer(bv.buffer)
            item = np.dtype(dt).itemsize * nc
            stride = bv.byteStride or item
            start = (bv.byteOffset or 0) + (a.byteOffset or 0)
            end = start + stride * (count - 1) + item if count else start
            if end > len(data) or end > (bv.byteOffset or 0) + bv.byteLength + 0:
                raise self.fail(f"accessor {idx} runs past its buffer view")
            raw = np.frombuffer(data, np.uint8, count=end - start, offset=start) if count else np.zeros(0, np.uint8)
            if stride == item:
                out = raw.view(dt).reshape(count, nc).copy()
            else:
                rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
                out = rows.copy().view(dt).reshape(count, nc)
        if a.sparse is not None and a.sparse.count:
            # sparse substitution: out[indices[i]] = values[i] (glTF 2.0 §3.6.2.3)
            s = a.sparse
            try:
                ib = self.g.bufferViews[s.indices.bufferView]
                idt = _COMP[s.indices.componentType]
                ind = np.frombuffer(self.buffer(ib.buffer), idt, count=s.count,
                                    offset=(ib.byteOffset or 0) + (s.indices.byteOffset or 0)).astype(np.int64)
                vb = self.g.bufferViews[s.values.bufferView]
                val = np.frombuffer(self.buffer(vb.buffer), dt, count=s.count * nc,
                                    offset=(vb.byteOffset or 0) + (s.values.byteOffset or 0)).reshape(-1, nc)
            except (IndexError, KeyError, TypeError, ValueError):
                raise self.fail(f"accessor {idx}: sparse indices or values are missing or run past their buffer") from None
            if ind.size and (ind.min() < 0 or ind.max() >= count):
                raise self.fail(f"accessor {idx}: sparse index {int(ind.max())} out of range [0, {count})")
            out = out.copy()
            out[ind] = val
        if a.normalized and dt in _NORM:
            out = np.maximum(out.astype(np.float64) / _NORM[dt], -1.0)
        return out


def _node_trs(n):
    if n.matrix is not None and len(n.matrix) == 16:
        m = np.array(n.matrix, np.float64).reshape(4, 4).T
        return mat_to_trs(m)
    t = np.array(n.translation if n.translation is not None else [0, 0, 0], np.float64)
    r = np.array(n.rotation if n.rotation is not None else [0, 0, 0, 1], np.float64)
    s = np.array(n.scale if n.scale is not None else [1, 1, 1], np.float64)
    return t, qnormalize(r), s


def _sample_channel(times_k, values, interp, t, path):
    """Evaluate one sampler at times t (clamped outside the keys)."""
    n = len(times_k)
    if interp == "CUBICSPLINE":
        v = values.reshape(n, 3, -1)
        a_in, val, b_out = v[:, 0], v[:, 1], v[:, 2]
    else:
        val = values
    if n == 1:
        return np.repeat(val[:1], len(t), 0)
    i = np.clip(np.searchsorted(times_k, t, side="right") - 1, 0, n - 2)
    t0, t1 = times_k[i], times_k[i + 1]
    dt = np.where(t1 > t0, t1 - t0, 1.0)
    s = np.clip((t - t0) / dt, 0.0, 1.0)[:, None]
    if interp == "STEP":
        out = np.where(s >= 1.0, val[i + 1], val[i])
    elif interp == "CUBICSPLINE":
        s2, s3 = s * s, s * s * s
        d = dt[:, None]
        out = ((2 * s3 - 3 * s2 + 1) * val[i] + (s3 - 2 * s2 + s) * d * b_out[i]
               + (-2 * s3 + 3 * s2) * val[i + 1] + (s3 - s2) * d * a_in[i + 1])
    elif path == "rotation":
        out = slerp(val[i], val[i + 1], s)
    else:
        out = val[i] + (val[i + 1] - val[i]) * s
    if path == "rotation":
        out = qnormalize(out)
    return out


def load_gltf(path, fps=None) -> Asset:
    """Import a glTF 2.0 file (.gltf with embedded or adjacent buffers, or .glb): the first skin's
    joints, every animation as a clip, skinned primitives as meshes with 4 influences, morph
    targets, and display materials (base colour factor and texture, COLOR_0). Units: metres
    (``meta['unit_cm'] = 100``), Y up. ``fps`` resamples the clips (frames per second)."""
    d = _Doc(path)
    g = d.g
    nodes = g.nodes or []
    parent = np.full(len(nodes), -1, np.int64)
    for i, n in enumerate(nodes):
        for c in n.children or []:
            if not 0 <= c < len(nodes):
                raise d.fail(f"node {i} has child {c}, out of range")
            if parent[c] >= 0:
                raise d.fail(f"node {c} has two parents")
            parent[c] = i
    if not g.skins:
        raise d.fail("has no skin: skelanim needs a skinned character (a glTF skin)")
    skin = g.skins[0]
    joints = list(skin.joints or [])
    if not joints:
        raise d.fail("skin 0 has no joints")
    used = set()
    for j in joints:
        k, guard = j, 0
        while k >= 0 and k not in used:
            used.add(k)
            k = parent[k]
            guard += 1
            if guard > len(nodes):
                raise d.fail("node hierarchy has a cycle")
    sel = sorted(used)
    pos = {n: i for i, n in enumerate(sel)}
    names = [nodes[n].name or f"node_{n}" for n in sel]
    # make names unique
    seen = {}
    for i, nm in enumerate(names):
        if nm in seen:
            names[i] = f"{nm}_{sel[i]}"
        seen[names[i]] = i
    par = [pos[parent[n]] if parent[n] >= 0 else -1 for n in sel]
    trs = [_node_trs(nodes[n]) for n in sel]
    rest_t = np.array([x[0] for x in trs]); rest_r = np.array([x[1] for x in trs]); rest_s = np.array([x[2] for x in trs])
    # inverse bind matrices: from the skin for its joints, from the rest pose for ancestors
    J = len(sel)
    local = trs_to_mat(rest_t, rest_r, rest_s)
    world = np.empty_like(local)
    for i in _topo(par):
        world[i] = local[i] if par[i] < 0 else world[par[i]] @ local[i]
    ibm = invert_affine(world)
    if skin.inverseBindMatrices is not None:
        m = d.accessor(skin.inverseBindMatrices).astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
        if len(m) != len(joints):
            raise d.fail(f"skin has {len(joints)} joints but {len(m)} inverse bind matrices")
        for k, j in enumerate(joints):
            ibm[pos[j]] = m[k]
    sk, order = Skeleton.build(names, par, rest_t, rest_r, rest_s, inverse_bind=ibm, path=path)
    new_of_sel = np.empty(J, np.int64)
    new_of_sel[order] = np.arange(J)
    skin_to_new = np.array([new_of_sel[pos[j]] for j in joints], np.int64)

    clips = []
    for ai, anim in enumerate(g.animations or []):
        chans = []
        for ch in anim.channels or []:
            tgt = ch.target
            if tgt is None or tgt.node is None or tgt.node not in pos or tgt.path not in ("translation", "rotation", "scale"):
                continue
            smp = anim.samplers[ch.sampler]
            tk = d.accessor(smp.input)[:, 0].astype(np.float64)
            vals = d.accessor(smp.output).astype(np.float64)
            if not (np.isfinite(tk).all() and np.isfinite(vals).all()):
                raise d.fail(f"animation {anim.name or ai!r} has NaN or inf keys")
            chans.append((pos[tgt.node], tgt.path, tk, vals, smp.interpolation or "LINEAR"))
        if not chans:
            continue
        t0 = min(c[2][0] for c in chans)
        t1 = max(c[2][-1] for c in chans)
        dur = t1 - t0
        if fps is None:
            # the clip's own key spacing (median interval of its densest channel), snapped to a whole fps
            dense = max(chans, key=lambda c: len(c[2]))[2]
            steps = np.diff(dense)
            steps = steps[steps > 1e-6]
            rate = 1.0 / float(np.median(steps)) if len(steps) else 30.0
            if abs(rate - round(rate)) < 0.05 * rate / 24:
                rate = float(round(rate))
        else:
            rate = float(fps)
        if not np.isfinite(rate) or rate <= 0:
            raise d.fail(f"animation {anim.name or ai!r}: cannot derive a frame rate")
        # a uniform grid from the first key; the last frame may pass the last key by < 1 frame (held)
        F = max(int(np.ceil(dur * rate - 1e-6)) + 1, 1)
        times = t0 + np.arange(F) / rate if F > 1 else np.array([t0])
        T = np.broadcast_to(rest_t, (F, J, 3)).copy()
        R = np.broadcast_to(rest_r, (F, J, 4)).copy()
        S = np.broadcast_to(rest_s, (F, J, 3)).copy()
        for j, p, tk, vals, interp in chans:
            v = _sample_channel(tk, vals, interp, times, p)
            {"translation": T, "rotation": R, "scale": S}[p][:, j] = v
        clips.append(Clip(anim.name or f"animation_{ai}", rate, T[:, order], R[:, order], S[:, order]))

    meshes, skins = [], []
    for ni, n in enumerate(nodes):
        if n.mesh is None or n.skin != 0:
            continue
        gm = g.meshes[n.mesh]
        mname = gm.name or f"mesh_{n.mesh}"
        for pi, prim in enumerate(gm.primitives):
            at = prim.attributes
            if at.POSITION is None:
                continue
            if prim.mode not in (None, 4):
                continue  # only triangle lists
            P = d.accessor(at.POSITION).astype(np.float32)
            idx = (d.accessor(prim.indices)[:, 0].astype(np.uint32) if prim.indices is not None
                   else np.arange(len(P), dtype=np.uint32))
            if len(idx) % 3:
                raise d.fail(f"mesh {mname!r} primitive {pi}: {len(idx)} indices is not a multiple of 3")
            if len(idx) and idx.max() >= len(P):
                raise d.fail(f"mesh {mname!r} primitive {pi}: index {int(idx.max())} out of range")
            N = d.accessor(at.NORMAL).astype(np.float32) if at.NORMAL is not None else None
            UV = d.accessor(at.TEXCOORD_0).astype(np.float32) if getattr(at, "TEXCOORD_0", None) is not None else None
            jsets, wsets = [], []
            for k in range(8):
                ja, wa = getattr(at, f"JOINTS_{k}", None), getattr(at, f"WEIGHTS_{k}", None)
                if ja is None or wa is None:
                    break
                jsets.append(d.accessor(ja).astype(np.int64))
                wsets.append(d.accessor(wa).astype(np.float64))
            if not jsets:
                continue
            jj = np.concatenate(jsets, 1)
            ww = np.concatenate(wsets, 1)
            if (jj < 0).any() or (jj >= len(joints)).any():
                bad = jj[(jj < 0) | (jj >= len(joints))][0]
                raise d.fail(f"mesh {mname!r}: joint index {int(bad)} out of range for {len(joints)} skin joints")
            name = mname if len(gm.primitives) == 1 else f"{mname}/{pi}"
            base, k = name, 1
            while any(m.name == name for m in meshes):
                name = f"{base}#{k}"; k += 1
            meshes.append(Mesh(name, P, idx.reshape(-1, 3), N, UV, group=f"{mname}#{ni}", **_material(d, prim, len(P))))
            jn, wn = top_k_influences(skin_to_new[jj], ww, 4)
            skins.append(Skin(name, jn, wn))
    meta = {"format": "gltf", "unit_cm": 100.0, "up": "Y", "source_influences": int(max((len(s.weights[0]) for s in skins), default=0))}
    return Asset(sk, clips, meshes, skins, source=str(path), meta=meta)


def _topo(par):
    order, done = [], set()
    for i in range(len(par)):
        chain = []
        k = i
        while k >= 0 and k not in done:
            chain.append(k)
            k = par[k]
        for c in reversed(chain):
            done.add(c)
            order.append(c)
    return order


TEXTURE_MAX = 1024      # display textures are kept at most this size (pixels per side)


def _material(d, prim, V):
    """Display material of a primitive (glTF 2.0 §3.9): pbrMetallicRoughness.baseColorFactor (linear,
    given as display sRGB), baseColorTexture (an image in a buffer view, a data URI or a file next
    to the glTF) and COLOR_0 vertex colours (linear -> sRGB). Unreadable images are skipped."""
    out = {}
    g = d.g
    col = getattr(prim.attributes, "COLOR_0", None)
    if col is not None:
        c = d.accessor(col).astype(np.float64)
        if c.ndim == 2 and c.shape[1] in (3, 4) and len(c) == V:
            c[:, :3] = np.clip(c[:, :3], 0, 1) ** (1 / 2.2)
            out["vertex_colors"] = c.astype(np.float32)
    if prim.material is None or not g.materials or not 0 <= prim.material < len(g.materials):
        return out
    pbr = g.materials[prim.material].pbrMetallicRoughness
    if pbr is None:
        return out
    f = pbr.baseColorFactor
    if f is not None and len(f) == 4:
        f = np.clip(np.asarray(f, np.float64), 0, 1)
        out["color"] = np.append(f[:3] ** (1 / 2.2), f[3]).astype(np.float32)
    ti = pbr.baseColorTexture
    if ti is not None and getattr(ti, "index", None) is not None and getattr(ti, "texCoord", 0) in (0, None):
        img = _image(d, ti.index)
        if img is not None:
            out["texture"] = img
    return out


def _image(d, tex_index):
    import io
    import warnings
    g = d.g
    try:
        src = g.textures[tex_index].source
        im = g.images[src]
        if im.bufferView is not None:
            bv = g.bufferViews[im.bufferView]
            off = bv.byteOffset or 0
            data = d.buffer(bv.buffer)[off:off + bv.byteLength]
        elif im.uri and im.uri.startswith("data:"):
            data = base64.b64decode(im.uri.split(",", 1)[1])
        elif im.uri:
            from urllib.parse import unquote
            data = (d.path.parent / unquote(im.uri)).read_bytes()
        else:
            return None
        from PIL import Image
        pic = Image.open(io.BytesIO(bytes(data))).convert("RGBA")
        if max(pic.size) > TEXTURE_MAX:
            pic.thumbnail((TEXTURE_MAX, TEXTURE_MAX))
        return np.asarray(pic, np.uint8)
    except Exception as e:          # a missing or broken image only costs the texture
        warnings.warn(f"{d.path}: texture {tex_index} not loaded ({type(e).__name__}: {e})")
        return None
