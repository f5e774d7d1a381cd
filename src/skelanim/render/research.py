"""Research videos: several motion sequences in one video, overlaid in colours (prediction vs ground
truth) or side by side in a grid, every parent -> child bone drawn, labels, and a follow camera.

    from skelanim.render.research import Sequence, render_sequences
    gt = Sequence.from_clip(skeleton, clip, "ground truth")
    pred = Sequence(pred_positions, skeleton.parents, "prediction")        # (F, J, 3) from a network
    render_sequences([gt, pred], "compare.mp4", layout="overlay", fps=30)

Sequences need only joint positions (F, J, 3) and a parent table, so network outputs render as
they are. Bones are pyramids from each parent to each child (a joint with several children gets one
per child). Headless: an EGL OpenGL 4.3 context (Mesa llvmpipe works without a GPU).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, UsageError
from ..runtime.orient import bone_pairs, segment_bones
from .renderer import LINE_VS, LINE_FS

__all__ = ["Sequence", "render_sequences", "PALETTE"]

# colour-blind-safe (Okabe-Ito): ground truth blue-ish, prediction orange, then the rest
PALETTE = [(0.35, 0.70, 0.90), (0.90, 0.60, 0.00), (0.00, 0.62, 0.45), (0.80, 0.47, 0.65),
           (0.94, 0.89, 0.26), (0.84, 0.37, 0.00), (0.00, 0.45, 0.70), (0.60, 0.60, 0.60)]

BONE_VS = """
#version 430
in vec3 in_pos; in vec3 in_nrm;
layout(std430, binding = 1) readonly buffer Bones { mat4 bone[]; };
uniform mat4 view_proj;
out vec3 v_nrm;
void main() {
    mat4 m = bone[gl_InstanceID];
    v_nrm = mat3(m) * in_nrm;
    gl_Position = view_proj * (m * vec4(in_pos, 1.0));
}
"""
BONE_FS = """
#version 430
in vec3 v_nrm; uniform vec3 color; uniform vec3 light_dir; out vec4 f_color;
void main() {
    vec3 n = normalize(v_nrm);
    if (!gl_FrontFacing) n = -n;
    float d = max(dot(n, normalize(light_dir)), 0.0);
    f_color = vec4(color * (0.45 + 0.55 * d), 1.0);
}
"""
BACKGROUND = (0.13, 0.14, 0.17)


@dataclass
class Sequence:
    """One motion to draw: world joint positions (F, J, 3) (or world matrices (F, J, 4, 4)), the
    parent table (J,), a label and a colour (RGB in [0, 1]; None = the next palette colour)."""
    positions: np.ndarray
    parents: np.ndarray
    label: str = ""
    color: tuple | None = None
    pairs: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        p = np.asarray(self.positions, np.float32)
        if p.ndim == 4 and p.shape[-2:] == (4, 4):
            p = p[..., :3, 3]
        if p.ndim == 2:
            p = p[None]
        par = np.asarray(getattr(self.parents, "parents", self.parents), np.int64)
        if p.ndim != 3 or p.shape[-1] != 3 or p.shape[1] != len(par):
            raise DataError(f"sequence {self.label!r}: positions {p.shape}, expected (F, {len(par)}, 3)")
        if not np.isfinite(p).all():
            raise DataError(f"sequence {self.label!r}: positions contain NaN or inf")
        self.positions = p
        self.parents = par
        self.pairs = bone_pairs(par)

    @classmethod
    def from_clip(cls, skeleton, clip, label="", color=None, fps=None):
        """World positions of a clip at its keys (or resampled at ``fps``)."""
        from ..features import world_positions
        from ..resample import resample_clip
        c = resample_clip(clip, fps, keep_end=False) if fps else clip    # frames 1/fps apart
        return cls(world_positions(skeleton, c), skeleton.parents, label or c.name, color)

    @property
    def num_frames(self):
        return self.positions.shape[0]


def _camera_box(points, up):
    lo, hi = points.min(0), points.max(0)
    return lo, hi


def render_sequences(sequences, path=None, layout="overlay", size=(640, 480), fps=30.0, follow=True,
                     up="y", labels=True, columns=None, title=None, yaw=35.0, pitch=15.0, ctx=None):
    """Render ``sequences`` (a list of :class:`Sequence`) into frames (F, H, W, 3) uint8, and into
    ``path`` (.mp4, .gif or .png: the first frame) when given.

    - ``layout="overlay"``: all sequences in one view, each in its colour, with a colour legend;
      ``"grid"``: one cell per sequence (``columns`` per row, default ⌈√n⌉), each labelled.
    - ``follow=True``: the camera keeps the sequences' mean root (joint 0) in the centre of the view
      at a fixed distance (the largest pose over the clip fills it); False: fixed on every frame.
    - ``up``: "y" or "z". F = the longest sequence (shorter ones hold their last frame).
    """
    from .renderer import Camera
    from .meshes import pyramid, grid
    from . import video
    import moderngl
    seqs = list(sequences)
    if not seqs:
        raise UsageError("render_sequences needs at least one sequence")
    if layout not in ("overlay", "grid"):
        raise UsageError(f"layout must be 'overlay' or 'grid', got {layout!r}")
    if up not in ("y", "z"):
        raise UsageError(f"up must be 'y' or 'z', got {up!r}")
    colors = [s.color if s.color is not None else PALETTE[k % len(PALETTE)] for k, s in enumerate(seqs)]
    if path is not None:
        video.check_output(path)
    if ctx is None:
        from ..gpu.context import create_context
        ctx = create_context()
    W, H = int(size[0]), int(size[1])
    n = len(seqs)
    if layout == "grid":
        cols = columns or int(np.ceil(np.sqrt(n)))
        rows = int(np.ceil(n / cols))
        cells = [[k] for k in range(n)]
    else:
        cols = rows = 1
        cells = [list(range(n))]
    cw, ch = W // cols, H // rows
    F = max(s.num_frames for s in seqs)
    frame_idx = [np.minimum(np.arange(F), s.num_frames - 1) for s in seqs]
    bones = [segment_bones(s.positions, s.pairs) for s in seqs]              # (F_s, K, 4, 4)
    ax = 2 if up == "z" else 1
    up_name = "Z" if up == "z" else "Y"
    # per cell: the camera box (fixed) or the per-frame centre + a fixed extent (follow)
    cams = []
    for cell in cells:
        pts = np.concatenate([seqs[k].positions.reshape(-1, 3) for k in cell])
        if follow:
            ext = max(float(np.max(np.ptp(seqs[k].positions, axis=1).max(0))) for k in cell)
            root = np.mean([seqs[k].positions[frame_idx[k], 0] for k in cell], axis=0)     # (F, 3)
            mid = float((pts[:, ax].min() + pts[:, ax].max()) / 2)
            cams.append(("follow", root, ext, mid))
        else:
            cams.append(("fixed", pts.min(0), pts.max(0), None))
    # ground grid under everything (static: a follow camera shows the motion over it)
    allp = np.concatenate([s.positions.reshape(-1, 3) for s in seqs])
    lo, hi = allp.min(0), allp.max(0)
    floor = float(lo[ax])
    span = max(float(np.max(hi - lo)), 1e-3)
    step = 10 ** np.floor(np.log10(span / 4))
    c = (lo + hi) / 2
    g = grid([c[0], 0, c[2] if ax == 1 else c[1]], span * 1.6, step, floor)
    if ax == 2:
        g = g[:, [0, 2, 1]]
    bone_prog = ctx.program(vertex_shader=BONE_VS, fragment_shader=BONE_FS)
    line_prog = ctx.program(vertex_shader=LINE_VS, fragment_shader=LINE_FS)
    pp, pn = pyramid()
    pyr = ctx.vertex_array(bone_prog, [(ctx.buffer(pp.tobytes()), "3f", "in_pos"), (ctx.buffer(pn.tobytes()), "3f", "in_nrm")])
    gvao = ctx.vertex_array(line_prog, [(ctx.buffer(g.tobytes()), "3f", "in_pos")])
    K = max(max(len(s.pairs) for s in seqs), 1)
    ssbo = ctx.buffer(reserve=K * 64)
    fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((W, H))], depth_attachment=ctx.depth_renderbuffer((W, H)))
    light = (0.4, 0.9, 0.6) if up == "y" else (0.4, -0.6, 0.9)
    frames = []
    try:
        for f in range(F):
            fbo.use()
            ctx.viewport = (0, 0, W, H)
            ctx.clear(*BACKGROUND, 1.0)
            ctx.enable(moderngl.DEPTH_TEST)
            for ci, cell in enumerate(cells):
                r, col = divmod(ci, cols)
                ctx.viewport = (col * cw, (rows - 1 - r) * ch, cw, ch)
                kind, a, b, mid = cams[ci]
                if kind == "follow":
                    centre = a[f].copy()
                    centre[ax] = mid
                    cam = Camera(centre - b / 2, centre + b / 2, up_name, yaw=yaw, pitch=pitch)
                else:
                    cam = Camera(a, b, up_name, yaw=yaw, pitch=pitch)
                vp = np.ascontiguousarray(cam.matrix(cw / ch).astype(np.float32).T).tobytes()
                line_prog["view_proj"].write(vp)
                line_prog["color"].value = (0.32, 0.34, 0.38)
                gvao.render(moderngl.LINES)
                bone_prog["view_proj"].write(vp)
                bone_prog["light_dir"].value = light
                for k in cell:
                    m = bones[k][frame_idx[k][f]]
                    if not len(m):
                        continue
                    ssbo.write(np.ascontiguousarray(m.transpose(0, 2, 1)).tobytes())
                    ssbo.bind_to_storage_buffer(1)
                    bone_prog["color"].value = tuple(float(x) for x in colors[k])
                    pyr.render(moderngl.TRIANGLES, instances=len(m))
            img = np.frombuffer(fbo.read(components=3), np.uint8).reshape(H, W, 3)[::-1].copy()
            if labels or title:
                img = _label(img, seqs, colors, cells, cols, cw, ch, layout, labels,
                             (title or "") + (f"  frame {f}" if title is not None else ""))
            frames.append(img)
    finally:
        for o in (fbo, ssbo, gvao, pyr, bone_prog, line_prog):
            o.release()
    if path is not None:
        video.write(path, frames, fps)
    return np.stack(frames)


def _label(img, seqs, colors, cells, cols, cw, ch, layout, labels, title):
    from PIL import Image, ImageDraw
    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    to255 = lambda c: tuple(int(round(255 * x)) for x in c)
    if labels:
        for ci, cell in enumerate(cells):
            r, col = divmod(ci, cols)
            x, y = col * cw + 6, r * ch + 6
            for k in cell:
                d.rectangle([x, y + 2, x + 9, y + 11], fill=to255(colors[k]))
                d.text((x + 14, y), seqs[k].label or f"sequence {k}", fill=(235, 235, 235))
                y += 15
    if title:
        d.text((6, img.shape[0] - 16), title, fill=(235, 235, 235))
    return np.asarray(im)
