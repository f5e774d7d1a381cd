"""Tables and plots of compression results."""
from __future__ import annotations

import json

import numpy as np


def rows(reports):
    return [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items() if k not in ("per_frame_error", "keys")}
            for r in reports]


def print_reports(reports):
    """One row per clip. ``max cm`` / ``mean cm`` / ``p99 cm``: the shell-ball bound (a guarantee for
    every point within the shell of a joint, the joint itself included); ``ACL cm``: ACL's three-axis
    virtual-vertex figure, comparable with ACL's published numbers (never above the bound)."""
    print(f"{'clip':24} {'keys':>11} {'bytes':>9} {'ratio':>7} {'max cm':>9} {'mean cm':>9} {'p99 cm':>9} {'ACL cm':>9}  settings")
    for r in reports:
        print(f"{r['clip'][:24]:24} {r['keys_kept']:>5}/{r['frames']:<5} {r['bytes']:>9} {r['ratio']:>7.2f} "
              f"{r['max_cm']:>9.4f} {r['mean_cm']:>9.4f} {r['p99_cm']:>9.4f} {r.get('acl_max_cm', float('nan')):>9.4f}  -t {r['threshold_deg']:g}, "
              f"{r['mean_bits']:.2f} bits/component, {r['packing']}")


def plot(reports, path, size=(900, 300)):
    """Error per frame (line) and the kept keys (ticks) of the first clip, as a PNG."""
    from PIL import Image, ImageDraw
    from ..io import atomic_write
    r = reports[0]
    e = np.asarray(r["per_frame_error"])
    W, H = size
    im = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(im)
    m = 40
    top = max(float(e.max()), 1e-9)
    xs = m + np.arange(len(e)) / max(len(e) - 1, 1) * (W - 2 * m)
    ys = H - m - e / top * (H - 2 * m)
    d.line(list(zip(xs.tolist(), ys.tolist())), fill=(200, 40, 40), width=1)
    for k in r.get("keys", []):
        x = m + k / max(len(e) - 1, 1) * (W - 2 * m)
        d.line([(x, H - m), (x, H - m + 6)], fill=(40, 40, 200))
    d.rectangle([m, m, W - m, H - m], outline=(0, 0, 0))
    d.text((m, 8), f"{r['clip']}: error per frame (max {top:.4f} cm), kept keys {r['keys_kept']}/{r['frames']}", fill=(0, 0, 0))
    atomic_write(path, writer=lambda tmp: im.save(tmp, format="PNG"))
