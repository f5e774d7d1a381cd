"""The glTF node forest as the importer reads it: node TRS (or ``matrix``), parents (a forest, no
cycles), the nodes that matter with their ancestors, unique joint names, parent-first order."""
from __future__ import annotations

import numpy as np

from ..errors import HierarchyError
from ..math import mat_to_trs, qnormalize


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
