"""Animation channels of a glTF file as :class:`~.gltf_sampling.Channel` curves on joints and morph
weight columns (CUBICSPLINE ones are followed within :data:`.gltf_curves.CURVE_TOLERANCE` of the
length scale by :func:`.gltf_curves.curve_rows`); and a clip's nominal frame rate."""
from __future__ import annotations

import numpy as np

from .gltf_curves import CURVE_TOLERANCE  # noqa: F401  (importable from here, as before)
from .gltf_sampling import Channel


_TRS = ("translation", "rotation", "scale")
_WIDTH = {"translation": 3, "rotation": 4, "scale": 3}


def _channels(d, an, label, node_joint, node_cols):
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
