"""Draw a skinned character (GPU vertex-shader skinning), its bone pyramids and a ground grid.

The skin uses the design's setup: separate VBOs for positions, normals, bone indices and weights,
an index buffer of triangles, all in one VAO; the skinning matrices Bᵢ·Mᵢ⁻¹ in a storage buffer.
"""
from __future__ import annotations

import numpy as np

from ..errors import BackendError, UsageError
from .meshes import pyramid, grid

SKIN_VS = """
#version 430
in vec3 in_pos; in vec3 in_nrm; in ivec4 in_joints; in vec4 in_weights;
layout(std430, binding = 0) readonly buffer SkinMats { mat4 skin_mat[]; };
uniform mat4 view_proj;
out vec3 v_nrm; out vec3 v_pos;
void main() {
    mat4 m = in_weights.x * skin_mat[in_joints.x] + in_weights.y * skin_mat[in_joints.y]
           + in_weights.z * skin_mat[in_joints.z] + in_weights.w * skin_mat[in_joints.w];
    vec4 p = m * vec4(in_pos, 1.0);
    v_pos = p.xyz;
    v_nrm = mat3(m) * in_nrm;
    gl_Position = view_proj * p;
}
"""
DQS_VS = """
#version 430
in vec3 in_pos; in vec3 in_nrm; in ivec4 in_joints; in vec4 in_weights;
layout(std430, binding = 2) readonly buffer DualQuats { vec4 dq[]; };   // per joint: real, dual
uniform mat4 view_proj;
out vec3 v_nrm; out vec3 v_pos;
vec3 qrot(vec4 q, vec3 v) { return v + 2.0 * cross(q.xyz, cross(q.xyz, v) + q.w * v); }
void main() {
    vec4 r0 = dq[2 * in_joints.x];
    vec4 br = vec4(0.0), bd = vec4(0.0);
    for (int k = 0; k < 4; ++k) {
        int j = in_joints[k];
        vec4 r = dq[2 * j], d = dq[2 * j + 1];
        float s = dot(r, r0) < 0.0 ? -1.0 : 1.0;        // blend in one hemisphere
        br += in_weights[k] * s * r;
        bd += in_weights[k] * s * d;
    }
    float n = length(br);
    br /= n; bd /= n;
    vec3 t = 2.0 * (br.w * bd.xyz - bd.w * br.xyz + cross(br.xyz, bd.xyz));
    v_pos = qrot(br, in_pos) + t;
    v_nrm = qrot(br, in_nrm);
    gl_Position = view_proj * vec4(v_pos, 1.0);
}
"""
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
LIT_FS = """
#version 430
in vec3 v_nrm; in vec3 v_pos;
uniform vec3 color; uniform vec3 light_dir; uniform float alpha;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_nrm);
    if (!gl_FrontFacing) n = -n;
    float d = max(dot(n, normalize(light_dir)), 0.0);
    float rim = pow(1.0 - abs(n.z), 2.0) * 0.15;
    f_color = vec4(color * (0.35 + 0.65 * d) + rim, alpha);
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


class Camera:
    """An orbit camera framing a bounding box (up axis Y or Z)."""

    def __init__(self, lo, hi, up="Y", yaw=35.0, pitch=12.0):
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        self.up = np.array([0, 0, 1.0]) if up == "Z" else np.array([0, 1.0, 0])
        self.yaw, self.pitch = yaw, pitch
        self.zoom = 1.0   # > 1 moves closer

    def matrix(self, aspect):
        c = (self.lo + self.hi) / 2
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

    def __init__(self, asset, size=(640, 480), ctx=None, offscreen=True, skinning="lbs", all_bones=False):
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
        if skinning not in ("lbs", "dqs"):
            raise UsageError(f"unknown skinning {skinning!r} (lbs, dqs)")
        self.skinning = skinning
        self.skin_prog = c.program(vertex_shader=SKIN_VS if skinning == "lbs" else DQS_VS, fragment_shader=LIT_FS)
        self.bone_prog = c.program(vertex_shader=BONE_VS, fragment_shader=LIT_FS)
        self.line_prog = c.program(vertex_shader=LINE_VS, fragment_shader=LINE_FS)
        ms = asset.merged_skin(first_only=False)
        self.skin_vao = None
        J = asset.skeleton.num_joints
        if ms is not None:
            mesh, skin = ms
            self.vbo = [c.buffer(mesh.positions.tobytes()), c.buffer(mesh.normals.tobytes()),
                        c.buffer(skin.joints.astype(np.int32).tobytes()), c.buffer(skin.weights.tobytes())]
            self.ibo = c.buffer(mesh.triangles.astype(np.uint32).tobytes())
            self.skin_vao = c.vertex_array(self.skin_prog, [(self.vbo[0], "3f", "in_pos"), (self.vbo[1], "3f", "in_nrm"),
                                                            (self.vbo[2], "4i", "in_joints"), (self.vbo[3], "4f", "in_weights")],
                                           index_buffer=self.ibo)
        pp, pn = pyramid()
        self.pyr = c.vertex_array(self.bone_prog, [(c.buffer(pp.tobytes()), "3f", "in_pos"), (c.buffer(pn.tobytes()), "3f", "in_nrm")])
        self.skin_ssbo = c.buffer(reserve=J * 64)
        self.dq_ssbo = c.buffer(reserve=J * 32)
        self.bone_ssbo = c.buffer(reserve=J * 64)
        self.grid_vao = None
        self.fbo = None
        if offscreen:
            self.fbo = c.framebuffer(color_attachments=[c.renderbuffer(size, samples=0)],
                                     depth_attachment=c.depth_renderbuffer(size))
        self.camera = None

    def frame_bounds(self, worlds):
        """Fit the camera and grid to world matrices over every frame to be drawn: (F, J, 4, 4)."""
        worlds = np.asarray(worlds, np.float32)
        p = worlds[..., :3, 3].reshape(-1, 3)
        ms = self.asset.merged_skin(first_only=False)
        if ms is not None:   # the skin extends beyond the joints: bound a sample of skinned vertices
            from ..runtime import skinning_matrices, skin_lbs
            mesh, skin = ms
            frames = worlds[np.linspace(0, len(worlds) - 1, min(len(worlds), 12)).astype(int)]
            v = np.linspace(0, mesh.num_vertices - 1, min(mesh.num_vertices, 3000)).astype(int)
            sk = skin_lbs(skinning_matrices(self.asset.skeleton, np.ascontiguousarray(frames)),
                          mesh.positions[v], skin.joints[v], skin.weights[v])
            p = np.concatenate([p, sk.reshape(-1, 3)])
        lo, hi = p.min(0), p.max(0)
        self.camera = Camera(lo, hi, self.up)
        ax = 2 if self.up == "Z" else 1
        floor = float(p[:, ax].min())
        c = (lo + hi) / 2
        size = max(float(np.max(hi - lo)) * 1.6, 1e-3)
        step = 10 ** np.floor(np.log10(size / 4)) if size > 0 else 1.0
        g = grid([c[0], 0, c[2] if ax == 1 else c[1]], size, step, floor)
        if ax == 2:
            g = g[:, [0, 2, 1]]
        self.grid_vao = self.ctx.vertex_array(self.line_prog, [(self.ctx.buffer(g.tobytes()), "3f", "in_pos")])

    def draw(self, skinning, bones, show="both", viewport=None):
        """Draw one character: skinning matrices (J,4,4) and bone pyramid matrices (J,4,4)."""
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
            self.line_prog["view_proj"].write(vp_bytes)
            self.line_prog["color"].value = (0.32, 0.34, 0.38)
            self.grid_vao.render(moderngl.LINES)
        if show in ("skin", "both") and self.skin_vao is not None:
            if self.skinning == "dqs":
                from ..runtime.skinning import dual_quaternions
                self.dq_ssbo.write(dual_quaternions(skinning).astype(np.float32).tobytes())
                self.dq_ssbo.bind_to_storage_buffer(2)
            self._use(self.skin_prog, self.skin_ssbo, 0, skinning, vp_bytes, (0.78, 0.62, 0.48), light)
            self.skin_vao.render(moderngl.TRIANGLES)
        if show in ("bones", "both") or self.skin_vao is None:
            if show == "both" and self.skin_vao is not None:
                c.disable(moderngl.DEPTH_TEST)   # bones show through the skin
            self._use(self.bone_prog, self.bone_ssbo, 1, bones, vp_bytes, (0.35, 0.75, 0.95), light)
            self.pyr.render(moderngl.TRIANGLES, instances=len(bones))
            c.enable(moderngl.DEPTH_TEST)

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
