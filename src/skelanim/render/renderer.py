"""Draw a skinned character (GPU vertex-shader skinning), its bone pyramids and a ground grid.

The skin uses the design's setup: separate VBOs for positions, normals, bone indices and weights,
an index buffer of triangles, all in one VAO; the skinning matrices Bᵢ·Mᵢ⁻¹ in a storage buffer.
"""
from __future__ import annotations

import numpy as np

from ..errors import BackendError, UsageError
from .meshes import pyramid, grid

# morph targets before skinning (runtime/morph.py's layout): p + sum_k w[first + k] * delta[base + k * stride]
MORPH_GLSL = """
layout(std430, binding = 3) readonly buffer MorphWeights { float morph_w[]; };
layout(std430, binding = 4) readonly buffer MorphDeltas { vec4 morph_d[]; };     // position delta
layout(std430, binding = 5) readonly buffer MorphNormals { vec4 morph_n[]; };    // normal delta
layout(std430, binding = 6) readonly buffer MorphInfo { ivec4 morph_v[]; };      // base, stride, first, count
uniform int num_weights;
uniform int vertex_base;          // the drawn mesh's first vertex in the layout (one draw per mesh)
void morphed(out vec3 p, out vec3 nn) {
    p = in_pos;
    nn = in_nrm;
    if (num_weights == 0) return;
    ivec4 mi = morph_v[vertex_base + gl_VertexID];
    for (int k = 0; k < mi.w; ++k) {
        float w = morph_w[mi.z + k];
        if (w == 0.0) continue;
        int d = mi.x + k * mi.y;
        p += w * morph_d[d].xyz;
        nn += w * morph_n[d].xyz;
    }
}
"""
_SKIN_HEAD = """
#version 430
in vec3 in_pos; in vec3 in_nrm; in ivec4 in_joints; in vec4 in_weights; in vec2 in_uv; in vec4 in_col;
uniform mat4 view_proj;
out vec3 v_nrm; out vec3 v_pos; out vec2 v_uv; out vec4 v_col;
""" + MORPH_GLSL
_LBS_GLSL = """
layout(std430, binding = 0) readonly buffer SkinMats { mat4 skin_mat[]; };
void lbs(vec3 pos, vec3 nrm, out vec3 p, out vec3 n) {       // linear blend of the skinning matrices
    mat4 m = in_weights.x * skin_mat[in_joints.x] + in_weights.y * skin_mat[in_joints.y]
           + in_weights.z * skin_mat[in_joints.z] + in_weights.w * skin_mat[in_joints.w];
    p = (m * vec4(pos, 1.0)).xyz;
    n = mat3(m) * nrm;
}
"""
_DQS_GLSL = """
layout(std430, binding = 2) readonly buffer DualQuats { vec4 dq[]; };   // per joint: real, dual
vec3 qrot(vec4 q, vec3 v) { return v + 2.0 * cross(q.xyz, cross(q.xyz, v) + q.w * v); }
void dqs(vec3 pos, vec3 nrm, out vec3 p, out vec3 n) {       // blended unit dual quaternion
    vec4 r0 = dq[2 * in_joints.x];
    vec4 br = vec4(0.0), bd = vec4(0.0);
    for (int k = 0; k < 4; ++k) {
        int j = in_joints[k];
        vec4 r = dq[2 * j], d = dq[2 * j + 1];
        float s = dot(r, r0) < 0.0 ? -1.0 : 1.0;        // blend in one hemisphere
        br += in_weights[k] * s * r;
        bd += in_weights[k] * s * d;
    }
    float len = length(br);
    br /= len; bd /= len;
    vec3 t = 2.0 * (br.w * bd.xyz - bd.w * br.xyz + cross(br.xyz, bd.xyz));
    p = qrot(br, pos) + t;
    n = qrot(br, nrm);
}
"""
_SKIN_MAIN = """
void main() {
    v_uv = in_uv; v_col = in_col;
    vec3 pos, nrm;
    morphed(pos, nrm);
    %s
    gl_Position = view_proj * vec4(v_pos, 1.0);
}
"""
SKIN_VS = _SKIN_HEAD + _LBS_GLSL + _SKIN_MAIN % "lbs(pos, nrm, v_pos, v_nrm);"
DQS_VS = _SKIN_HEAD + _DQS_GLSL + _SKIN_MAIN % "dqs(pos, nrm, v_pos, v_nrm);"
# a skin whose method is "blended" (Maya's weight-blended: per vertex (1 - b) linear + b dual quaternion)
BLEND_VS = _SKIN_HEAD.replace("in vec4 in_col;", "in vec4 in_col; in float in_dqw;") + _LBS_GLSL + _DQS_GLSL + _SKIN_MAIN % """lbs(pos, nrm, v_pos, v_nrm);
    if (in_dqw > 0.0) {                  // as skinning.skin_mesh: positions and unit normals mixed
        vec3 p2, n2;
        dqs(pos, nrm, p2, n2);
        v_pos += (p2 - v_pos) * in_dqw;
        vec3 n1 = normalize(v_nrm);
        v_nrm = n1 + (normalize(n2) - n1) * in_dqw;
    }"""
_SKIN_SHADERS = {"lbs": SKIN_VS, "dqs": DQS_VS, "blended": BLEND_VS}
_BY_METHOD = {"linear": "lbs", "dual_quaternion": "dqs", "blended": "blended"}
BONE_VS = """
#version 430
in vec3 in_pos; in vec3 in_nrm;
layout(std430, binding = 1) readonly buffer Bones { mat4 bone[]; };
uniform mat4 view_proj;
out vec3 v_nrm; out vec3 v_pos;
void main() {
    mat4 m = bone[gl_InstanceID];
    vec4 p = m * vec4(in_pos, 1.0);
    v_pos = p.xyz;
    v_nrm = mat3(m) * in_nrm;
    gl_Position = view_proj * p;
}
"""
_SHADE = """
uniform vec3 light_dir;
vec3 shade(vec3 base, vec3 nrm) {           // two-sided diffuse with ambient, plus a rim
    vec3 n = normalize(nrm);
    if (!gl_FrontFacing) n = -n;
    float d = max(dot(n, normalize(light_dir)), 0.0);
    float rim = pow(1.0 - abs(n.z), 2.0) * 0.15;
    return base * (0.35 + 0.65 * d) + rim;
}
"""
LIT_FS = """
#version 430
in vec3 v_nrm; in vec3 v_pos;
uniform vec3 color; uniform float alpha;
out vec4 f_color;
""" + _SHADE + """
void main() {
    f_color = vec4(shade(color, v_nrm), alpha);
}
"""
SKIN_FS = """
#version 430
in vec3 v_nrm; in vec3 v_pos; in vec2 v_uv; in vec4 v_col;
uniform vec3 color; uniform float alpha;
uniform bool use_tex; uniform sampler2D tex;
out vec4 f_color;
""" + _SHADE + """
void main() {
    vec3 base = color * v_col.rgb;          // base colour factor x vertex colour (display values)
    if (use_tex) base *= texture(tex, v_uv).rgb;
    f_color = vec4(shade(base, v_nrm), alpha);
}
"""
SHADOW_VS = """
#version 430
in vec2 in_pos;                      // (-1..1)^2
uniform mat4 view_proj; uniform vec3 center; uniform vec3 axis_a; uniform vec3 axis_b;
out vec2 v_q;
void main() {
    v_q = in_pos;
    gl_Position = view_proj * vec4(center + in_pos.x * axis_a + in_pos.y * axis_b, 1.0);
}
"""
SHADOW_FS = """
#version 430
in vec2 v_q; uniform float strength; uniform vec3 tint; uniform float falloff; out vec4 f_color;
void main() {
    float r2 = dot(v_q, v_q);
    float a = strength * exp(-falloff * r2) * (1.0 - smoothstep(0.7, 1.0, r2));   // soft, no hard rim
    f_color = vec4(tint, a);
}
"""
LINE_VS = """
#version 430
in vec3 in_pos; uniform mat4 view_proj;
void main() { gl_Position = view_proj * vec4(in_pos, 1.0); }
"""
LINE_FS = """
#version 430
uniform vec3 color; out vec4 f_color;
void main() { f_color = vec4(color, 1.0); }
"""


def look_at(eye, target, up):
    f = target - eye
    f = f / np.linalg.norm(f)
    s = np.cross(f, up)
    s = s / np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fovy_deg, aspect, near, far):
    f = 1 / np.tan(np.radians(fovy_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1
    return m


DEFAULT_SKIN = (0.78, 0.62, 0.48)     # tan, only where a file gives no colour, texture or vertex colours


class Camera:
    """An orbit camera framing a bounding box (up axis Y or Z)."""

    def __init__(self, lo, hi, up="Y", yaw=35.0, pitch=12.0):
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        self.up = np.array([0, 0, 1.0]) if up == "Z" else np.array([0, 1.0, 0])
        self.yaw, self.pitch = yaw, pitch
        self.zoom = 1.0   # > 1 moves closer
        self.offset = np.zeros(3)   # follow: the framed box moved with the character

    def matrix(self, aspect):
        c = (self.lo + self.hi) / 2 + self.offset
        r = max(np.linalg.norm(self.hi - self.lo) / 2, 1e-3)
        dist = r / np.sin(np.radians(40 / 2)) * 1.05 / self.zoom
        y, p = np.radians(self.yaw), np.radians(self.pitch)
        if self.up[2]:
            d = np.array([np.sin(y) * np.cos(p), -np.cos(y) * np.cos(p), np.sin(p)])
        else:
            d = np.array([np.sin(y) * np.cos(p), np.sin(p), np.cos(y) * np.cos(p)])
        eye = c + d * dist
        return perspective(40, aspect, dist * 0.05, dist * 4) @ look_at(eye, c, self.up)


class Renderer:
    """Renders into an offscreen framebuffer (or the current window framebuffer when ``fbo`` is None)."""

    def __init__(self, asset, size=(640, 480), ctx=None, offscreen=True, skinning="auto", all_bones=False):
        """``skinning``: "auto" draws each skin as it asks (``Skin.method``: linear, dual quaternion,
        or the per-vertex blend of the two), "lbs" / "dqs" force linear / dual-quaternion skinning."""
        import moderngl
        if ctx is None:
            from ..gpu.context import create_context
            ctx = create_context()
        self.ctx = ctx
        self.asset = asset
        self.size = size
        self.all_bones = all_bones
        self.up = "Z" if str(asset.meta.get("up", "Y")).upper().startswith("Z") or "Z" in str(asset.meta.get("axes", ["", "POSITIVE_Y"])[1]) else "Y"
        c = ctx
        if skinning not in ("auto", "lbs", "dqs"):
            raise UsageError(f"unknown skinning {skinning!r} (auto, lbs, dqs)")
        self.skinning = skinning
        self._skin_progs = {}
        self.bone_prog = c.program(vertex_shader=BONE_VS, fragment_shader=LIT_FS)
        self.line_prog = c.program(vertex_shader=LINE_VS, fragment_shader=LINE_FS)
        self.shadow_prog = c.program(vertex_shader=SHADOW_VS, fragment_shader=SHADOW_FS)
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32)
        self.shadow_vao = c.vertex_array(self.shadow_prog, [(c.buffer(quad.tobytes()), "2f", "in_pos")])
        J = asset.skeleton.num_joints
        self.parts = [self._part(m, sk) for m, sk in asset.skinned_meshes()]   # one draw per mesh: its material
        base = 0
        for part, (m, _) in zip(self.parts, asset.skinned_meshes()):
            part["base"] = base
            base += m.num_vertices
        self.skin_vao = self.parts[0]["vao"] if self.parts else None
        self.needs_dq = any(p["kind"] != "lbs" for p in self.parts)
        # bones drawn: joints some vertex is weighted to (no scene-root cone, no unused helpers or
        # end sites), every joint with all_bones or when nothing is skinned
        used = np.zeros(J, bool)
        for _, sk in asset.skinned_meshes():
            used[sk.joints[sk.weights > 0].astype(np.int64)] = True
        self.bone_ids = np.arange(J) if all_bones or not used.any() else np.nonzero(used)[0]
        self._bind = asset.skeleton.bind_world().astype(np.float32)
        self.floor = None
        self.height = 1.0
        self.morphs = None
        if self.parts:
            from ..runtime.morph import asset_layout
            self.morphs = asset_layout(asset, first_only=False)   # every skinned mesh, in draw order
            if self.morphs is not None:
                lay = self.morphs
                vec4 = lambda a: np.concatenate([a, np.zeros((len(a), 1), np.float32)], 1).astype(np.float32)
                self.morph_ssbo = [c.buffer(reserve=max(lay.num_weights, 1) * 4), c.buffer(vec4(lay.deltas).tobytes()),
                                   c.buffer(vec4(lay.normal_deltas).tobytes()), c.buffer(lay.vinfo.tobytes())]
                self.morph_defaults = asset.morph_defaults()
        pp, pn = pyramid()
        self.pyr = c.vertex_array(self.bone_prog, [(c.buffer(pp.tobytes()), "3f", "in_pos"), (c.buffer(pn.tobytes()), "3f", "in_nrm")])
        self.skin_ssbo = c.buffer(reserve=J * 64)
        self.dq_ssbo = c.buffer(reserve=J * 32)
        # orient_bones gives one pyramid per joint, to its first child; the other children's bones
        # (branching joints: hips, chest, hands) are added as segment pyramids when drawing
        from ..runtime.orient import branch_pairs
        self.branch_pairs = branch_pairs(asset.skeleton)
        vis = np.zeros(J, bool)
        vis[self.bone_ids] = True
        bp = np.asarray(self.branch_pairs, np.int64).reshape(-1, 2)
        self.shown_pairs = bp[vis[bp[:, 0]] & vis[bp[:, 1]]]
        self.bone_ssbo = c.buffer(reserve=(J + len(self.branch_pairs)) * 64)
        self.grid_vao = None
        self.fbo = None
        if offscreen:
            self.fbo = c.framebuffer(color_attachments=[c.renderbuffer(size, samples=0)],
                                     depth_attachment=c.depth_renderbuffer(size))
        self.camera = None

    def _part(self, mesh, skin):
        """GPU buffers and material of one skinned mesh: base colour factor, vertex colours, texture."""
        c = self.ctx
        V = mesh.num_vertices
        uv = mesh.uvs if mesh.uvs is not None and len(mesh.uvs) == V else np.zeros((V, 2), np.float32)
        vc = getattr(mesh, "vertex_colors", None)
        vcol = np.ones((V, 4), np.float32) if vc is None else np.ascontiguousarray(vc, np.float32)
        tex_img = getattr(mesh, "texture", None)
        if mesh.uvs is None:
            tex_img = None
        color = getattr(mesh, "color", None)
        if color is None:      # the tan default only where the file gives no colour at all
            color = (1.0, 1.0, 1.0) if (tex_img is not None or vc is not None) else DEFAULT_SKIN
        bufs = [c.buffer(mesh.positions.tobytes()), c.buffer(mesh.normals.tobytes()),
                c.buffer(skin.joints.astype(np.int32).tobytes()), c.buffer(skin.weights.tobytes()),
                c.buffer(np.ascontiguousarray(uv, np.float32).tobytes()), c.buffer(vcol.tobytes())]
        ibo = c.buffer(mesh.triangles.astype(np.uint32).tobytes())
        kind = self.skinning if self.skinning != "auto" else _BY_METHOD[skin.method]
        prog = self._skin_prog(kind)
        attrs = [(bufs[0], "3f", "in_pos"), (bufs[1], "3f", "in_nrm"), (bufs[2], "4i", "in_joints"),
                 (bufs[3], "4f", "in_weights"), (bufs[4], "2f", "in_uv"), (bufs[5], "4f", "in_col")]
        if kind == "blended":
            bufs.append(c.buffer(np.ascontiguousarray(skin.dq_blend(), np.float32).tobytes()))
            attrs.append((bufs[6], "f", "in_dqw"))
        vao = c.vertex_array(prog, attrs, index_buffer=ibo)
        tex = None
        if tex_img is not None:
            import moderngl
            img = np.ascontiguousarray(np.asarray(tex_img, np.uint8))   # row 0 = top = UV v 0 = GL t 0: no flip
            tex = c.texture((img.shape[1], img.shape[0]), img.shape[2], img.tobytes())
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = True
        return {"vao": vao, "prog": prog, "kind": kind, "color": tuple(float(x) for x in np.asarray(color, float)[:3]),
                "tex": tex, "bufs": bufs, "ibo": ibo}

    def _skin_prog(self, kind):
        """The skin program of one kind ("lbs", "dqs", "blended"), compiled once per renderer."""
        if kind not in self._skin_progs:
            self._skin_progs[kind] = self.ctx.program(vertex_shader=_SKIN_SHADERS[kind], fragment_shader=SKIN_FS)
        return self._skin_progs[kind]

    def frame_bounds(self, worlds, ground=None):
        """Fit the camera and grid to world matrices over every frame to be drawn: (F, J, 4, 4).

        The grid is placed at the lowest skinned vertex over ``ground`` (G, J, 4, 4): world matrices
        over the whole clip(s), default ``worlds``; so feet touch the grid when a foot is down."""
        from ..runtime import skinning_matrices, skin_lbs
        worlds = np.asarray(worlds, np.float32)
        ground = worlds if ground is None else np.asarray(ground, np.float32)
        p = worlds[..., :3, 3].reshape(-1, 3)
        ax = 2 if self.up == "Z" else 1
        pairs = self.asset.skinned_meshes()
        floor = None
        if pairs:   # the skin extends beyond the joints: bound skinned vertices
            frames = worlds[np.linspace(0, len(worlds) - 1, min(len(worlds), 12)).astype(int)]
            gframes = ground[np.linspace(0, len(ground) - 1, min(len(ground), 32)).astype(int)]
            for mesh, skin in pairs:
                v = np.linspace(0, mesh.num_vertices - 1, min(mesh.num_vertices, 3000)).astype(int)
                sk = skin_lbs(skinning_matrices(self.asset.skeleton, np.ascontiguousarray(frames)),
                              mesh.positions[v], skin.joints[v], skin.weights[v])
                p = np.concatenate([p, sk.reshape(-1, 3)])
                low = skin_lbs(skinning_matrices(self.asset.skeleton, np.ascontiguousarray(gframes)),
                               mesh.positions, skin.joints, skin.weights)[..., ax].min()   # every vertex
                floor = float(low) if floor is None else min(floor, float(low))
        if floor is None:
            floor = float(min(p[:, ax].min(), ground[..., ax, 3].min()))
        lo, hi = p.min(0), p.max(0)
        self.camera = Camera(lo, hi, self.up)
        self.floor = floor
        self.height = max(float(np.max(hi - lo)), 1e-6)
        c = (lo + hi) / 2
        size = max(float(np.max(hi - lo)) * 1.6, 1e-3)
        step = 10 ** np.floor(np.log10(size / 4)) if size > 0 else 1.0
        g = grid([c[0], 0, c[2] if ax == 1 else c[1]], size, step, floor)
        if ax == 2:
            g = g[:, [0, 2, 1]]
        self.grid_vao = self.ctx.vertex_array(self.line_prog, [(self.ctx.buffer(g.tobytes()), "3f", "in_pos")])
        self.grid_step = float(step)
        self.grid_shift = np.zeros(3)

    def follow(self, root):
        """Track a character's world transform ``root`` (4, 4) (root motion): the camera moves with
        its horizontal position and the grid follows in whole grid steps (so it stays under the
        feet and its lines stay put in the world)."""
        p = np.asarray(root, np.float64)[:3, 3].copy()
        p[2 if self.up == "Z" else 1] = 0.0
        self.camera.offset = p
        self.grid_shift = np.round(p / self.grid_step) * self.grid_step

    def draw(self, skinning, bones, show="both", viewport=None, morph_weights=None):
        """Draw one character: skinning matrices (J,4,4) and bone pyramid matrices (J,4,4);
        ``morph_weights`` (W,) morph the mesh before skinning (default: the meshes' defaults)."""
        import moderngl
        c = self.ctx
        if self.fbo is not None:
            self.fbo.use()
        w, h = viewport or self.size
        c.viewport = (0, 0, w, h)
        c.clear(0.13, 0.14, 0.17, 1.0)
        c.enable(moderngl.DEPTH_TEST)
        vp = self.camera.matrix(w / h).astype(np.float32)
        vp_bytes = np.ascontiguousarray(vp.T).tobytes()
        light = (0.4, 0.9, 0.6) if self.up == "Y" else (0.4, -0.6, 0.9)
        if self.grid_vao is not None:
            shift = np.eye(4)
            shift[:3, 3] = getattr(self, "grid_shift", 0.0)
            self.line_prog["view_proj"].write(np.ascontiguousarray((vp @ shift).astype(np.float32).T).tobytes())
            self.line_prog["color"].value = (0.32, 0.34, 0.38)
            self.grid_vao.render(moderngl.LINES)
        if self.floor is not None:
            self._draw_shadow(skinning, vp_bytes)
        if show in ("skin", "both") and self.skin_vao is not None:
            if self.needs_dq:
                from ..runtime.skinning import dual_quaternions
                self.dq_ssbo.write(dual_quaternions(skinning).astype(np.float32).tobytes())
                self.dq_ssbo.bind_to_storage_buffer(2)
            nw = 0
            if self.morphs is not None:
                w = self.morph_defaults if morph_weights is None else np.asarray(morph_weights, np.float32)
                self.morph_ssbo[0].write(np.ascontiguousarray(w, np.float32).tobytes())
                for k, b in enumerate(self.morph_ssbo):
                    b.bind_to_storage_buffer(3 + k)
                nw = self.morphs.num_weights
            for part in self.parts:
                prog = part["prog"]
                prog["num_weights"].value = nw
                self._use(prog, self.skin_ssbo, 0, skinning, vp_bytes, part["color"], light)
                prog["vertex_base"].value = part["base"]
                prog["use_tex"].value = part["tex"] is not None
                if part["tex"] is not None:
                    part["tex"].use(0)
                    prog["tex"].value = 0
                part["vao"].render(moderngl.TRIANGLES)
        if show in ("bones", "both") or self.skin_vao is None:
            if show == "both" and self.skin_vao is not None:
                c.disable(moderngl.DEPTH_TEST)   # bones show through the skin
            b = np.asarray(bones, np.float32)
            shown = b[self.bone_ids]
            pairs = self.shown_pairs
            if len(pairs):         # extra segments to a joint's other children (both ends shown)
                from ..runtime.orient import segment_bones
                shown = np.concatenate([shown, segment_bones(b[:, :3, 3], pairs, b[:, :3, 0])])
            self._use(self.bone_prog, self.bone_ssbo, 1, shown, vp_bytes, (0.35, 0.75, 0.95), light)
            self.pyr.render(moderngl.TRIANGLES, instances=len(shown))
            c.enable(moderngl.DEPTH_TEST)

    def _draw_shadow(self, skinning, vp_bytes):
        """A soft contact shadow: a Gaussian ellipse on the floor under the drawn joints, stretched
        along their horizontal spread and fading as the lowest joint rises off the floor."""
        import moderngl
        ax = 2 if self.up == "Z" else 1
        hz = [0, 1] if ax == 2 else [0, 2]
        world = np.asarray(skinning, np.float32) @ self._bind            # skinning = world . inverse bind
        pts = world[self.bone_ids, :3, 3]
        if not len(pts) or not np.isfinite(pts).all():
            return
        h = self.height
        lift = pts[:, ax] - self.floor
        w = np.exp(-np.maximum(lift, 0) / (0.25 * h))                      # low joints count most
        xy = pts[:, hz]
        cen = (w[:, None] * xy).sum(0) / max(w.sum(), 1e-12)
        d = xy - cen
        cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / max(w.sum(), 1e-12)
        ev, evec = np.linalg.eigh(cov + np.eye(2) * 1e-12)
        radii = 2.2 * np.sqrt(np.maximum(ev, 0)) + 0.12 * h
        strength = 0.7 * float(np.exp(-max(float(lift.min()), 0.0) / (0.3 * h)))
        center, a3, b3 = np.zeros(3), np.zeros(3), np.zeros(3)
        center[hz] = cen
        center[ax] = self.floor + 1e-4 * h
        a3[hz] = evec[:, 1] * radii[1]
        b3[hz] = evec[:, 0] * radii[0]
        # a faint lit floor patch first, so the shadow reads on the dark background
        floor_r = 0.9 * h
        fa, fb = np.zeros(3), np.zeros(3)
        fa[hz[0]], fb[hz[1]] = floor_r, floor_r
        fc = center.copy()
        fc[ax] = self.floor + 0.5e-4 * h
        self._blob(vp_bytes, fc, fa, fb, 0.10, (1.0, 1.0, 1.0), 1.5)
        self._blob(vp_bytes, center, a3, b3, strength, (0.0, 0.0, 0.0), 3.0)

    def _blob(self, vp_bytes, center, a3, b3, strength, tint, falloff):
        import moderngl
        c = self.ctx
        prog = self.shadow_prog
        prog["view_proj"].write(vp_bytes)
        prog["center"].value = tuple(float(x) for x in center)
        prog["axis_a"].value = tuple(float(x) for x in a3)
        prog["axis_b"].value = tuple(float(x) for x in b3)
        prog["strength"].value = float(strength)
        prog["tint"].value = tint
        prog["falloff"].value = float(falloff)
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        c.depth_mask = False
        self.shadow_vao.render(moderngl.TRIANGLE_STRIP)
        c.depth_mask = True
        c.disable(moderngl.BLEND)

    @staticmethod
    def _use(prog, ssbo, binding, mats, vp_bytes, color, light):
        """Upload (J, 4, 4) matrices to a storage buffer (GLSL column-major) and set the lit uniforms."""
        ssbo.write(np.ascontiguousarray(np.asarray(mats, np.float32).transpose(0, 2, 1)).tobytes())
        ssbo.bind_to_storage_buffer(binding)
        prog["view_proj"].write(vp_bytes)
        prog["color"].value = color
        prog["light_dir"].value = light
        prog["alpha"].value = 1.0

    def read(self) -> np.ndarray:
        data = self.fbo.read(components=3)
        img = np.frombuffer(data, np.uint8).reshape(self.size[1], self.size[0], 3)
        return img[::-1].copy()
