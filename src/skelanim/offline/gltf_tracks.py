"""Events and float user curves of glTF animations, read from and written to ``extras``.

glTF 2.0 animates only node transforms and morph weights; application data lives in ``extras``
(spec §3.12, free-form JSON). skelanim reads this convention (and writes its first form):

- ``animations[i].extras.events``: a list ``[{"time": 0.4, "name": "footstep_l"}, ...]`` or an
  object ``{"footstep_l": 0.4, "footstep_r": [0.9, 1.9]}`` (one time or a list per name; this is
  what a Blender action's custom property group becomes with the exporter's "Custom Properties"
  option, which writes an action's custom properties into its animation's ``extras``).
- ``animations[i].extras.curves``: ``{"name": {"times": [...], "values": [...]}}`` (optionally
  ``"interpolation": "LINEAR" | "STEP"``, LINEAR by default) or ``{"name": [[t, v], ...]}``.
- ``nodes[n].extras.events`` / ``.curves``: the same forms on a node (an armature's or a
  controller's custom properties); they belong to every animation that targets the node, or to
  the one named by an entry's ``"animation"`` (name or index). A node's curves are named
  ``"<node name>.<curve>"`` (as FBX user properties are, see the FBX importer).

Times are in the file's seconds, the samplers' clock: the importer shifts them like the clip (to
0 at the animation's first key). Events outside the clip ([0, duration]) are dropped with a
warning. Extras are other tools' data too, so a form that does not match is skipped with a
warning naming the file, the animation and the problem, never an import error.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from ..errors import DataError
from ..tracks import ClipTracks

__all__ = ["read_tracks", "tracks_extras"]


class _Skip(Exception):
    pass


def _num(x, what):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise _Skip(f"{what} is not a finite number ({x!r})")
    return float(x)


def _events(raw, anim, where):
    """[(time, name, animation filter or None)] from either event form."""
    out = []
    if isinstance(raw, dict):
        for name, t in raw.items():
            for x in (t if isinstance(t, list) else [t]):
                out.append((_num(x, f"{where} event {name!r} time"), str(name), None))
    elif isinstance(raw, list):
        for k, e in enumerate(raw):
            if not isinstance(e, dict) or "time" not in e or not isinstance(e.get("name"), str):
                raise _Skip(f"{where} event {k} is not an object with 'time' and a string 'name'")
            out.append((_num(e["time"], f"{where} event {k} time"), e["name"], e.get("animation")))
    else:
        raise _Skip(f"{where} 'events' is neither a list nor an object")
    return out


def _curves(raw, where):
    """{name: (times, values, animation filter or None)} from either curve form."""
    if not isinstance(raw, dict):
        raise _Skip(f"{where} 'curves' is not an object")
    out = {}
    for name, c in raw.items():
        anim = None
        interp = "LINEAR"
        if isinstance(c, dict):
            t, v = c.get("times"), c.get("values")
            anim, interp = c.get("animation"), str(c.get("interpolation", "LINEAR")).upper()
        elif isinstance(c, list) and all(isinstance(p, list) and len(p) == 2 for p in c):
            t, v = [p[0] for p in c], [p[1] for p in c]
        else:
            raise _Skip(f"{where} curve {name!r} is neither {{times, values}} nor [[t, v], ...]")
        if not isinstance(t, list) or not isinstance(v, list) or len(t) != len(v) or not t:
            raise _Skip(f"{where} curve {name!r} needs as many values as times (>= 1)")
        t = np.array([_num(x, f"{where} curve {name!r} time") for x in t])
        v = np.array([_num(x, f"{where} curve {name!r} value") for x in v])
        if (np.diff(t) < 0).any():
            raise _Skip(f"{where} curve {name!r}: times decrease")
        if interp == "STEP" and len(t) > 1:   # hold each value up to the next key: a doubled key there
            t = np.repeat(t, 2)[1:]
            v = np.repeat(v, 2)[:-1]
        elif interp not in ("LINEAR", "STEP"):
            raise _Skip(f"{where} curve {name!r}: interpolation {interp!r} (LINEAR, STEP)")
        out[str(name)] = (t, v, anim)
    return out


def _for_anim(sel, ai, name):
    return sel is None or sel == ai or (isinstance(sel, str) and sel == name)


def read_tracks(doc, ai, label, clip_name, t0, duration, node_names):
    """The :class:`~skelanim.tracks.ClipTracks` of animation ``ai`` (its events and curves from the
    animation's and its target nodes' ``extras``, shifted by the clip start ``t0``), or None when it
    has none. ``node_names``: {node index: name} of the nodes the animation targets."""
    an = doc.items("animations")[ai]
    raw_name = an.get("name")
    sources = []                 # (extras, where, curve prefix)
    ex = an.get("extras")
    if isinstance(ex, dict):
        sources.append((ex, f"animation {label!r} extras:", ""))
    nodes = doc.items("nodes")
    for n, nm in sorted(node_names.items()):
        ex = nodes[n].get("extras") if 0 <= n < len(nodes) else None
        if isinstance(ex, dict) and ("events" in ex or "curves" in ex):
            sources.append((ex, f"node {nm!r} extras:", f"{nm}."))
    tracks = ClipTracks(clip_name)
    found = False
    for ex, where, prefix in sources:
        try:
            evs = _events(ex["events"], ai, where) if "events" in ex else []
            crv = _curves(ex["curves"], where) if "curves" in ex else {}
        except _Skip as e:
            warnings.warn(f"{doc.path}: {e}; ignored", stacklevel=3)
            continue
        for t, name, sel in evs:
            if not _for_anim(sel, ai, raw_name):
                continue
            lt = t - t0
            if not -1e-9 <= lt <= duration + 1e-9:
                warnings.warn(f"{doc.path}: {where} event {name!r} at {t:g} s lies outside the clip "
                              f"({t0:g} to {t0 + duration:g} s); ignored", stacklevel=3)
                continue
            tracks.add_event(min(max(lt, 0.0), duration), name)
            found = True
        for name, (t, v, sel) in crv.items():
            if _for_anim(sel, ai, raw_name):
                try:
                    tracks.set_curve(prefix + name, t - t0, v)
                except DataError as e:
                    warnings.warn(f"{doc.path}: {where} {e}; ignored", stacklevel=3)
                    continue
                found = True
    return tracks if found else None


def tracks_extras(tracks: ClipTracks) -> dict:
    """The ``extras`` of a glTF animation holding ``tracks`` (clip-local seconds, the clip starting
    at 0): ``{"events": [{"time", "name"}], "curves": {name: {"times", "values"}}}`` (empty parts left out)."""
    out = {}
    if len(tracks.event_times):
        out["events"] = [{"time": float(t), "name": n} for t, n in zip(tracks.event_times, tracks.event_names)]
    if tracks.curves:
        out["curves"] = {n: {"times": [float(x) for x in t], "values": [float(x) for x in v]}
                         for n, (t, v) in tracks.curves.items()}
    return out
