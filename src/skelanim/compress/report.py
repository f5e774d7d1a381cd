"""Tables and plots of compression results."""
from __future__ import annotations

import json

import numpy as np

from ..console import plural


def rows(reports):
    return [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items() if k not in ("per_frame_error", "keys")}
            for r in reports]


def print_reports(reports):
    """One row per clip. ``max cm`` / ``mean cm`` / ``p99 cm``: the shell-ball bound (a guarantee for
    every point within the shell of a joint, the joint itself included); ``ACL cm``: ACL's three-axis
    virtual-vertex figure, comparable with ACL's published numbers (never above the bound)."""
    print(f"{'clip':24} {'keys':>11} {'bytes':>9} {'ratio':>7} {'max cm':>9} {'mean cm':>9} {'p99 cm':>9} {'ACL cm':>9}  settings")
    for r in reports:
        print(f"{r['clip'][:24]:24} {str(r['keys_kept']) + '/' + str(r['frames']):>11} {r['bytes']:>9} {r['ratio']:>7.2f} "
              f"{r['max_cm']:>9.4f} {r['mean_cm']:>9.4f} {r['p99_cm']:>9.4f} {r.get('acl_max_cm', float('nan')):>9.4f}  -t {r['threshold_deg']:g}, "
              f"{r['mean_bits']:.2f} bits/component, {r['packing']}")
        if r.get("threshold_note"):
            print(f"  {r['clip'][:24]}: -t {r['threshold_requested']:g} asked, {r['threshold_note']}")


COLORS = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189), (140, 86, 75),
          (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def nice_ticks(lo, hi, n=6):
    """Round tick values covering [lo, hi] (1, 2, 5 x 10^k steps)."""
    span = max(hi - lo, 1e-12)
    raw = span / max(n - 1, 1)
    mag = 10 ** np.floor(np.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10) if m * mag >= raw), default=10 * mag)
    first = np.ceil(lo / step - 1e-9) * step
    return [float(x) for x in np.arange(first, hi + step * 1e-6, step)], step


def _fmt(v, step):
    digits = max(0, int(-np.floor(np.log10(step)))) if step < 1 else 0
    v = 0.0 if abs(v) < step * 1e-6 else v          # no "-0.0"
    return f"{v:.{digits}f}"


class Axes:
    """A plot box with ticks, tick labels, axis titles and a legend, drawn with Pillow."""

    def __init__(self, draw, box, xlim, ylim, xlabel, ylabel, title=""):
        from PIL import ImageFont
        self.d, self.box = draw, box
        self.font = ImageFont.load_default()
        x0, y0, x1, y1 = box
        self.xlim = (xlim[0], xlim[1] if xlim[1] > xlim[0] else xlim[0] + 1)
        self.ylim = (ylim[0], ylim[1] if ylim[1] > ylim[0] else ylim[0] + 1)
        d = draw
        d.rectangle(box, outline=(0, 0, 0))
        xt, xs = nice_ticks(*self.xlim)
        yt, ys = nice_ticks(*self.ylim)
        for v in xt:
            if self.xlim[0] - 1e-9 <= v <= self.xlim[1] + 1e-9:
                x = self.px(v, self.ylim[0])[0]
                d.line([(x, y1), (x, y1 + 4)], fill=(0, 0, 0))
                d.line([(x, y0), (x, y1)], fill=(235, 235, 235))
                lab = _fmt(v, xs)
                d.text((x - 3 * len(lab), y1 + 6), lab, fill=(0, 0, 0), font=self.font)
        for v in yt:
            if self.ylim[0] - 1e-9 <= v <= self.ylim[1] + 1e-9:
                y = self.px(self.xlim[0], v)[1]
                d.line([(x0 - 4, y), (x0, y)], fill=(0, 0, 0))
                d.line([(x0, y), (x1, y)], fill=(235, 235, 235))
                lab = _fmt(v, ys)
                d.text((x0 - 8 - 6 * len(lab), y - 5), lab, fill=(0, 0, 0), font=self.font)
        d.rectangle(box, outline=(0, 0, 0))
        d.text(((x0 + x1) / 2 - 3 * len(xlabel), y1 + 20), xlabel, fill=(0, 0, 0), font=self.font)
        d.text((max(x0 - 56, 2), y0 - 16), ylabel, fill=(0, 0, 0), font=self.font)
        if title:
            d.text((x0, 6), title, fill=(0, 0, 0), font=self.font)
        self.legend_items = []

    def px(self, x, y):
        x0, y0, x1, y1 = self.box
        fx = (np.asarray(x, float) - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        fy = (np.asarray(y, float) - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return x0 + fx * (x1 - x0), y1 - fy * (y1 - y0)

    def line(self, x, y, color, label=None, width=1):
        px, py = self.px(x, y)
        pts = list(zip(np.atleast_1d(px).tolist(), np.atleast_1d(py).tolist()))
        if len(pts) == 1:
            pts = pts * 2
        self.d.line(pts, fill=color, width=width)
        if label:
            self.legend_items.append((label, color, "line"))

    def bars(self, edges, counts, color, label=None):
        for a, b, c in zip(edges[:-1], edges[1:], counts):
            if c > 0:
                (xa, ya), (xb, yb) = self.px(a, 0), self.px(b, c)
                self.d.rectangle([xa + 1, yb, xb - 1, ya], fill=color, outline=(0, 0, 0))
        if label:
            self.legend_items.append((label, color, "box"))

    def legend(self, extra=()):
        """Redraw the frame over the data, then a legend box in the top right corner."""
        self.d.rectangle(self.box, outline=(0, 0, 0))
        items = self.legend_items + list(extra)
        if not items:
            return
        x0, y0, x1, y1 = self.box
        w = 12 + 6 * max(len(t) for t, _, _ in items) + 30
        lx, ly = x1 - w - 6, y0 + 6
        self.d.rectangle([lx, ly, lx + w, ly + 14 * len(items) + 6], fill=(255, 255, 255), outline=(120, 120, 120))
        for i, (text, color, kind) in enumerate(items):
            y = ly + 6 + 14 * i
            if kind == "line":
                self.d.line([(lx + 6, y + 5), (lx + 26, y + 5)], fill=color, width=2)
            elif kind == "tick":
                self.d.line([(lx + 16, y), (lx + 16, y + 10)], fill=color, width=1)
            else:
                self.d.rectangle([lx + 8, y + 1, lx + 24, y + 9], fill=color, outline=(0, 0, 0))
            self.d.text((lx + 32, y), text, fill=(0, 0, 0), font=self.font)


def plot(reports, path, size=(960, 420), durations=None):
    """Error per frame of every clip (one line each, colour ``COLORS[i]``, over its own time in
    seconds; error in cm, the axis topped at the largest error) and each clip's kept keys (ticks in a
    lane per clip under the axis), with tick labels, axis titles and a legend, as a PNG. Returns the
    path written."""
    from PIL import Image, ImageDraw
    from ..files import atomic_write
    W, H = size
    im = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(im)
    errs = [np.asarray(r["per_frame_error"], float) for r in reports]
    durs = list(durations) if durations is not None else [max(len(e) - 1, 1) / 30.0 for e in errs]
    tmax = max(durs + [1e-6])
    emax = max([float(e.max()) for e in errs if len(e)] + [1e-6])
    lanes = len(reports)
    box = (70, 34, W - 20, H - 50 - 8 * lanes)
    # the error axis reaches above the largest error by the legend's height, so that no curve runs
    # under the legend box in the top right corner (at most three times the largest error)
    inner, legend_h = box[3] - box[1], 14 * (len(reports) + 1) + 18
    top = emax * min(inner / max(inner - legend_h, 1), 3.0)
    ax = Axes(d, box, (0.0, tmax), (0.0, top), "time in the clip (s)", "error (cm)",
              f"compression error per frame: {plural(len(reports), 'clip')}, max {emax:.4f} cm")
    for i, (r, e, dur) in enumerate(zip(reports, errs, durs)):
        col = COLORS[i % len(COLORS)]
        t = np.linspace(0.0, dur, len(e)) if len(e) > 1 else np.zeros(len(e))
        ax.line(t, e, col, label=f"{r['clip'][:18]} ({r['keys_kept']}/{r['frames']} keys, max {float(e.max()) if len(e) else 0:.3f})")
        keys = np.asarray(r.get("keys", []), float)
        if len(keys):
            kt = keys / max(len(e) - 1, 1) * dur
            y = box[3] + 36 + 8 * i
            for x in ax.px(kt, 0)[0]:
                d.line([(x, y), (x, y + 5)], fill=col)
    ax.legend(extra=[("kept keys (ticks below the axis)", (0, 0, 0), "tick")])
    atomic_write(path, writer=lambda tmp: im.save(tmp, format="PNG"))
    return path


def package_breakdown(path):
    """Bytes per chunk type of a package (plus the header and table of contents): {type: bytes}."""
    from ..package.format import Package
    out = {}
    with Package.open(path) as pkg:
        for e in pkg.entries:
            out[e.type] = out.get(e.type, 0) + int(e.length)
    from pathlib import Path
    out["header+toc+padding"] = Path(path).stat().st_size - sum(out.values())
    return out


def print_package(path, reports):
    """The clips' ratio (their raw bytes / their compressed bytes) and the package's bytes by chunk."""
    raw = sum(r["raw_bytes"] for r in reports)
    comp = sum(r["bytes"] for r in reports)
    br = package_breakdown(path)
    total = sum(br.values())
    parts = ", ".join(f"{k} {v}" for k, v in sorted(br.items(), key=lambda kv: -kv[1]) if v)
    if not reports:                          # convert --report without compression: the bytes by chunk
        print(f"package {path}: {total} bytes = {parts} (clips stored dense: -t or --max-error compresses them)")
        return
    print(f"clips: {raw} bytes raw -> {comp} bytes compressed, ratio {raw / max(comp, 1):.2f}:1")
    other = sum(v for k, v in br.items() if k in ("MESH", "SKIN"))
    if other:           # a ratio over a file that is mostly mesh reads as growth: say what the rest is
        print(f"package {path}: {total} bytes = {parts}; meshes and skins ({other} bytes) are stored as "
              f"they are, the clips' ratio is the line above")
    else:
        print(f"package {path}: {total} bytes = {parts}; clip ratio over the whole file {raw / max(total, 1):.2f}:1")
