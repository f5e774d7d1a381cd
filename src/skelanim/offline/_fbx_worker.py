"""Child-process side of the FBX importer (see fbx.py). Usage:

    python -m skelanim.offline._fbx_worker import PATH OUT.npz FPS
    python -m skelanim.offline._fbx_worker reference PATH OUT.npz STACK T1,T2,...

Prints ``ERROR: <problem>`` and exits 3 on a file it cannot use.
"""
from __future__ import annotations

import json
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
    except Exception as e:  # ufbx.Error and friends
        fail(f"not a valid FBX file ({type(e).__name__}: {e})")


def skeleton_nodes(scene):
    nodes = keep(list(scene.nodes))
    ids = {keep(n).element_id: i for i, n in enumerate(nodes)}
    parent = []
    for n in nodes:
        p = keep(n.parent)
        parent.append(-1 if p is None else ids[p.element_id])
    clusters = keep(list(scene.skin_clusters))
    wanted = set()
    for i, n in enumerate(nodes):
        if keep(n.bone) is not None:
            wanted.add(i)
    for c in clusters:
        b = keep(c.bone_node)
        if b is not None:
            wanted.add(ids[b.element_id])
    root = ids[keep(scene.root_node).element_id]
    sel = set()
    for i in wanted:
        k = i
        while k >= 0 and k != root and k not in sel:
            sel.add(k)
            k = parent[k]
    sel = sorted(sel)
    return nodes, ids, parent, sel, clusters


def joint_names(nodes, sel):
    names, seen = [], set()
    for i in sel:
        nm = nodes[i].name or f"node_{i}"
        if nm in seen:
            nm = f"{nm}_{i}"
        seen.add(nm)
        names.append(nm)
    return names


def _diffuse(mt):
    """Diffuse colour x factor of an FBX material (RGBA), or None when the file sets neither."""
    f = keep(mt.fbx)
    dc, df = keep(f.diffuse_color), keep(f.diffuse_factor)
    if not dc.has_value and not df.has_value:
        return None
    v = keep(dc.value_vec4)
    c = [float(v.x), float(v.y), float(v.z)] if dc.has_value else [1.0, 1.0, 1.0]
    k = float(keep(df.value_vec4).x) if df.has_value else 1.0
    return [min(max(x * k, 0.0), 1.0) for x in c] + [1.0]


def mesh_material(m, V, vidx, arrays, k):
    """Display colours of a mesh: one material's diffuse colour (returned), several materials' colours
    per vertex (from the faces using it), and colour set 0 as vertex colours (corners averaged per
    control point). Vertex colours go to ``arrays[f"mesh{k}_vcol"]`` (V, 4)."""
    mats = keep(list(m.materials))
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
            vcol = np.where(n > 0, acc / np.maximum(n, 1), 1.0)
    if len(mats) > 1 and all(c is not None for c in cols):
        fm = np.array(keep(list(m.face_material)), np.int64) if m.face_material is not None else np.zeros(0, np.int64)
        faces = keep(m.faces)
        if len(fm) == len(faces):
            per = np.ones((V, 4))
            table = np.array(cols, np.float64)
            for fi, face in enumerate(faces):          # offline import, not a hot path
                b, n = face.index_begin, face.num_indices
                if 0 <= fm[fi] < len(table):
                    per[vidx[b:b + n]] = table[fm[fi]]
            vcol = per if vcol is None else vcol * per
            cols = [None]
    if vcol is not None:
        arrays[f"mesh{k}_vcol"] = np.clip(vcol, 0, 1)
    return cols[0] if len(cols) == 1 else None


def do_import(path, out, fps):
    import ufbx
    scene = load(path)
    nodes, ids, parent, sel, clusters = skeleton_nodes(scene)
    if not sel:
        fail("has no skeleton (no bone nodes and no skin clusters)")
    pos = {n: i for i, n in enumerate(sel)}
    settings = keep(scene.settings)
    scene_fps = float(settings.frames_per_second) or 30.0
    rate = float(fps) if fps and float(fps) > 0 else scene_fps
    names = joint_names(nodes, sel)
    par, rt, rr, rs = [], [], [], []
    for k, i in enumerate(sel):
        n = nodes[i]
        par.append(pos.get(parent[i], -1))
        t = n.local_transform
        rt.append(v3(t.translation)); rr.append([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]); rs.append(v3(t.scale))
    J = len(sel)
    modes = [int(nodes[i].inherit_mode) for i in sel]   # 0 normal, 1 ignore parent scale, 2 componentwise
    # rest world for joints without a cluster
    from skelanim.math import trs_to_mat, invert_affine
    local = trs_to_mat(np.array(rt), np.array(rr), np.array(rs))
    world = np.zeros_like(local)
    done = [False] * J

    def w(k):
        if not done[k]:
            world[k] = local[k] if par[k] < 0 else w(par[k]) @ local[k]
            done[k] = True
        return world[k]
    for k in range(J):
        w(k)
    ibm = invert_affine(world)
    for c in clusters:
        b = keep(c.bone_node)
        if b is not None and ids[b.element_id] in pos:
            ibm[pos[ids[b.element_id]]] = np.linalg.inv(mat(c.bind_to_world))
    arrays = {"scale_compensate": np.array([m == 1 for m in modes], np.uint8), "parents": np.array(par, np.int64), "rest_t": np.array(rt), "rest_r": np.array(rr),
              "rest_s": np.array(rs), "inverse_bind": ibm}
    clips_info = []
    stacks = keep(list(scene.anim_stacks))
    sel_nodes = [nodes[i] for i in sel]
    for si, st in enumerate(stacks):
        anim = keep(st.anim)
        t0, t1 = float(st.time_begin), float(st.time_end)
        F = max(int(round((t1 - t0) * rate)) + 1, 1)
        times = t0 + np.arange(F) / rate
        T = np.zeros((F, J, 3)); R = np.zeros((F, J, 4)); S = np.zeros((F, J, 3))
        for f, t in enumerate(times):
            for k, n in enumerate(sel_nodes):
                tr = ufbx.evaluate_transform(anim, n, float(t))
                T[f, k] = v3(tr.translation)
                q = tr.rotation
                R[f, k] = [q.x, q.y, q.z, q.w]
                S[f, k] = v3(tr.scale)
        arrays[f"clip{si}_t"], arrays[f"clip{si}_r"], arrays[f"clip{si}_s"] = T, R, S
        clips_info.append({"name": st.name or f"stack_{si}", "fps": rate, "start": t0, "end": t1})
    meshes_info = []
    max_infl = 0
    for mi, m in enumerate(keep(list(scene.meshes))):
        deformers = keep(list(m.skin_deformers))
        if not deformers:
            continue
        sd = deformers[0]
        cl = keep(list(sd.clusters))
        V = int(m.num_vertices)
        verts = np.array([v3(v) for v in keep(m.vertices)], np.float64).reshape(-1, 3)
        vidx = np.array(keep(m.vertex_indices), np.int64)
        tris = []
        for face in keep(m.faces):
            b, n = face.index_begin, face.num_indices
            for k in range(1, n - 1):
                tris.append((vidx[b], vidx[b + k], vidx[b + k + 1]))
        W = np.zeros((V, max(len(cl), 1)))
        jmap = np.zeros(max(len(cl), 1), np.int64)
        to_model = None
        for ci, c in enumerate(cl):
            b = keep(c.bone_node)
            if b is None or ids[b.element_id] not in pos:
                continue
            jmap[ci] = pos[ids[b.element_id]]
            vv = np.array(keep(c.vertices), np.int64)
            ww = np.array(keep(c.weights), np.float64)
            if len(vv) and vv.max() >= V:
                fail(f"skin cluster {c.name!r} references vertex {int(vv.max())} of {V}")
            np.add.at(W[:, ci], vv, ww)
            if to_model is None and len(vv):
                to_model = mat(c.bind_to_world) @ mat(c.geometry_to_bone)
        if to_model is None:
            continue
        max_infl = max(max_infl, int((W > 0).sum(1).max(initial=0)))
        P = (to_model[:3, :3] @ verts.T).T + to_model[:3, 3]
        k = len(meshes_info)
        order = np.argsort(-W, axis=1, kind="stable")[:, :8]
        arrays[f"mesh{k}_p"] = P
        arrays[f"mesh{k}_tri"] = np.array(tris, np.int64).reshape(-1, 3)
        arrays[f"mesh{k}_joints"] = jmap[order]
        arrays[f"mesh{k}_weights"] = np.take_along_axis(W, order, 1)
        inst = keep(list(m.instances))
        color = mesh_material(m, V, vidx, arrays, k)
        meshes_info.append({"name": (inst[0].name if inst and inst[0].name else m.name) or f"mesh_{mi}",
                            "mesh_index": mi, **({"color": color} if color is not None else {})})
    axes = settings.axes
    info = {"names": names, "clips": clips_info, "meshes": meshes_info, "scene_fps": scene_fps,
            "unit_meters": float(settings.unit_meters or 0.01),
            "axes": [axes.right.name, axes.up.name, axes.front.name], "max_influences": max_infl,
            "componentwise_scale": [names[k] for k, m in enumerate(modes) if m == 2]}
    arrays["info"] = np.array(json.dumps(info))
    with open(out, "wb") as f:
        np.savez(f, **arrays)


def do_reference(path, out, stack, times):
    import ufbx
    scene = load(path)
    nodes, ids, parent, sel, clusters = skeleton_nodes(scene)
    stacks = keep(list(scene.anim_stacks))
    anim = keep(stacks[int(stack)].anim)
    times = [float(t) for t in times.split(",") if t]
    worlds, skinned = [], []
    sel_ids = [nodes[i].element_id for i in sel]
    mesh_index = None
    for mi, m in enumerate(keep(list(scene.meshes))):
        if keep(list(m.skin_deformers)):
            mesh_index = mi
            break
    for t in times:
        ev = keep(ufbx.evaluate_scene(scene, anim, t, evaluate_skinning=True))
        en = keep(list(ev.nodes))
        by_id = {keep(n).element_id: n for n in en}
        worlds.append([mat(by_id[e].node_to_world) for e in sel_ids])
        if mesh_index is not None:
            em = keep(list(ev.meshes))[mesh_index]
            sp = keep(em.skinned_position)
            vals = np.array([v3(v) for v in keep(sp.values)])
            idx = np.array(keep(sp.indices), np.int64)
            vidx = np.array(keep(em.vertex_indices), np.int64)
            V = int(em.num_vertices)
            per_v = np.zeros((V, 3))
            per_v[vidx] = vals[idx]
            skinned.append(per_v)
    arr = {"world": np.array(worlds), "names": np.array(joint_names(nodes, sel))}
    if skinned:
        arr["skinned"] = np.array(skinned)
    with open(out, "wb") as f:
        np.savez(f, **arr)


def main(argv):
    try:
        mode, path, out = argv[:3]
        if mode == "import":
            do_import(path, out, float(argv[3]) if len(argv) > 3 else 0)
        elif mode == "reference":
            do_reference(path, out, argv[3], argv[4])
        else:
            fail(f"unknown mode {mode}")
    except SystemExit:
        raise
    except BaseException as e:  # report, never hang or dump a traceback to the user
        fail(f"import failed ({type(e).__name__}: {e})")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
