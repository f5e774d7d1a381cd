"""FBX worker (child process): animated user-defined properties (``<node>.<property>``) as float
curves, resampled within the same tolerance as the joints."""
from __future__ import annotations

import numpy as np

from ._fbx_resample import MIN_SPAN, STEP_EPS
from ._fbx_scene import keep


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
