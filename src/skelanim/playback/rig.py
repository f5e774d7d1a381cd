"""IK jobs of a layer stack, run after the blended pose and before skinning (batched over N).

``IKRig`` holds two-bone and aim jobs with per-character targets, poles and weights in *world*
space (the character's root-motion transform is undone first), and the feet-on-ground example:
:meth:`IKRig.plant_feet` keeps each foot on a ground height field (ground alignment: the body is
lowered to the lower foot's ground, each leg's two-bone IK puts its foot on its own) and locks a
foot in the world while it is in contact (foot locking: no sliding during the stance).
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..runtime import Pose, pose_to_world
from ..runtime.ik import two_bone_apply, aim_chain
from .schedule import check_layer_weight


def _joint(skeleton, j):
    return skeleton.index(j) if isinstance(j, str) else int(j)


class IKRig:
    def __init__(self, skeleton, n):
        self.skeleton, self.n = skeleton, n
        self.jobs = []
        self.enabled = True
        self.feet = None
        self.backend = "auto"          # "numpy": the NumPy reference solvers (tests compare the two)

    # -- jobs
    def add_two_bone(self, start, mid, end, target=None, pole=(0.0, 0.0, 1.0), weight=1.0, soft=1.0) -> int:
        """A two-bone job (joint names or indices); target / pole (N, 3) or (3,) in world space;
        ``weight`` (N,) or one, in [0, 1] (else a DataError naming it)."""
        check_layer_weight(weight, "IK weight")
        sk = self.skeleton
        self.jobs.append({"kind": "two_bone", "joints": (_joint(sk, start), _joint(sk, mid), _joint(sk, end)),
                          "target": None if target is None else np.broadcast_to(np.asarray(target, np.float64), (self.n, 3)).copy(),
                          "pole": np.broadcast_to(np.asarray(pole, np.float64), (self.n, 3)).copy(),
                          "weight": np.broadcast_to(np.asarray(weight, np.float64), (self.n,)).copy(), "soft": soft,
                          "on": True})
        return len(self.jobs) - 1

    def add_aim(self, chain, weights=None, target=None, forward=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0),
                pole=(0.0, 1.0, 0.0), weight=1.0) -> int:
        """An aim (look-at) job over ``chain`` (base → tip joint names), per-joint ``weights`` (K,)
        (default: rising to 1 at the tip); forward / up are the tip's local axes; ``weight`` in [0, 1]."""
        check_layer_weight(weight, "IK weight")
        sk = self.skeleton
        js = [_joint(sk, j) for j in chain]
        w = np.linspace(1.0 / len(js), 1.0, len(js)) if weights is None else np.asarray(weights, np.float64)
        if w.shape != (len(js),):
            raise DataError(f"aim chain of {len(js)} joints needs {len(js)} weights, got {w.shape}")
        self.jobs.append({"kind": "aim", "joints": tuple(js), "chain_weights": w,
                          "target": None if target is None else np.broadcast_to(np.asarray(target, np.float64), (self.n, 3)).copy(),
                          "forward": np.asarray(forward, np.float64), "up": np.asarray(up, np.float64),
                          "pole": np.asarray(pole, np.float64),
                          "weight": np.broadcast_to(np.asarray(weight, np.float64), (self.n,)).copy(), "on": True})
        return len(self.jobs) - 1

    def set(self, job, target=None, weight=None, pole=None, on=None):
        """Change job ``job``'s target / weight (in [0, 1]) / pole / on switch; None keeps it."""
        if weight is not None:
            check_layer_weight(weight, "IK weight")
        j = self.jobs[job]
        if target is not None:
            j["target"] = np.broadcast_to(np.asarray(target, np.float64), (self.n, 3)).copy()
        if weight is not None:
            j["weight"] = np.broadcast_to(np.asarray(weight, np.float64), (self.n,)).copy()
        if pole is not None:
            j["pole"] = np.broadcast_to(np.asarray(pole, np.float64), (self.n, 3)).copy()
        if on is not None:
            j["on"] = bool(on)

    def plant_feet(self, legs, ground=None, lock=True, contact=None, forward=(0.0, 0.0, 1.0), up="Y",
                   max_slip=None):
        """Feet on the ground: ``legs`` = [(hip, knee, ankle), ...]; ``ground(x, z) -> height`` (world,
        arrays; default flat 0); ``lock`` holds a foot's world position while its animated height is
        under ``contact`` (default: the rest pose's ankle height + 3 % of the skeleton's size) and the
        animated foot stays within ``max_slip`` of it (default 10 % of the size; beyond, it re-plants)."""
        sk = self.skeleton
        ids = [self.add_two_bone(*leg, pole=forward) for leg in legs]
        ankles = [self.jobs[i]["joints"][2] for i in ids]
        u = 2 if str(up).upper() == "Z" else 1
        rest = sk.rest_world()
        h0 = np.array([rest[a, u, 3] for a in ankles], np.float64)
        c = h0 + 0.03 * sk.height() if contact is None else np.broadcast_to(np.asarray(contact, np.float64), h0.shape)
        self.feet = {"jobs": ids, "ankles": ankles, "ground": ground, "lock": lock, "contact": c, "up": u,
                     "locked": np.zeros((self.n, len(ids)), bool), "where": np.zeros((self.n, len(ids), 3)),
                     "max_slip": 0.1 * sk.height() if max_slip is None else float(max_slip)}
        return ids

    # -- evaluation
    def active(self):
        return self.enabled and any(j["on"] for j in self.jobs)

    def solve(self, pose: Pose, root=None, root_joint=0, out=None):
        """Apply every job to ``pose`` (N, J) in place; ``root`` (N, 4, 4) the characters' world
        transforms (targets are in world space). Returns the model-space world matrices (in ``out``
        when given). Two-bone jobs (disjoint chains, e.g. the legs) run from one set of world
        matrices, then the aim chains, each in one kernel (:func:`~skelanim.runtime.ik.aim_chain`);
        world matrices are recomputed only where a correction made them stale, and once at the end.
        ``backend`` ("auto" / "numpy"): the compiled kernels or the NumPy reference."""
        sk = self.skeleton
        inv = None if root is None else np.linalg.inv(root.astype(np.float64))

        def to_model(p):
            if inv is None:
                return p
            return np.einsum("nij,nj->ni", inv[:, :3, :3], p) + inv[:, :3, 3]

        def dir_model(v):
            return v if inv is None else np.einsum("nij,nj->ni", inv[:, :3, :3], v)

        be = self.backend
        world = pose_to_world(sk, pose, out=out, backend="numpy" if be == "numpy" else "auto")
        if self.feet is not None:
            shift = self._feet_targets(pose, world, root, to_model, root_joint)
            if sk.parents[root_joint] < 0:       # the body moved along up: every joint alike
                world[:, :, self.feet["up"], 3] += shift[:, None].astype(world.dtype)
            else:
                world = pose_to_world(sk, pose, out=out, backend="numpy" if be == "numpy" else "auto")
        stale = set()                        # joints corrected since ``world`` was computed
        legs = [j for j in self.jobs if j["on"] and j["target"] is not None and j["kind"] == "two_bone"]
        for j in legs:
            s, m, e = j["joints"]
            two_bone_apply(world, pose.rotations, s, m, e, to_model(j["target"]), dir_model(j["pole"]), j["weight"],
                           j["soft"], backend=be)
            stale.update((s, m))
        for j in self.jobs:
            if not j["on"] or j["target"] is None or j["kind"] == "two_bone":
                continue
            if stale & self._upstream(j):
                world = pose_to_world(sk, pose, out=out, backend="numpy" if be == "numpy" else "auto")
                stale.clear()
            aim_chain(sk, world, pose, j["joints"], to_model(j["target"]), j["chain_weights"],
                      j["forward"], j["up"], dir_model(np.broadcast_to(j["pole"], (self.n, 3))), j["weight"],
                      backend=be)
            stale.update(j["joints"])
        if stale:
            world = pose_to_world(sk, pose, out=out, backend="numpy" if be == "numpy" else "auto")
        return world

    def _upstream(self, job):
        """The joints whose correction would make an aim job's inputs stale: every ancestor of (and
        every joint on) its chain's path."""
        if "upstream" not in job:
            par = self.skeleton.parents
            up = set()
            for j in job["joints"]:
                k = int(j)
                while k >= 0 and k not in up:
                    up.add(k)
                    k = int(par[k])
            job["upstream"] = frozenset(up)
        return job["upstream"]

    def _feet_targets(self, pose, world, root, to_model, root_joint):
        f = self.feet
        u = f["up"]
        N = self.n
        ank = np.stack([world[:, a, :3, 3] for a in f["ankles"]], 1).astype(np.float64)    # (N, K, 3) model
        anim_h = ank[..., u]
        if root is not None:
            ank_w = np.einsum("nij,nkj->nki", root[:, :3, :3].astype(np.float64), ank) + root[:, None, :3, 3]
        else:
            ank_w = ank.copy()
        horiz = [i for i in range(3) if i != u]
        tw = ank_w.copy()
        contact = anim_h < f["contact"][None]
        if f["lock"]:                       # a foot in contact stays where it touched down
            slip = np.linalg.norm((f["where"] - tw)[..., horiz], axis=-1) > f["max_slip"]
            start = contact & (~f["locked"] | slip)
            f["where"][start] = tw[start]
            f["locked"] = contact
            tw = np.where(f["locked"][..., None], f["where"], tw)
        # each foot at its animated height above the ground under its target
        g = np.zeros(anim_h.shape) if f["ground"] is None else np.asarray(
            f["ground"](tw[..., horiz[0]], tw[..., horiz[1]]), np.float64)
        tw[..., u] = anim_h + g
        # ground alignment: the body goes down (or up) to the lower foot's ground
        shift = g.min(1)
        pose.translations[:, root_joint, u] += shift.astype(np.float32)
        for k, job in enumerate(f["jobs"]):
            self.jobs[job]["target"] = tw[:, k]
        return shift


_LEGS = [("thigh_{s}", "shin_{s}", "foot_{s}"), ("{S}UpLeg", "{S}Leg", "{S}Foot"),
         ("{S}Thigh", "{S}Calf", "{S}Foot"), ("{S}_UpperLeg", "{S}_LowerLeg", "{S}_Foot")]
_LOOK = [("spine2", "neck", "head"), ("Spine1", "Neck", "Head"), ("Spine", "Neck", "Head"), ("Chest", "Neck", "Head")]


def find_legs_and_head(skeleton):
    """Leg chains [(hip, knee, ankle), ...] and a look-at chain by common naming conventions
    (built-in, Mixamo / CMU BVH, ...): (legs or None, chain or None)."""
    names = set(skeleton.names)
    lower = {n.lower(): n for n in skeleton.names}

    def get(n):
        return n if n in names else lower.get(n.lower())
    legs = None
    for pat in _LEGS:
        cand = [tuple(get(p.format(s=s, S=S)) for p in pat) for s, S in (("l", "Left"), ("r", "Right"))]
        if all(all(c) for c in cand):
            legs = cand
            break
    look = None
    for pat in _LOOK:
        c = tuple(get(p) for p in pat)
        if all(c):
            look = c
            break
    return legs, look
