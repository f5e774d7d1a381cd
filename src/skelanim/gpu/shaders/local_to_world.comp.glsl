// localToWorld.comp: locals + parent table -> world matrices, and skinning matrices world * inverse bind.
// One invocation per character walks its joints in parent-first order.
layout(local_size_x = 64) in;
layout(std430, binding = 6) readonly buffer LocalSSBO { Pose local_pose[]; };
layout(std430, binding = 9) readonly buffer ParentTable { int parent[]; };
layout(std430, binding = 10) buffer WorldSSBO { mat4 world[]; };
layout(std430, binding = 11) readonly buffer InvBind { mat4 inv_bind[]; };
layout(std430, binding = 12) writeonly buffer SkinMats { mat4 skin_mat[]; };
// inheritance table (Skeleton.inherit_mode / inherit_source): mode | (source + 1) << 2
layout(std430, binding = 19) readonly buffer Inherit { int inherit[]; };
uniform int num_joints;
uniform int num_chars;
uniform int inherit_modes;   // 0: every joint inherits normally (plain parent products)

void main() {
    int n = int(flat_id());
    if (n >= num_chars) return;
    int base = n * num_joints;
    if (inherit_modes == 0) {
        for (int j = 0; j < num_joints; ++j) {
            Pose p = local_pose[base + j];
            mat4 m = trs_matrix(p.t.xyz, p.r, p.s.xyz);
            int pj = parent[j];
            mat4 w = pj < 0 ? m : world[base + pj] * m;
            world[base + j] = w;
            skin_mat[base + j] = w * inv_bind[j];
        }
        return;
    }
    // ufbx's composition: the walk keeps the unscaled world U in world[] with the inherited scale in
    // its bottom row (row 3, columns 0..2); a second pass makes world = U * diag(inherited scale).
    for (int j = 0; j < num_joints; ++j) {
        Pose p = local_pose[base + j];
        mat4 m = trs_matrix(p.t.xyz, p.r, vec3(1.0));
        vec3 s = p.s.xyz;
        int pj = parent[j];
        mat4 u = m;
        if (pj >= 0) {
            mat4 up = world[base + pj];
            vec3 sp = vec3(up[0].w, up[1].w, up[2].w);
            up[0].w = 0.0; up[1].w = 0.0; up[2].w = 0.0;
            m[3].xyz *= sp;
            int mode = inherit[j] & 3;
            int k = (inherit[j] >> 2) - 1;
            if (mode == 0) {
                m[0].xyz *= sp; m[1].xyz *= sp; m[2].xyz *= sp;
            } else if (k >= 0) {
                mat4 wk = world[base + k];
                s *= vec3(wk[0].w, wk[1].w, wk[2].w);
            }
            u = up * m;
        }
        u[0].w = s.x; u[1].w = s.y; u[2].w = s.z;
        world[base + j] = u;
    }
    for (int j = 0; j < num_joints; ++j) {
        mat4 u = world[base + j];
        vec3 s = vec3(u[0].w, u[1].w, u[2].w);
        u[0] = vec4(u[0].xyz * s.x, 0.0);
        u[1] = vec4(u[1].xyz * s.y, 0.0);
        u[2] = vec4(u[2].xyz * s.z, 0.0);
        world[base + j] = u;
        skin_mat[base + j] = u * inv_bind[j];
    }
}
