"""Display meshes: the elongated bone pyramid and the ground grid."""
from __future__ import annotations

import numpy as np

PYRAMID_HALF_WIDTH = 0.08


def pyramid():
    """Unit pyramid: square base centred at the origin (half-width 0.08), apex at +Y = 1.
    Returns flat-shaded positions and normals (18 vertices, 6 triangles)."""
    w = PYRAMID_HALF_WIDTH
    b = np.array([[-w, 0, -w], [w, 0, -w], [w, 0, w], [-w, 0, w]], np.float32)
    apex = np.array([0, 1, 0], np.float32)
    tris = [(b[0], b[2], b[1]), (b[0], b[3], b[2])]
    for i in range(4):
        tris.append((b[i], b[(i + 1) % 4], apex))
    p = np.array(tris, np.float32).reshape(-1, 3)
    n = []
    for t in tris:
        fn = np.cross(t[1] - t[0], t[2] - t[0])
        fn /= np.linalg.norm(fn)
        n += [fn] * 3
    return p, np.array(n, np.float32)


def grid(center, size, step, y=0.0):
    """Line segments (M, 3) of a ground grid on the plane y."""
    half = size / 2
    k = np.arange(-half, half + step * 0.5, step)
    lines = []
    for v in k:
        lines += [(center[0] + v, y, center[2] - half), (center[0] + v, y, center[2] + half)]
        lines += [(center[0] - half, y, center[2] + v), (center[0] + half, y, center[2] + v)]
    return np.array(lines, np.float32)
