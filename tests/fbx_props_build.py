"""A small ASCII FBX 7.4 file with animated user-defined properties for tests: two bones (written
from the FBX ASCII layout: Objects, Connections, KTime = 46186158000 ticks per second)."""
from __future__ import annotations

import numpy as np

KTIME = 46186158000
# key interpolation flags (FbxAnimCurveDef): constant 0x2, linear 0x4, cubic 0x8 | user tangents 0x400
CONSTANT, LINEAR, CUBIC_USER = 0x2, 0x4, 0x408

# Root.Footstep: (file time s, value, flags); Bone.Blend likewise; the stack runs 0.25 .. 2.0 s
FOOTSTEP = [(0.25, 0.0, LINEAR), (0.75, 1.0, CUBIC_USER), (1.25, 0.2, CONSTANT), (1.5, 0.8, LINEAR),
            (2.0, 0.8, LINEAR)]
BLEND = [(0.25, 0.0, LINEAR), (2.0, 1.0, LINEAR)]
START, STOP = 0.25, 2.0


def _curve(cid, keys):
    times = ",".join(str(int(round(t * KTIME))) for t, _, _ in keys)
    vals = ",".join(repr(float(v)) for _, v, _ in keys)
    flags = ",".join(str(f) for _, _, f in keys)
    data = ",".join("0,0,0,0" for _ in keys)          # slopes 0 (flat tangents), default weights
    refs = ",".join("1" for _ in keys)
    n = len(keys)
    return f"""	AnimationCurve: {cid}, "AnimCurve::", "" {{
		Default: 0
		KeyVer: 4009
		KeyTime: *{n} {{
			a: {times}
		}}
		KeyValueFloat: *{n} {{
			a: {vals}
		}}
		KeyAttrFlags: *{n} {{
			a: {flags}
		}}
		KeyAttrDataFloat: *{4 * n} {{
			a: {data}
		}}
		KeyAttrRefCount: *{n} {{
			a: {refs}
		}}
	}}
"""


def ascii_head(creator=""):
    """The header and global settings of a test FBX (ASCII 7.4, Y up, centimetres, 30 fps);
    ``creator``: an optional header line such as '\\tCreator: "..."\\n'."""
    return HEAD.format(creator=creator)


HEAD = """; FBX 7.4.0 project file
FBXHeaderExtension:  {{
	FBXHeaderVersion: 1003
	FBXVersion: 7400
{creator}}}
GlobalSettings:  {{
	Version: 1000
	Properties70:  {{
		P: "UpAxis", "int", "Integer", "",1
		P: "UnitScaleFactor", "double", "Number", "",1
		P: "TimeMode", "enum", "", "",6
	}}
}}
"""


def write_fbx_curves(path):
    """Root (user props Footstep keyed, Static with a curve node but no curve) > Bone (Blend keyed)."""
    def model(mid, name, tx, props):
        p = "\n".join(f'\t\t\tP: "{n}", "Number", "", "A+U",0' for n in props)
        return f"""	Model: {mid}, "Model::{name}", "LimbNode" {{
		Version: 232
		Properties70:  {{
			P: "Lcl Translation", "Lcl Translation", "", "A",{tx},0,0
{p}
		}}
	}}
	NodeAttribute: {mid + 1}, "NodeAttribute::", "LimbNode" {{
		TypeFlags: "Skeleton"
	}}
"""

    def curve_node(cid, prop):
        return f"""	AnimationCurveNode: {cid}, "AnimCurveNode::{prop}", "" {{
		Properties70:  {{
			P: "d|X", "Number", "", "A",0
		}}
	}}
"""
    text = ascii_head('\tCreator: "skelanim tests"\n') + f"""Objects:  {{
{model(100, "Root", 0, ["Footstep", "Static"])}{model(200, "Bone", 1, ["Blend"])}	AnimationStack: 300, "AnimStack::Take 001", "" {{
		Properties70:  {{
			P: "LocalStart", "KTime", "Time", "",{int(START * KTIME)}
			P: "LocalStop", "KTime", "Time", "",{int(STOP * KTIME)}
		}}
	}}
	AnimationLayer: 301, "AnimLayer::BaseLayer", "" {{
	}}
{curve_node(400, "Footstep")}{_curve(401, FOOTSTEP)}{curve_node(410, "Static")}{curve_node(420, "Blend")}{_curve(421, BLEND)}}}
Connections:  {{
	C: "OO",100,0
	C: "OO",101,100
	C: "OO",200,100
	C: "OO",201,200
	C: "OO",301,300
	C: "OO",400,301
	C: "OO",410,301
	C: "OO",420,301
	C: "OP",400,100, "Footstep"
	C: "OP",410,100, "Static"
	C: "OP",420,200, "Blend"
	C: "OP",401,400, "d|X"
	C: "OP",421,420, "d|X"
}}
"""
    with open(path, "w") as f:
        f.write(text)
    return path


def smoothstep_reference(t):
    """The file's curves in closed form at file times t: (Footstep, Blend). Linear segments lerp; the
    cubic segment with flat tangents and the default 1/3 handle weights is v0 + (v1 - v0)(3u² − 2u³);
    a constant key holds its value up to the next key; values are held outside the keys."""
    t = np.asarray(t, np.float64)
    kt = np.array([k[0] for k in FOOTSTEP])
    kv = np.array([k[1] for k in FOOTSTEP])
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    u = np.clip((t - kt[i]) / (kt[i + 1] - kt[i]), 0.0, 1.0)
    flags = np.array([k[2] for k in FOOTSTEP])[i]
    shape = np.where(flags == CUBIC_USER, 3 * u * u - 2 * u ** 3, np.where(flags == CONSTANT, 0.0, u))
    step = kv[i] + (kv[i + 1] - kv[i]) * shape
    step = np.where(t >= kt[-1], kv[-1], np.where(t <= kt[0], kv[0], step))
    blend = np.interp(t, [k[0] for k in BLEND], [k[1] for k in BLEND])
    return step, blend
