"""Child-process side of the FBX importer (see fbx.py). Usage:

    python -m skelanim.offline._fbx_worker import PATH OUT.npz TOL
    python -m skelanim.offline._fbx_worker reference PATH OUT.npz STACK T1,T2,...
    python -m skelanim.offline._fbx_worker joints PATH OUT.npz STACK T1,T2,...

Prints ``ERROR: <problem>`` and exits 3 on a file it cannot use.

Everything is read from ufbx's own model of the scene: its local TRS (``evaluate_transform``: curves,
extrapolation, layers composed), its inheritance modes, its rest world matrices, its skin clusters and
blend channels. Clips are resampled adaptively against that evaluation (see ``resample``).

Its parts: ``_fbx_scene`` (loading, the scene's joints, keeping ufbx wrappers alive),
``_fbx_resample`` (ufbx's evaluation and the adaptive key rows), ``_fbx_curves`` (user property
curves), ``_fbx_meshes`` (materials, UVs, mesh parts); this module turns them into the npz the
parent reads (``do_import``) and ufbx's reference evaluation for tests (``do_reference``; ``do_joints``
for the joints alone, world and local).
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

# the worker's parts, one idea each; their names stay importable from here
from ._fbx_curves import USER_DEFINED, _refine_curve, user_curves  # noqa: F401
from ._fbx_meshes import (_diffuse, compact, fan_corners, material_texture, mesh_material,  # noqa: F401
                          mesh_parts, mesh_uvs, split_vertices, texture_entry)
from ._fbx_resample import (AXIS_REACH, MAX_ROUNDS, MIN_SPAN, STEP_EPS, Evaluator, cat,  # noqa: F401
                            curve_times, eval_locals, eval_morphs, interpolate, resample, take)
from ._fbx_scene import (KEEP, MEMORY_ENV, SceneInfo, fail, keep, load, mat, node_names,  # noqa: F401
                         out_of_memory, v3)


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
                        # per-offset weights (Blender writes a shape key's vertex group in the
                        # channel's FullWeights, and its importer reads them back so; not in the
                        # FBX standard, and ufbx's own vertex offsets leave them out): offset x weight
                        ow = np.array(list(keep(shape.offset_weights)), np.float64)
                        if len(ow) == len(ov):
                            d[ov] *= ow[:, None]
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
                # evaluates them (ufbx_get_blend_vertex_offset: each keyframe's effective weight at
                # the evaluated channel weights times its shape's offsets), each offset times its
                # per-offset weight where the file has them (Blender's FullWeights, read back so
                # by Blender's importer; ufbx's own sum leaves them out)
                per_v = np.array([v3(v) for v in keep(em.vertices)]).reshape(-1, 3)
                for bd in bds:
                    for ch in keep(list(keep(bd).channels)):
                        for kf in keep(list(keep(ch).keyframes)):
                            shape = keep(keep(kf).shape)
                            ov = np.array(keep(shape.offset_vertices), np.int64)
                            if not len(ov):
                                continue
                            off = np.array([v3(x) for x in keep(shape.position_offsets)]).reshape(-1, 3)
                            ow = np.array(list(keep(shape.offset_weights)), np.float64)
                            if len(ow) == len(ov):
                                off = off * ow[:, None]
                            np.add.at(per_v, ov, kf.effective_weight * off)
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


def do_joints(path, out, stack, times):
    """ufbx's own evaluation of the joints alone (no skinning), at absolute times: every node's
    world matrix (``world`` (n, nodes, 4, 4)) and local TRS (``local_t`` (n, nodes, 3), ``local_r``
    (n, nodes, 4) x, y, z, w, ``local_s`` (n, nodes, 3)), from ``ufbx.evaluate_scene``; ``names``."""
    import ufbx
    scene = load(path)
    si = SceneInfo(scene)
    anim = keep(keep(si.stacks[int(stack)]).anim)
    times = [float(t) for t in times.split(",") if t]
    W, T, R, S = [], [], [], []
    for t in times:
        ev = keep(ufbx.evaluate_scene(scene, anim, t))
        en = [keep(n) for n in keep(list(ev.nodes))]
        W.append([mat(keep(n.node_to_world)) for n in en])
        loc = [keep(n.local_transform) for n in en]
        T.append([v3(keep(x.translation)) for x in loc])
        R.append([[q.x, q.y, q.z, q.w] for q in (keep(x.rotation) for x in loc)])
        S.append([v3(keep(x.scale)) for x in loc])
    with open(out, "wb") as f:
        np.savez(f, world=np.array(W), local_t=np.array(T), local_r=np.array(R), local_s=np.array(S),
                 names=np.array(si.names))


def _cap_memory():
    """Cap this process's data memory (RLIMIT_DATA: heap and private mappings) at the parent's
    ``MEMORY_ENV`` bytes, so a file that makes the parser allocate without end fails here, with a
    message, instead of swapping the machine or meeting the kernel's out-of-memory killer."""
    cap = int(os.environ.get(MEMORY_ENV, "0") or 0)
    if cap > 0:
        try:
            import resource
            soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
            if hard != resource.RLIM_INFINITY:
                cap = min(cap, hard)
            if soft == resource.RLIM_INFINITY or cap < soft:
                resource.setrlimit(resource.RLIMIT_DATA, (cap, hard))
        except (ImportError, ValueError, OSError):
            pass
    return cap


def main(argv):
    try:
        import traceback          # what the work below imports: loaded before the cap
        import ufbx  # noqa: F401
        from skelanim.offline.fbx import length_scale  # noqa: F401
        from skelanim.skeleton import Skeleton  # noqa: F401
        np.ones((2, 2)) @ np.ones((2, 2))      # the BLAS library's buffers (allocated at first use)
    except ImportError as e:
        fail(f"import failed ({type(e).__name__}: {e})")
    _cap_memory()
    try:
        mode, path, out = argv[:3]
        if mode == "import":
            do_import(path, out, float(argv[3]) if len(argv) > 3 else 1e-4)
        elif mode == "reference":
            do_reference(path, out, argv[3], argv[4])
        elif mode == "joints":
            do_joints(path, out, argv[3], argv[4])
        else:
            fail(f"unknown mode {mode}")
    except SystemExit:
        raise
    except MemoryError:
        fail(out_of_memory())
    except BaseException as e:  # report, never hang or dump a traceback to the user
        traceback.print_exc()
        fail(f"import failed ({type(e).__name__}: {e})")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
