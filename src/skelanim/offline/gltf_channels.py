"""Animation channels of a glTF file as :class:`~.gltf_sampling.Channel` curves on joints and morph
weight columns, each with the tolerance that keeps every joint within :data:`CURVE_TOLERANCE` of
the skeleton size when a CUBICSPLINE curve is resampled; and a clip's nominal frame rate."""
from __future__ import annotations

import numpy as np

from .gltf_sampling import Channel


# CUBICSPLINE curves are resampled until the reconstruction is within this fraction of the
# skeleton's size (joint positions, by a conservative local bound per channel)
CURVE_TOLERANCE = 1e-5
_TRS = ("translation", "rotation", "scale")
_WIDTH = {"translation": 3, "rotation": 4, "scale": 3}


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


def _nominal_rate(times):
    """A representative key rate for a non-uniform clip (its median key spacing, near-whole snapped)."""
    steps = np.diff(times)
    steps = steps[steps > 1e-6]
    if not len(steps):
        return 30.0
    rate = 1.0 / float(np.median(steps))
    return float(round(rate)) if abs(rate - round(rate)) < 0.05 * rate / 24 else rate
