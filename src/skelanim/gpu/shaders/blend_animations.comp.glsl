// blendAnimations.comp: blended locals = mix(A, B, factor) for T and S, slerp for R.
layout(local_size_x = 64) in;
layout(std430, binding = 4) readonly buffer StateF { vec4 state_f[]; };
layout(std430, binding = 5) readonly buffer StateI { ivec4 state_i[]; };
layout(std430, binding = 6) writeonly buffer LocalSSBO { Pose local_pose[]; };
layout(std430, binding = 7) readonly buffer LocalA { Pose pose_a[]; };
layout(std430, binding = 8) readonly buffer LocalB { Pose pose_b[]; };
uniform int num_joints;
uniform int num_chars;

void main() {
    uint gid = flat_id();
    if (gid >= uint(num_chars * num_joints)) return;
    int n = int(gid) / num_joints;
    if (state_i[n].z == 0) return;
    float f = state_f[n].z;
    Pose a = pose_a[gid], b = pose_b[gid], o;
    o.t = mix(a.t, b.t, f);
    o.s = mix(a.s, b.s, f);
    o.r = quat_slerp(a.r, b.r, f);
    local_pose[gid] = o;
}
