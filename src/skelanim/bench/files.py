"""Rows of file work on a real BVH: import, convert, package open and load."""
from __future__ import annotations


from .timing import _best, _row
from .compression import _shared_bvh


def io_rows(quick=False):
    """Import / convert / package-open times on a real BVH when the shared assets are present."""
    from pathlib import Path
    rows = []
    cand = _shared_bvh()
    if cand is None:
        return rows
    try:
        from ..offline.bvh import load_bvh
        from ..package.assets import save_package, load_package
    except ImportError:
        return rows
    import tempfile
    asset = load_bvh(cand)
    J = asset.skeleton.num_joints
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "x.spu"
        rows.append(_row("import_bvh", "cpu", 1, J, 0, _best(lambda: load_bvh(cand), budget_s=0.5, min_reps=2)))
        rows.append(_row("convert_bvh", "cpu", 1, J, 0,
                         _best(lambda: save_package(load_bvh(cand), out), budget_s=0.5, min_reps=2)))
        from ..package import Package
        from ..builtin import character
        small = Path(d) / "small.spu"
        save_package(character(), small)

        def open_toc(p):
            with Package.open(p):
                pass
        rows.append(_row("open_package_toc", "cpu", 1, J, 0, _best(lambda: open_toc(out), budget_s=0.3)))
        rows.append(_row("load_package", "cpu", 1, J, 0, _best(lambda: load_package(out), budget_s=0.3)))
        rows.append(_row("open_package_toc", "cpu", 1, 22, 0, _best(lambda: open_toc(small), budget_s=0.3)))
        rows.append(_row("load_package", "cpu", 1, 22, 0, _best(lambda: load_package(small), budget_s=0.3)))
        sizes = {cand.name: out.stat().st_size, "builtin": small.stat().st_size}
    for r in rows:
        r["skeleton"] = cand.name if r["joints"] == J else "builtin"
        r["ns_per_joint"] = None          # a whole file read or written: per joint it means nothing
        if r["stage"] in ("open_package_toc", "load_package"):
            r["bytes"] = sizes[r["skeleton"]]
    glb = cand.parent.parent / "gltf" / "RobotExpressive_raylib.glb"      # start-up of a 1.6 MB GLB (issue 10)
    if glb.exists():
        from ..offline.gltf import load_gltf
        g = load_gltf(glb)
        r = _row("import_gltf", "cpu", 1, g.skeleton.num_joints, sum(m.num_vertices for m in g.meshes),
                 _best(lambda: load_gltf(glb), budget_s=0.5, min_reps=2))
        r["skeleton"], r["bytes"] = glb.name, glb.stat().st_size
        r["ns_per_joint"] = r["ns_per_vertex"] = None
        rows.append(r)
    return rows
