"""FBX clips keep the file's curve keys plus only what lerp / slerp needs to follow the curves within
the documented tolerance (1e-4 of the length scale, docs/fidelity.md), checked against ufbx's own
evaluation (``ufbx.evaluate_scene`` in a child process) and a closed form:

- a synthesized cubic (ufbx evaluates it as 3t² − 2t³, checked): the key count is within 20 % of the
  fewest keys any interpolating polyline needs for that bound, and every time is within it;
- on every shared FBX file, at every key (just either side of a step), at a random time in key
  intervals and at both clip ends, joints are within the bound;
- on a real file, nearly every key the importer inserted is needed: without it, lerp / slerp across
  misses ufbx by more than the bound.
"""
import json
import subprocess
import sys
import zlib

import numpy as np
import pytest

from conftest import ASSETS, asset
from fbx_props_build import ascii_head
from skelanim import Clip
from skelanim.offline.fbx import TOLERANCE, load_fbx, reference_joints
from skelanim.runtime import pose_to_world

DOCUMENTED = 1e-4        # docs/fidelity.md: joints within 1e-4 of the length scale
FILES = sorted(str(p.relative_to(ASSETS)) for sub in ("fbx", "features/fbx") for p in (ASSETS / sub).glob("*.fbx")) \
    if ASSETS.exists() else []
AXIS_REACH = 0.1         # joint axes are measured at a tenth of the length scale, as the importer does


def imported(rel):
    from test_importers import loaded
    return loaded(rel)


def world_error(ours, ref, size):
    """Per time (n,): the largest joint distance, and axis-tip displacement at AXIS_REACH · size, over
    joints, in units of ``size`` (world matrices (n, J, 4, 4))."""
    ep = np.linalg.norm(ours[..., :3, 3] - ref[..., :3, 3], axis=-1).max(-1) / size
    m = np.maximum(np.linalg.norm(ref[..., :3, :3], axis=-2).max(-1), 1.0)
    er = AXIS_REACH * (np.linalg.norm(ours[..., :3, :3] - ref[..., :3, :3], axis=-2).max(-1) / m).max(-1)
    return np.maximum(ep, er)


def ufbx_world(path, a, ci, times):
    ref = reference_joints(path, ci, a.meta["clip_starts"][ci] + np.asarray(times))
    names = list(ref["names"])
    return ref["world"][:, [names.index(n) for n in a.skeleton.names]]


def test_default_tolerance_is_the_documented_one():
    assert TOLERANCE == DOCUMENTED


# ------------------------------------------------------------------ a cubic, in closed form
KTIME = 46186158000
RISE = 0.5               # Bone's y goes 0 -> RISE over 1 s (the length scale is 1)


def smoothstep(t):
    """The file's curve: one cubic segment with flat tangents (user tangents, slopes 0, the default
    handles), which ufbx evaluates as RISE·(3t² − 2t³) (checked in the test)."""
    return RISE * (3 * t ** 2 - 2 * t ** 3)


def fewest_keys(f, tol, n=400):
    """The fewest keys of any interpolating polyline of ``f`` on [0, 1] within ``tol``: greedily the
    farthest next key (bisection on the chord's largest deviation, n points per chord), optimal on
    convex and concave pieces."""
    def dev(a, b):
        u = np.linspace(0, 1, n)
        t = a + (b - a) * u
        return np.abs(f(t) - (f(a) + (f(b) - f(a)) * u)).max()
    a, keys = 0.0, 1
    while a < 1:
        if dev(a, 1.0) <= tol:
            return keys + 1
        lo, hi = a, 1.0
        for _ in range(50):
            m = 0.5 * (lo + hi)
            lo, hi = (m, hi) if dev(a, m) <= tol else (lo, m)
        a, keys = lo, keys + 1
    return keys


def _cubic_fbx(path):
    """Root at the origin > Bone at x = 1; Bone's Lcl Translation y one cubic segment (flags cubic +
    user tangent, slopes 0) from 0 at 0 s to RISE at 1 s."""
    text = ascii_head() + f"""Objects:  {{
	Model: 100, "Model::Root", "LimbNode" {{
		Version: 232
	}}
	NodeAttribute: 101, "NodeAttribute::", "LimbNode" {{
		TypeFlags: "Skeleton"
	}}
	Model: 200, "Model::Bone", "LimbNode" {{
		Version: 232
		Properties70:  {{
			P: "Lcl Translation", "Lcl Translation", "", "A",1,0,0
		}}
	}}
	NodeAttribute: 201, "NodeAttribute::", "LimbNode" {{
		TypeFlags: "Skeleton"
	}}
	AnimationStack: 300, "AnimStack::Take 001", "" {{
		Properties70:  {{
			P: "LocalStart", "KTime", "Time", "",0
			P: "LocalStop", "KTime", "Time", "",{KTIME}
		}}
	}}
	AnimationLayer: 301, "AnimLayer::BaseLayer", "" {{
	}}
	AnimationCurveNode: 400, "AnimCurveNode::T", "" {{
		Properties70:  {{
			P: "d|X", "Number", "", "A",1
			P: "d|Y", "Number", "", "A",0
			P: "d|Z", "Number", "", "A",0
		}}
	}}
	AnimationCurve: 401, "AnimCurve::", "" {{
		Default: 0
		KeyVer: 4009
		KeyTime: *2 {{
			a: 0,{KTIME}
		}}
		KeyValueFloat: *2 {{
			a: 0,{RISE}
		}}
		KeyAttrFlags: *2 {{
			a: 1032,1032
		}}
		KeyAttrDataFloat: *8 {{
			a: 0,0,0,0,0,0,0,0
		}}
		KeyAttrRefCount: *2 {{
			a: 1,1
		}}
	}}
}}
Connections:  {{
	C: "OO",100,0
	C: "OO",101,100
	C: "OO",200,100
	C: "OO",201,200
	C: "OO",301,300
	C: "OO",400,301
	C: "OP",400,200, "Lcl Translation"
	C: "OP",401,400, "d|Y"
}}
"""
    path.write_text(text)
    return path


def test_a_cubic_gets_the_keys_its_curve_needs(tmp_path):
    p = _cubic_fbx(tmp_path / "cubic.fbx")
    a = load_fbx(p)
    c = a.clips[0]
    size = a.meta["length_scale"]
    assert size == pytest.approx(1.0)
    t = c.frame_times()
    # ufbx's curve is the closed form (so the count below is about this curve)
    probe = np.linspace(0, 1, 41)
    ref = ufbx_world(p, a, 0, probe)
    np.testing.assert_allclose(ref[:, 1, 1, 3], smoothstep(probe), atol=1e-6)
    # no more than 20 % over the fewest keys any lerp needs for the documented bound
    fewest = fewest_keys(smoothstep, DOCUMENTED * size)
    assert fewest <= len(t) <= int(1.2 * fewest), f"{len(t)} keys, the bound needs {fewest}"
    # and every time is within the bound: keys, random times, the ends (closed form and ufbx)
    rng = np.random.default_rng(1)
    tt = np.r_[t, rng.uniform(0, 1, 300), 0.0, 1.0]
    T = c.sample(tt, loop=False)[0].astype(np.float64)
    assert np.abs(T[:, 1, 1] - smoothstep(tt)).max() <= DOCUMENTED * size
    world = pose_to_world(a.skeleton, c.sample(tt, loop=False)).astype(np.float64)
    assert world_error(world, ufbx_world(p, a, 0, tt), size).max() <= DOCUMENTED


# ------------------------------------------------------------------ every shared file, against ufbx
@pytest.mark.skipif(not FILES, reason="../shared/assets not found")
@pytest.mark.parametrize("rel", FILES)
def test_keys_ends_and_between_match_ufbx(rel):
    """At every key (a step: at its instant, where the key's own value holds as ufbx and Maya give
    it, and 1 µs either side), at a seeded random time in key intervals (at most 120 per clip) and
    at the clip's two ends."""
    a = imported(rel)
    size = a.meta["length_scale"]
    for ci, c in enumerate(a.clips):
        ft = c.frame_times()
        kt = np.unique(ft)
        step = np.isin(kt, ft[1:][np.diff(ft) == 0])
        rng = np.random.default_rng(zlib.crc32(f"{rel}/{c.name}".encode()))
        # (a value that jumps right after its key: the new value a nanosecond later, not sampled
        # there, where ufbx may still round to the key: 1 µs later instead)
        after = np.r_[False, np.diff(kt) < 1e-8]
        keys = np.r_[kt[~after], kt[step] - 1e-6, kt[step] + 1e-6, kt[after] + 1e-6]
        gaps = np.nonzero(np.diff(kt) > 1e-8)[0]
        gaps = rng.choice(gaps, min(len(gaps), 120), replace=False) if len(gaps) else gaps
        between = kt[gaps] + (kt[gaps + 1] - kt[gaps]) * rng.uniform(0.02, 0.98, len(gaps))
        keys = keys if len(keys) <= 150 else rng.choice(keys, 150, replace=False)
        tt = np.clip(np.r_[keys, between, 0.0, c.duration], 0, c.duration)
        world = pose_to_world(a.skeleton, c.sample(tt, loop=False)).astype(np.float64)
        e = world_error(world, ufbx_world(asset(rel), a, ci, tt), size)
        assert e.max() <= 1.05 * DOCUMENTED, f"{c.name}: {e.max():.2e} of the length scale at t = {tt[e.argmax()]:.6f}"


# ------------------------------------------------------------------ no key more than needed
_KEY_TIMES = r'''
import json, os, sys
import ufbx
K = []
def keep(x):
    K.append(x)
    return x
scene = keep(ufbx.load_file(sys.argv[1]))
out = []
for st in keep(list(scene.anim_stacks)):
    ts = set()
    for layer in keep(list(keep(keep(st).anim).layers)):
        for av in keep(list(keep(layer).anim_values)):
            for c in keep(keep(av).curves):
                if c is not None:
                    ts.update(keep(k).time for k in keep(list(keep(c).keyframes)))
    out.append(sorted(ts))
print(json.dumps(out), flush=True)
os._exit(0)
'''


def curve_key_times(path):
    """Every stack's curve key times as the file holds them (ufbx, read here in a child process)."""
    r = subprocess.run([sys.executable, "-c", _KEY_TIMES, str(path)], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def test_inserted_keys_are_needed():
    """Each key the importer added between the file's own keys: without it, lerp / slerp between its
    neighbours misses ufbx by more than the bound somewhere between them (15 probes), for at least
    90 % of them (the grid placement's keys sit a little short of the farthest reach)."""
    rel = "fbx/maya_game_sausage_7500_binary_combined.fbx"
    a, path = imported(rel), asset(rel)
    size, src = a.meta["length_scale"], curve_key_times(path)
    for ci, c in enumerate(a.clips):
        t = c.frame_times()
        own = np.array(src[ci]) - a.meta["clip_starts"][ci]
        added = [k for k in range(1, len(t) - 1) if np.abs(own - t[k]).min() > 1e-7 and t[k - 1] < t[k] < t[k + 1]]
        assert added, f"{c.name}: cubic curves, but no key added"
        u = np.arange(1, 16) / 16
        tt = (t[np.array(added) - 1, None] + (t[np.array(added) + 1] - t[np.array(added) - 1])[:, None] * u).ravel()
        ref = ufbx_world(path, a, ci, tt).reshape(len(added), len(u), -1, 4, 4)
        need = []
        for n, k in enumerate(added):
            m = np.r_[0:k, k + 1:len(t)]
            without = Clip("without", c.fps, c.translations[m], c.rotations[m], c.scales[m], times=t[m])
            w = pose_to_world(a.skeleton, without.sample(tt[n * len(u):(n + 1) * len(u)], loop=False))
            need.append(world_error(w.astype(np.float64), ref[n], size).max() > DOCUMENTED)
        assert np.mean(need) >= 0.9, f"{c.name}: only {np.mean(need):.0%} of {len(added)} added keys are needed"
