"""Text drawn inside a GL framebuffer: a status line (and a help panel) over the 3D view.

The text is rasterised with Pillow's built-in bitmap font into an RGBA texture and drawn as one
alpha-blended quad in pixel coordinates, so it needs nothing beyond the GL context the view
already has. The texture is rebuilt only when the text or the viewport width changes.
"""
from __future__ import annotations

import numpy as np

QUAD_VS = """
#version 430
in vec2 in_pos;                       // unit quad corner, (0,0) .. (1,1)
uniform vec4 rect;                    // x, y, w, h in pixels, y down from the top
uniform vec2 viewport;
out vec2 v_uv;
void main() {
    vec2 px = rect.xy + in_pos * rect.zw;
    v_uv = in_pos;
    gl_Position = vec4(px.x / viewport.x * 2.0 - 1.0, 1.0 - px.y / viewport.y * 2.0, 0.0, 1.0);
}
"""
QUAD_FS = """
#version 430
in vec2 v_uv; uniform sampler2D tex; out vec4 f_color;
void main() { f_color = texture(tex, v_uv); }
"""

LINE_HEIGHT = 14
TAB = 120          # a tab in a line starts its second column here (pixels)


def rasterize(lines, width, fg=(235, 235, 235, 255), bg=(0, 0, 0, 170)) -> np.ndarray:
    """RGBA image (H, W, 4) of ``lines`` of text on a translucent band, top row first.

    A tab in a line starts a second column at ``TAB`` pixels.
    """
    from PIL import Image, ImageDraw
    h = LINE_HEIGHT * len(lines) + 6
    im = Image.new("RGBA", (max(int(width), 1), h), bg)
    d = ImageDraw.Draw(im)
    for i, line in enumerate(lines):
        for k, part in enumerate(line.split("\t")[:2]):
            d.text((6 + k * TAB, 3 + i * LINE_HEIGHT), part, fill=fg)
    return np.asarray(im)


class TextOverlay:
    """Draws a block of text lines at the top (or bottom) of the current framebuffer."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=QUAD_VS, fragment_shader=QUAD_FS)
        quad = np.array([0, 0, 1, 0, 0, 1, 1, 1], np.float32)
        self.vao = ctx.vertex_array(self.prog, [(ctx.buffer(quad.tobytes()), "2f", "in_pos")])
        self._key = None
        self.tex = None

    def draw(self, lines, viewport, bottom=False, width=None):
        """Draw ``lines`` across the top (or bottom) of a ``viewport`` (w, h), ``width`` pixels wide."""
        import moderngl
        w, h = viewport
        key = (tuple(lines), min(width or w, w))
        if key != self._key:
            img = rasterize(lines, key[1])
            if self.tex is not None:
                self.tex.release()
            self.tex = self.ctx.texture((img.shape[1], img.shape[0]), 4, np.ascontiguousarray(img).tobytes())
            self.tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._key = key
        th = self.tex.height
        c = self.ctx
        c.disable(moderngl.DEPTH_TEST)
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self.tex.use(0)
        self.prog["tex"].value = 0
        self.prog["viewport"].value = (float(w), float(h))
        self.prog["rect"].value = (0.0, float(h - th) if bottom else 0.0, float(self.tex.width), float(th))
        self.vao.render(moderngl.TRIANGLE_STRIP)
        c.disable(moderngl.BLEND)
        c.enable(moderngl.DEPTH_TEST)
