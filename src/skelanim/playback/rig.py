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
from .controls import check_layer_weight


def _joint(skeleton, j, what="IK"):
    """Joint index of ``j`` (a name or an index), or a DataError naming it (unknown names suggest
    the closest ones: :meth:`Skeleton.index`)."""
    import numbers
    if isinstance(j, str):
        try:
            return skeleton.index(j)
        except DataError as e:
            raise DataError(f"{what}: {e.problem}") from None
    J = skeleton.num_joints
    if isinstance(j, (bool, np.bool_)) or not isinstance(j, numbers.Integral):
        raise DataError(f"{what}: a joint is chosen by name or index, got {j!r}")
    if not 0 <= int(j) < J:
        raise DataError(f"{what}: joint {int(j)} out of range: the skeleton has {J} joints (0..{J - 1})")
    return int(j)


def _is_below(parents, upper, lower):
    """Whether joint ``upper`` is a strict ancestor of ``lower``."""
    k = int(parents[lower])
    while k >= 0:
        if k == upper:
            return True
        k = int(parents[k])
    return False


def _ancestry(skeleton, j, k=6):
    """The joints above ``j``, nearest first, for a message."""
    names, out, p = skeleton.names, [], int(skeleton.parents[j])
    while p >= 0 and len(out) < k:
        out.append(names[p])
        p = int(skeleton.parents[p])
    if not out:
        return f"{names[j]!r} is a root"
    return f"the joints above {names[j]!r} are " + " <- ".join(out) + (" <- ..." if p >= 0 else "")


def _points(value, n, what, allow_none=False, finite_only=True):
    """(n, 3) float64 (a copy) from (3,) or (n, 3), or a DataError naming ``what``."""
    if value is None and allow_none:
        return None
    try:
        a = np.asarray(value, np.float64)
        a = np.broadcast_to(a, (n, 3)).copy() if a.ndim <= 2 and a.shape[-1:] == (3,) else None
    except (TypeError, ValueError):
        a = None
    if a is None:
        raise DataError(f"{what}: a 3-vector (3,) or one per character ({n}, 3), got "
                        f"{np.shape(value) if not isinstance(value, str) else repr(value)}")
    if finite_only and not np.isfinite(a).all():
        rows = np.nonzero(~np.isfinite(a).all(1))[0]
        raise DataError(f"{what} must be finite: NaN or inf for characters "
                        f"{', '.join(map(str, rows[:8]))}{', ...' if len(rows) > 8 else ''}")
    return a


def _vector3(value, what, nonzero=False):
    """A (3,) float64 finite vector (non-zero when asked), or a DataError naming ``what``."""
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        a = None
    if a is not None and a.shape == (3,) and not np.isfinite(a).all():
        raise DataError(f"{what} must be finite, got {tuple(a.tolist())}")
    if a is None or a.shape != (3,) or (nonzero and not np.any(a)):
        raise DataError(f"{what}: a finite{' non-zero' if nonzero else ''} 3-vector, got {value!r}")
    return a


def _per_char(value, n, what):
    try:
        return np.broadcast_to(np.asarray(value, np.float64), (n,)).copy()
    except ValueError:
        raise DataError(f"{what}: one value or one per character ({n}), got shape {np.shape(value)}") from None


class IKRig:
    def __init__(self, skeleton, n):
        self.skeleton, self.n = skeleton, n
        self.jobs = []
        self.enabled = True
        self.feet = None
        self.backend = "auto"          # "numpy": the NumPy reference solvers (tests compare the two)

    # -- jobs
    def add_two_bone(self, start, mid, end, target=None, pole=(0.0, 0.0, 1.0), weight=1.0, soft=1.0) -> int:
        """A two-bone job (joint names or indices): ``start`` must be an ancestor of ``mid`` and
        ``mid`` of ``end`` (hip → knee → ankle; joints between them, e.g. twist bones, are allowed:
        the solver turns start and mid, which must carry mid and end with them). target / pole
        (N, 3) or (3,) in world space, finite (None: no target yet, the job waits for ``set``);
        ``weight`` (N,) or one, in [0, 1]; ``soft`` in (0, 1]. Each is checked here: a DataError
        naming the argument, and no job is added."""
        check_layer_weight(weight, "IK weight")
        sk = self.skeleton
        names = ("start", "mid", "end")
        js = tuple(_joint(sk, j, f"add_two_bone {nm}") for j, nm in zip((start, mid, end), names))
        for (a, na), (b, nb) in (((js[0], "start"), (js[1], "mid")), ((js[1], "mid"), (js[2], "end"))):
            if not _is_below(sk.parents, a, b):
                raise DataError(f"add_two_bone: {nb} {sk.names[b]!r} is not below {na} {sk.names[a]!r}: start, mid "
                                f"and end must each be an ancestor of the next (start -> mid -> end down one chain); "
                                f"{_ancestry(sk, b)}")
        sf = _per_char(soft, self.n, "add_two_bone soft")
        if not ((sf > 0) & (sf <= 1)).all():
            raise DataError(f"add_two_bone soft must lie in (0, 1], got {float(sf[~((sf > 0) & (sf <= 1))][0])}")
        job = {"kind": "two_bone", "joints": js,
               "target": _points(target, self.n, "add_two_bone target", allow_none=True),
               "pole": _points(pole, self.n, "add_two_bone pole"),
               "weight": _per_char(weight, self.n, "IK weight"), "soft": soft, "on": True}
        self.jobs.append(job)
        return len(self.jobs) - 1

    def add_aim(self, chain, weights=None, target=None, forward=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0),
                pole=(0.0, 1.0, 0.0), weight=1.0) -> int:
        """An aim (look-at) job over ``chain`` (base → tip joint names), per-joint ``weights`` (K,)
        (default: rising to 1 at the tip); forward / up are the tip's local axes; ``weight`` in [0, 1]."""
        check_layer_weight(weight, "IK weight")
        sk = self.skeleton
        if isinstance(chain, (str, int, np.integer)):
            chain = [chain]
        js = [_joint(sk, j, "add_aim chain") for j in chain]
        if not js:
            raise DataError("add_aim: the chain needs at least one joint (base -> tip)")
        for a, b in zip(js, js[1:]):
            if not _is_below(sk.parents, a, b):
                raise DataError(f"add_aim: chain joint {sk.names[b]!r} is not below {sk.names[a]!r}: each joint of the "
                                f"chain (base -> tip) must be an ancestor of the next; "
                                f"{_ancestry(sk, b)}")
        w = np.linspace(1.0 / len(js), 1.0, len(js)) if weights is None else np.asarray(weights, np.float64)
        if w.shape != (len(js),):
            raise DataError(f"aim chain of {len(js)} joints needs {len(js)} weights, got {w.shape}")
        check_layer_weight(w, "aim chain weight")
        pol = None if pole is None else (_vector3(pole, "add_aim pole") if np.shape(pole) == (3,)
                                         else _points(pole, self.n, "add_aim pole"))
        self.jobs.append({"kind": "aim", "joints": tuple(js), "chain_weights": w,
                          "target": _points(target, self.n, "add_aim target", allow_none=True),
                          "forward": _vector3(forward, "add_aim forward", nonzero=True),
                          "up": _vector3(up, "add_aim up", nonzero=True), "pole": pol,
                          "weight": _per_char(weight, self.n, "IK weight"), "on": True})
        return len(self.jobs) - 1

    def set(self, job, target=None, weight=None, pole=None, on=None):
        """Change job ``job``'s target / weight (in [0, 1]) / pole / on switch; None keeps it. Each
        is checked (finite targets and poles, (3,) or (N, 3)) before any changes."""
        import numbers
        if isinstance(job, bool) or not isinstance(job, numbers.Integral) or not 0 <= int(job) < len(self.jobs):
            raise DataError(f"IK set: no job {job!r}: the rig has {len(self.jobs)} "
                            f"({'0..' + str(len(self.jobs) - 1) if self.jobs else 'add_two_bone / add_aim return their ids'})")
        j = self.jobs[int(job)]
        new = {}
        if weight is not None:
            check_layer_weight(weight, "IK weight")
            new["weight"] = _per_char(weight, self.n, "IK weight")
        if target is not None:
            new["target"] = _points(target, self.n, "IK set target")
        if pole is not None:
            new["pole"] = (_vector3(pole, "IK set pole") if j["kind"] == "aim" and np.shape(pole) == (3,)
                           else _points(pole, self.n, "IK set pole"))
        j.update(new)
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
        when given). Two-bone jobs run from one set of world matrices (disjoint chains, e.g. the
        legs; it is recomputed first for a job whose chain lies below a joint an earlier job turned),
        then the aim chains, each in one kernel (:func:`~skelanim.runtime.ik.aim_chain`);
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
            if stale & self._upstream(j):       # a chain below (or on) one corrected before: current matrices
                world = pose_to_world(sk, pose, out=out, backend="numpy" if be == "numpy" else "auto")
                stale.clear()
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
                      j["forward"], j["up"], None if j["pole"] is None else dir_model(np.broadcast_to(j["pole"], (self.n, 3))),
                      j["weight"],
                      backend=be)
            stale.update(j["joints"])
        if stale:
            world = pose_to_world(sk, pose, out=out, backend="numpy" if be == "numpy" else "auto")
        return world

    def _upstream(self, job):
        """The joints whose correction would make a job's inputs stale: every ancestor of (and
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
    (built-in, Mixamo / CMU BVH, ...): (legs or None, chain or None); only chains whose joints
    hang from one another in order (as ``add_two_bone`` / ``add_aim`` require)."""
    names = set(skeleton.names)
    lower = {n.lower(): n for n in skeleton.names}

    def get(n):
        return n if n in names else lower.get(n.lower())

    def chain(c):        # every name found, each joint an ancestor of the next (what the IK jobs take)
        if not all(c):
            return False
        ids = [skeleton.index(x) for x in c]
        return all(_is_below(skeleton.parents, a, b) for a, b in zip(ids, ids[1:]))
    legs = None
    for pat in _LEGS:
        cand = [tuple(get(p.format(s=s, S=S)) for p in pat) for s, S in (("l", "Left"), ("r", "Right"))]
        if all(chain(c) for c in cand):
            legs = cand
            break
    look = None
    for pat in _LOOK:
        c = tuple(get(p) for p in pat)
        if chain(c):
            look = c
            break
    return legs, look
