"""A spec-exact glTF 2.0 evaluator for tests, written from the specification, sharing no code with
skelanim's importer (plain json / struct / NumPy; loops where the spec reads as a loop).

- §4.4 GLB container, §3.6 accessors (byte stride, normalized integers, sparse substitution),
- §3.5.3 node TRS / matrix, world matrix = parent world @ local,
- §3.11 animation samplers at any time: STEP, LINEAR (slerp for rotations, shortest path),
  CUBICSPLINE (Appendix C: Hermite, tangents scaled by the key interval, rotations normalized);
  before the first key a channel holds its first value, after the last key its last,
- §3.7.2.4 morph targets: p + sum_i w_i * delta_i (weights: channel, else node, else mesh, else 0),
- §3.7.3 skinning: sum_i w_i * World(joint_i) @ IBM_i @ p (weights normalized to sum 1, as
  renderers do with files whose weights do not; the mesh node's own transform is ignored);
  unskinned meshes: World(node) @ p.
"""
from __future__ import annotations

import base64
import bisect
import json
import math
import struct
from pathlib import Path

import numpy as np

_FMT = {5120: ("b", 1), 5121: ("B", 1), 5122: ("h", 2), 5123: ("H", 2), 5125: ("I", 4), 5126: ("f", 4)}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _normalize_int(v, ctype):
    # glTF 2.0 §3.11 table "normalized integers": f = max(c / (2^(n-1) - 1), -1) signed, c / (2^n - 1) unsigned
    return {5120: np.maximum(v / 127.0, -1.0), 5121: v / 255.0, 5122: np.maximum(v / 32767.0, -1.0),
            5123: v / 65535.0}.get(ctype, v)


class GltfReference:
    def __init__(self, path):
        self.path = Path(path)
        raw = self.path.read_bytes()
        self.bin = None
        if raw[:4] == b"glTF":
            _, _, total = struct.unpack("<4sII", raw[:12])
            pos, chunks = 12, []
            while pos < total:
                n, kind = struct.unpack("<II", raw[pos:pos + 8])
                chunks.append((kind, raw[pos + 8:pos + 8 + n]))
                pos += 8 + n
            self.json = json.loads(chunks[0][1].decode("utf-8"))
            for kind, body in chunks[1:]:
                if kind == 0x004E4942:
                    self.bin = body
        else:
            self.json = json.loads(raw.decode("utf-8"))
        j = self.json
        self.nodes = j.get("nodes", [])
        self.parent = {}
        for i, n in enumerate(self.nodes):
            for c in n.get("children", []):
                self.parent[c] = i
        self._buffers = {}
        self._accessors = {}
        self._samplers = {}

    # ------------------------------------------------------------------ data
    def buffer(self, i):
        if i not in self._buffers:
            b = self.json["buffers"][i]
            uri = b.get("uri")
            if uri is None:
                data = self.bin
            elif uri.startswith("data:"):
                data = base64.b64decode(uri[uri.index(",") + 1:])
            else:
                data = (self.path.parent / uri).read_bytes()
            self._buffers[i] = data
        return self._buffers[i]

    def _read(self, view_i, offset, count, ncomp, ctype, stride=None):
        fmt, size = _FMT[ctype]
        view = self.json["bufferViews"][view_i]
        data = self.buffer(view["buffer"])
        base = view.get("byteOffset", 0) + offset
        stride = stride or view.get("byteStride") or size * ncomp
        out = np.empty((count, ncomp), np.float64)
        row = struct.Struct("<" + fmt * ncomp)
        for i in range(count):
            out[i] = row.unpack_from(data, base + i * stride)
        return out

    def accessor(self, i):
        """(count, components) float64, normalized integers mapped to [-1, 1] / [0, 1] (cached)."""
        if i not in self._accessors:
            self._accessors[i] = self._accessor(i)
            self._accessors[i].flags.writeable = False
        return self._accessors[i]

    def _accessor(self, i):
        a = self.json["accessors"][i]
        nc, ct, count = _NC[a["type"]], a["componentType"], a["count"]
        if "bufferView" in a:
            v = self._read(a["bufferView"], a.get("byteOffset", 0), count, nc, ct)
        else:
            v = np.zeros((count, nc))
        sp = a.get("sparse")
        if sp:
            idx = self._read(sp["indices"]["bufferView"], sp["indices"].get("byteOffset", 0), sp["count"], 1,
                             sp["indices"]["componentType"], stride=_FMT[sp["indices"]["componentType"]][1])[:, 0]
            val = self._read(sp["values"]["bufferView"], sp["values"].get("byteOffset", 0), sp["count"], nc, ct,
                             stride=_FMT[ct][1] * nc)
            for k, r in zip(idx.astype(int), val):
                v[k] = r
        if a.get("normalized"):
            v = _normalize_int(v, ct)
        return v

    # ------------------------------------------------------------------ animation
    @staticmethod
    def _quat_mat(q):
        x, y, z, w = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    @staticmethod
    def _slerp(a, b, t):
        d = float(np.dot(a, b))
        sgn = 1.0 if d >= 0 else -1.0
        ang = math.acos(min(abs(d), 1.0))
        if ang < 1e-9:
            q = (1 - t) * a + t * sgn * b
        else:
            q = math.sin(ang * (1 - t)) / math.sin(ang) * a + sgn * math.sin(ang * t) / math.sin(ang) * b
        return q / np.linalg.norm(q)

    def _sampler(self, anim, sampler_i, path):
        key = (id(anim), sampler_i)
        if key not in self._samplers:
            s = anim["samplers"][sampler_i]
            tk = self.accessor(s["input"])[:, 0]
            out = self.accessor(s["output"])
            interp = s.get("interpolation", "LINEAR")
            n = len(tk)
            a_in = b_out = None
            if interp == "CUBICSPLINE":
                v = out.reshape(n, 3, -1)
                a_in, val, b_out = v[:, 0], v[:, 1], v[:, 2]
            else:
                val = out.reshape(n, -1)
            if path == "rotation" and interp != "CUBICSPLINE":
                # rotation keys are unit quaternions (animation.channel.target: "XYZW unit quaternion");
                # files that store them a little off (SimpleSkin: |q| = 1.0002) mean the normalized rotation
                val = val / np.linalg.norm(val, axis=1, keepdims=True)
            self._samplers[key] = (list(map(float, tk)), interp, val, a_in, b_out)
        return self._samplers[key]

    def sampler_value(self, anim, sampler_i, path, t):
        tk, interp, val, a_in, b_out = self._sampler(anim, sampler_i, path)
        n = len(tk)
        rot = path == "rotation"
        if t <= tk[0] or n == 1:
            r = val[0]
        elif t >= tk[-1]:
            r = val[-1]
        else:
            k = bisect.bisect_right(tk, t) - 1          # the last key at or before t
            td = tk[k + 1] - tk[k]
            u = (t - tk[k]) / td
            if interp == "STEP":
                r = val[k]
            elif interp == "LINEAR":
                r = self._slerp(val[k], val[k + 1], u) if rot else (1 - u) * val[k] + u * val[k + 1]
            else:
                u2, u3 = u * u, u * u * u
                r = ((2 * u3 - 3 * u2 + 1) * val[k] + td * (u3 - 2 * u2 + u) * b_out[k]
                     + (-2 * u3 + 3 * u2) * val[k + 1] + td * (u3 - u2) * a_in[k + 1])
        if rot:
            r = r / np.linalg.norm(r)
        return np.array(r, np.float64)

    def animation_start(self, ai):
        an = self.json["animations"][ai]
        return min(float(self.accessor(s["input"])[0, 0]) for s in an["samplers"])

    def _overrides(self, ai, t):
        ov = {}
        if ai is None:
            return ov
        an = self.json["animations"][ai]
        for ch in an["channels"]:
            tg = ch["target"]
            if "node" not in tg:
                continue
            ov[(tg["node"], tg["path"])] = self.sampler_value(an, ch["sampler"], tg["path"], t)
        return ov

    def local_matrix(self, i, ov):
        n = self.nodes[i]
        if "matrix" in n:
            return np.array(n["matrix"], np.float64).reshape(4, 4).T
        T = ov.get((i, "translation"), np.array(n.get("translation", [0, 0, 0]), float))
        R = ov.get((i, "rotation"), np.array(n.get("rotation", [0, 0, 0, 1]), float))
        S = ov.get((i, "scale"), np.array(n.get("scale", [1, 1, 1]), float))
        m = np.eye(4)
        m[:3, :3] = self._quat_mat(np.asarray(R) / np.linalg.norm(R)) @ np.diag(S)
        m[:3, 3] = T
        return m

    def world_matrices(self, ai, t):
        """World matrix of every node (N, 4, 4) at source time ``t`` of animation ``ai`` (None: rest)."""
        ov = self._overrides(ai, t)
        W = {}

        def world(i):
            if i not in W:
                loc = self.local_matrix(i, ov)
                W[i] = loc if i not in self.parent else world(self.parent[i]) @ loc
            return W[i]
        return np.array([world(i) for i in range(len(self.nodes))]), ov

    def morph_weights(self, node_i, ov):
        n = self.nodes[node_i]
        mesh = self.json["meshes"][n["mesh"]]
        m = len(mesh["primitives"][0].get("targets", []))
        if (node_i, "weights") in ov:
            return ov[(node_i, "weights")].reshape(-1)[:m]
        return np.array(n.get("weights", mesh.get("weights", [0.0] * m)), float)

    def primitive_positions(self, node_i, prim_i, ov, draco_decode=None):
        """Bind-space positions of a primitive with its morph targets applied (V, 3)."""
        n = self.nodes[node_i]
        prim = self.json["meshes"][n["mesh"]]["primitives"][prim_i]
        ext = prim.get("extensions", {}).get("KHR_draco_mesh_compression")
        if ext is not None:
            attrs = draco_decode(self, ext)
            p = np.asarray(attrs["POSITION"], float)
        else:
            attrs = None
            p = self.accessor(prim["attributes"]["POSITION"])
        w = self.morph_weights(node_i, ov) if prim.get("targets") else []
        for wi, tg in zip(w, prim.get("targets", [])):
            if "POSITION" in tg:
                p = p + wi * self.accessor(tg["POSITION"])
        return p, attrs

    def vertices(self, ai, t, node_i, prim_i, draco_decode=None, state=None):
        """World positions (V, 3) of one primitive at source time ``t`` of animation ``ai``.

        ``state``: the (world matrices, overrides) of ``world_matrices(ai, t)``, if already computed."""
        W, ov = state if state is not None else self.world_matrices(ai, t)
        p, attrs = self.primitive_positions(node_i, prim_i, ov, draco_decode)
        n = self.nodes[node_i]
        ph = np.concatenate([p, np.ones((len(p), 1))], 1)
        prim = self.json["meshes"][n["mesh"]]["primitives"][prim_i]
        if "skin" not in n or "JOINTS_0" not in prim["attributes"]:
            return (ph @ W[node_i].T)[:, :3]
        skin = self.json["skins"][n["skin"]]
        joints = skin["joints"]
        if "inverseBindMatrices" in skin:
            ibm = self.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
        else:
            ibm = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
        mats = np.array([W[joints[k]] @ ibm[k] for k in range(len(joints))])
        jj, ww = [], []
        k = 0
        while f"JOINTS_{k}" in prim["attributes"]:
            get = (lambda name: attrs[name]) if attrs is not None and f"JOINTS_{k}" in attrs else \
                (lambda name: self.accessor(prim["attributes"][name]))
            jj.append(np.asarray(get(f"JOINTS_{k}")).astype(int)); ww.append(np.asarray(get(f"WEIGHTS_{k}"), float))
            k += 1
        jj, ww = np.concatenate(jj, 1), np.concatenate(ww, 1)
        ww = ww / ww.sum(1, keepdims=True)
        out = np.zeros((len(p), 4))
        for c in range(jj.shape[1]):
            out += ww[:, c:c + 1] * np.einsum("vij,vj->vi", mats[jj[:, c]], ph)
        return out[:, :3]
