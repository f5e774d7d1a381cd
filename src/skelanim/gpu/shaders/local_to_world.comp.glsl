// localToWorld.comp: locals + parent table -> world matrices, and skinning matrices world * inverse bind.
// One invocation per character walks its joints in parent-first order.
layout(local_size_x = 64) in;
layout(std430, binding = 6) readonly buffer LocalSSBO { Pose local_pose[]; };
layout(std430, binding = 9) readonly buffer ParentTable { int parent[]; };
layout(std430, binding = 10) buffer WorldSSBO { mat4 world[]; };
layout(std430, binding = 11) readonly buffer InvBind { mat4 inv_bind[]; };
layout(std430, binding = 12) writeonly buffer SkinMats { mat4 skin_mat[]; };
layout(std430, binding = 19) readonly buffer ScaleComp { int scale_comp[]; };   // segment scale compensation
uniform int num_joints;
uniform int num_chars;

void main() {
    int n = int(flat_id());
    if (n >= num_chars) return;
    int base = n * num_joints;
    for (int j = 0; j < num_joints; ++j) {
        Pose p = local_pose[base + j];
        mat4 m = trs_matrix(p.t.xyz, p.r, p.s.xyz);
        int pj = parent[j];
        if (pj >= 0 && scale_comp[j] != 0) {
            vec3 inv = 1.0 / local_pose[base + pj].s.xyz;
            m[0].xyz *= inv; m[1].xyz *= inv; m[2].xyz *= inv;
        }
        mat4 w = pj < 0 ? m : world[base + pj] * m;
        world[base + j] = w;
        skin_mat[base + j] = w * inv_bind[j];
    }
}
