"""The joint map of retargeting: which target joint each source joint drives.

An explicit map first (``{"target": "source"}``), then identical names when the two rigs share most
names, then *roles* (hips, spine, chest, neck, head, and per side shoulder, upper arm, forearm,
hand, upper leg, lower leg, foot, toe) recognized from the common conventions (Mixamo
``mixamorig:*``, CMU/BVH ``Hips/LeftUpLeg``, UE mannequin ``thigh_l/calf_l``, Rigify/Blender
``thigh.L``, Reallusion ``CC_Base_L_Thigh``, 3ds Max Biped, the built-in character), then fuzzy name
matching (difflib) of what is left, on the same side. :func:`chain_joints` finds the unmapped target
joints inside a chain of mapped ones (a spine of another length). Also the hierarchy walks
retargeting shares (children, ancestors, descendants). :mod:`skelanim.retarget` uses the map.
"""
from __future__ import annotations

import difflib
import json
import re
from pathlib import Path

import numpy as np

from .errors import UsageError

__all__ = ["match_joints", "joint_role", "load_map", "chain_joints"]

_SIDES = ("l", "r")
# role -> name keys (normalized: lowercase, no separators, side and prefixes removed)


_ROLE_KEYS = {
    "hips": ("hips", "hip", "pelvis"),
    "spine": ("spine", "spine0", "spine01", "spine1", "lowerback", "abdomen", "waist", "spinelower"),
    "chest": ("chest", "spine2", "spine02", "spine3", "spine03", "upperchest", "torso", "spineupper"),
    "neck": ("neck", "neck01", "neck1", "necktwist01"),
    "head": ("head",),
    "shoulder": ("shoulder", "clavicle", "collar"),
    "upperarm": ("arm", "upperarm", "uparm", "humerus", "upperarm01"),
    "forearm": ("forearm", "lowerarm", "elbow", "forearm01"),
    "hand": ("hand", "wrist"),
    "upleg": ("upleg", "upperleg", "thigh", "leg01", "femur"),
    "leg": ("leg", "lowerleg", "calf", "shin", "knee", "leg02"),
    "foot": ("foot", "ankle", "foot01"),
    # 3ds Max Biped: Toe0, its end Toe0Nub (ozz's Biped: FootThumb1 -> Toe0Nub); Mixamo's Toe_End
    "toe": ("toe", "toebase", "ball", "toes", "foot02", "toe0", "toe01", "toe1", "footthumb", "footthumb1",
            "toe0nub", "toenub", "toeend"),
}


_SIDED = {"shoulder", "upperarm", "forearm", "hand", "upleg", "leg", "foot", "toe"}


_KEY_ROLE = {k: r for r, ks in _ROLE_KEYS.items() for k in ks}


def _split(name: str):
    """(side 'l'/'r'/'', key) of a joint name."""
    n = str(name)
    n = re.split(r"[:|]", n)[-1]                               # namespaces: mixamorig:Hips, Armature|Hips
    n = re.sub(r"(?i)^(mixamorig\d*|cc_base_|def[-_]|org[-_]|bip\d*[ _]?|b_|rl_)", "", n)
    n = re.sub(r"_\d+$", "", n)                                # Fox: b_LeftLeg01_015
    side = ""
    m = re.match(r"(?i)^(left|right)(.*)$", n) or re.match(r"(?i)^(.*?)[_.\s-]?(left|right)$", n)
    if m:
        g = m.groups()
        word = g[0] if g[0].lower() in ("left", "right") else g[1]
        rest = g[1] if g[0].lower() in ("left", "right") else g[0]
        side, n = word[0].lower(), rest
    else:
        m = re.match(r"^([LR])[_.\s-](.+)$", n) or re.match(r"^(.+?)[_.\s-]([LlRr])$", n)
        if m:
            a, b = m.groups()
            side, n = ((a, b) if len(a) == 1 else (b, a))
            side = side.lower()
        else:
            m = re.match(r"^([LR])([A-Z].*)$", n)               # CMU LHipJoint, LThumb
            if m:
                side, n = m.group(1).lower(), m.group(2)
    key = re.sub(r"[^a-z0-9]", "", n.lower())
    return side, key


def joint_role(name: str) -> str | None:
    """The role of a joint name ("hips", "l_upperarm", ...) or None."""
    side, key = _split(name)
    role = _KEY_ROLE.get(key)
    if role is None:
        return None
    if role in _SIDED:
        return f"{side}_{role}" if side else None
    return None if side else role


def _roles(sk, with_chain=False):
    """role -> joint index, the first (shallowest) joint of each role; ``with_chain``: also the
    spine chain's joints between its first (spine) and last (chest) joint."""
    depth = np.zeros(sk.num_joints, int)
    for j, p in enumerate(sk.parents.tolist()):
        depth[j] = 0 if p < 0 else depth[p] + 1
    out, chain = {}, []
    for j in np.argsort(depth, kind="stable"):
        r = joint_role(sk.names[j])
        if r in ("spine", "chest"):
            chain.append(int(j))
        elif r is not None and r not in out:
            out[r] = int(j)
    if chain:                    # the spine chain: its first joint is the spine, its last the chest
        out["spine"] = chain[0]
        if len(chain) > 1:
            out["chest"] = chain[-1]
    return (out, chain[1:-1]) if with_chain else out


def load_map(path) -> dict:
    """An explicit joint map from JSON: ``{"target joint": "source joint", ...}``."""
    p = Path(path)
    if not p.exists():
        raise UsageError("no such file (the --map joint map)", p)
    if p.is_dir():
        raise UsageError("is a directory, expected a JSON joint map", p)
    try:
        d = json.loads(p.read_text())
    except OSError as e:
        raise UsageError(f"cannot read the joint map: {e.strerror or e}", p) from None
    except ValueError as e:
        raise UsageError(f"the joint map is not valid JSON: {e}", p) from None
    if not isinstance(d, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in d.items()):
        raise UsageError('the joint map must be a JSON object {"target joint": "source joint"}', p)
    return d


def match_joints(source, target, mapping=None, fuzzy=0.75):
    """Map target joints to source joints (skeletons). Returns ``(pairs, report)``: ``pairs``
    {target index: source index}; ``report`` rows ``{"target", "source", "how"}`` with how in
    explicit / name / role / fuzzy, plus unmapped target joints (source None)."""
    sn, tn = list(source.names), list(target.names)
    pairs, how = {}, {}
    for t, s in (mapping or {}).items():
        if t not in tn:
            raise UsageError(f"joint map: the target has no joint {t!r}")
        if s not in sn:
            raise UsageError(f"joint map: the source has no joint {s!r}")
        pairs[tn.index(t)] = sn.index(s); how[tn.index(t)] = "explicit"
    shared = set(sn) & set(tn)
    if len(shared) >= 0.8 * min(len(sn), len(tn)):
        for j, n in enumerate(tn):
            if j not in pairs and n in shared and sn.index(n) not in pairs.values():
                pairs[j] = sn.index(n); how[j] = "name"
    (rs, mid_s), (rt, mid_t) = _roles(source, True), _roles(target, True)
    for r, j in rt.items():
        if j not in pairs and r in rs and rs[r] not in pairs.values():
            pairs[j] = rs[r]; how[j] = "role"
    if fuzzy:                    # (the spine chains' inner joints are interpolated, not matched)
        used = set(pairs.values()) | set(mid_s)
        left = {i: _split(n) for i, n in enumerate(sn) if i not in used}
        for j, n in enumerate(tn):
            if j in pairs or j in mid_t:
                continue
            side, key = _split(n)
            cands = {f"{k}": i for i, (sd, k) in left.items() if sd == side and k}
            best = difflib.get_close_matches(key, list(cands), n=1, cutoff=fuzzy) if key else []
            if best:
                i = cands[best[0]]
                pairs[j] = i; how[j] = "fuzzy"
                left.pop(i)
    report = [{"target": tn[j], "source": sn[pairs[j]] if j in pairs else None, "how": how.get(j)}
              for j in range(len(tn))]
    for j, (path, i, f) in chain_joints(source, target, pairs).items():
        report[j].update(source=sn[path[i + (f >= 0.5)]], how="chain",
                         chain=[sn[path[0]], sn[path[-1]], round(float(f + i), 4)])
    return pairs, report


def _kids(sk):
    out = [[] for _ in range(sk.num_joints)]
    for j, p in enumerate(sk.parents.tolist()):
        if p >= 0:
            out[p].append(j)
    return out


def chain_joints(source, target, pairs):
    """Unmapped target joints on a chain between two mapped joints: ``{target joint: (source path,
    i, f)}``. A target joint k qualifies when it has a mapped ancestor a and a unique nearest mapped
    descendant b whose source joint lies below a's; the source path runs from ``pairs[a]`` down to
    ``pairs[b]``. k sits at the fraction u of the target chain a -> b by rest bone length and is
    driven from the point at the same fraction of the source path: between path[i] and path[i+1]
    at the fraction f (a 3-joint spine onto a 5-joint spine and back). Chains with as many joints
    pair them in order (f = 0)."""
    ts, ss = target, source
    pt, ps = ts.rest_world()[:, :3, 3].astype(np.float64), ss.rest_world()[:, :3, 3].astype(np.float64)
    mapped = set(pairs)
    out = {}
    for k in range(ts.num_joints):
        if k in mapped:
            continue
        up = [a for a in _ancestors(ts, k) if a in mapped]
        b = _chain_child(ts, k, mapped)
        if not up or b is None:
            continue
        a = up[0]
        sa, sb = pairs[a], pairs[b]
        if sa not in _ancestors(ss, sb):
            continue
        tpath = [b] + [x for x in _ancestors(ts, b) if x not in _ancestors(ts, a) and x != a] + [a]
        tpath = tpath[::-1]                                  # a ... k ... b
        spath = ([sb] + [x for x in _ancestors(ss, sb) if x not in _ancestors(ss, sa) and x != sa] + [sa])[::-1]
        lt = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pt[tpath], axis=0), axis=-1))])
        ls = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ps[spath], axis=0), axis=-1))])
        ut = lt / lt[-1] if lt[-1] > 1e-9 else np.linspace(0, 1, len(tpath))
        us = ls / ls[-1] if ls[-1] > 1e-9 else np.linspace(0, 1, len(spath))
        if len(tpath) == len(spath):                 # as many joints: one to one, in order
            out[k] = (spath, tpath.index(k), 0.0)
            continue
        u = float(ut[tpath.index(k)])
        i = int(np.clip(np.searchsorted(us, u, side="right") - 1, 0, len(spath) - 2))
        seg = us[i + 1] - us[i]
        f = float(np.clip((u - us[i]) / seg, 0.0, 1.0)) if seg > 1e-12 else 0.0
        out[k] = (spath, i, f)
    return out




def _chain_child(sk, j, mapped):
    """The nearest mapped descendant of j when it is unique along the first level that has one."""
    kids = [k for k in range(sk.num_joints) if sk.parents[k] == j]
    found = []
    frontier = kids
    while frontier and not found:
        found = [k for k in frontier if k in mapped]
        frontier = [k for f in frontier if f not in mapped for k in range(sk.num_joints) if sk.parents[k] == f]
    return found[0] if len(found) == 1 else None


def _toward(sk, a, d):
    """The child of joint a on the path to its descendant d (d itself if not a descendant)."""
    k = d
    while k >= 0 and int(sk.parents[k]) != a:
        k = int(sk.parents[k])
    return k if k >= 0 else d


def _descendants(sk, j):
    """Every joint below joint j (parents come first: one pass)."""
    out, inside = [], {j}
    for k in range(j + 1, sk.num_joints):
        if int(sk.parents[k]) in inside:
            inside.add(k); out.append(k)
    return out


def _ancestors(sk, j):
    out = []
    p = int(sk.parents[j])
    while p >= 0:
        out.append(p); p = int(sk.parents[p])
    return out
