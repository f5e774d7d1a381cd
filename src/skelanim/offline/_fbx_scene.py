"""FBX worker (child process): the scene as ufbx loads it, and keeping its wrappers alive.

ufbx 0.0.5's Python wrappers crash when a temporary element wrapper is collected and then reached
again, so every wrapper the worker touches goes through :func:`keep` (alive until ``os._exit``).
:class:`SceneInfo` decides which nodes become joints; :func:`fail` reports a file the worker cannot
use (``ERROR: <problem>``, exit 3)."""
from __future__ import annotations

import os
import sys

import numpy as np


KEEP = []  # every ufbx wrapper we touch stays alive until os._exit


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
    except MemoryError:
        fail(out_of_memory())
    except Exception as e:  # ufbx.Error and friends
        if "out of memory" in str(e).lower():
            fail(out_of_memory())
        fail(f"{_what_failed(path)} (ufbx: {e})")


MEMORY_ENV = "SKELANIM_FBX_MEMORY_BYTES"     # the worker's memory cap (the parent sets it: fbx.memory_cap)


def out_of_memory(cap=None):
    """The message of a worker past its memory cap (``cap`` bytes; None: this process's ``MEMORY_ENV``)."""
    cap = int(os.environ.get(MEMORY_ENV, "0") or 0) if cap is None else int(cap)
    size = f"{cap / 2**30:.1f} GiB" if cap >= 2**30 else f"{cap / 2**20:.0f} MiB" if cap >= 2**20 else f"{cap} bytes"
    return (f"the FBX file needs more memory than the parser's cap of {size} ({MEMORY_ENV}; "
            f"by default three quarters of this machine's memory)")


def _what_failed(path):
    """An FBX header (binary or ASCII) whose body ufbx cannot read is a damaged FBX file; anything
    else is not an FBX file at all."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError:
        return "not a valid FBX file"
    if head.startswith(b"Kaydara FBX Binary") or head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"; FBX"):
        return "truncated or corrupt FBX file"
    return "not an FBX file (no FBX header)"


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


INTERNAL = "(internal)"       # the name ufbx gives the stack it makes for an old file's own curves


def authored_stacks(stacks):
    """The anim stacks a user made: without the zero-length ``(internal)`` stack (and layer) ufbx
    adds beside the takes of an old file (3ds Max 7's FBX 5000 lists one take, "Take 001", and ufbx
    reports a second stack, one key long, that no take of the file names); kept when it is the only one."""
    for st in stacks:
        keep(st)
    own = [st for st in stacks if not (st.name == INTERNAL and float(st.time_end) <= float(st.time_begin)
                                       and all(keep(L).name == INTERNAL for L in keep(list(st.layers))))]
    return keep(own if own else stacks)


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
        self.stacks = authored_stacks(keep(list(scene.anim_stacks)))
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
