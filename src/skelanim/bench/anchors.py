"""Issue 16's ozz-animation / ACL anchors and the ratio a row gets against them."""
from __future__ import annotations

# issue 16's table: ozz-animation 0.16 / ACL 2.1 on this machine class, one thread, SSE2 builds,
# 1000 characters x 67 joints (skin: 100 x 8,404 vertices, ns/vertex; compressed: cmu_01_01, ns/joint;
# compress: seconds). Rows at those sizes carry "anchor", "anchor_value" and "ratio" (skelanim / anchor).
ANCHORS = {"sample": ("ozz 0.16", 15.5), "blend": ("ozz 0.16", 5.5), "blend_nlerp": ("ozz 0.16", 5.5),
           "local_to_world": ("ozz 0.16", 7.5), "frame": ("ozz 0.16", 44.3), "skin": ("ozz 0.16", 4.4),
           "sample_compressed_clip": ("ACL 2.1", 14.7), "compress": ("ACL 2.1", 0.17),
           "compress_acl_scope": ("ACL 2.1", 0.17)}    # the same clip and error in ACL's own scope


def _anchor(r):
    a = ANCHORS.get(r["stage"])
    if a is None or r.get("backend") != "cpu":       # the anchors are one-thread CPU figures
        return r
    if r["stage"] == "skin":
        ok, v = r["characters"] == 100, r.get("ns_per_vertex")
    elif r["stage"] == "sample_compressed_clip":
        ok, v = r["characters"] == 1000 and str(r.get("skeleton", "")).startswith("cmu_01_01"), r.get("ns_per_joint")
    elif r["stage"] in ("compress", "compress_acl_scope"):
        ok, v = True, r.get("seconds")
    else:
        ok, v = r["characters"] == 1000 and r.get("skeleton") == "synthetic-67", r.get("ns_per_joint")
    if ok and v:
        r["anchor"], r["anchor_value"] = a
        r["ratio"] = round(v / a[1], 2)
    return r
