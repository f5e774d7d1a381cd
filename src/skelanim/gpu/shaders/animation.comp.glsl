// animation.comp: sample each character's clip(s) at its time into local transforms.
// One invocation per (character, joint). Blending characters fill clip A's and clip B's locals,
// the others the local buffer directly.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer TransSSBO { vec4 trans[]; };   // all frames of the dense clips
layout(std430, binding = 1) readonly buffer RotSSBO { vec4 rot[]; };
layout(std430, binding = 2) readonly buffer ScaleSSBO { vec4 scl[]; };
// #include keys.glsl
// #include packed.glsl
layout(std430, binding = 4) readonly buffer StateF { vec4 state_f[]; };   // (time A, time B, factor, -)
layout(std430, binding = 5) readonly buffer StateI { ivec4 state_i[]; };  // (clip A, clip B, blending, -)
layout(std430, binding = 6) writeonly buffer LocalSSBO { Pose local_pose[]; };
layout(std430, binding = 7) writeonly buffer LocalA { Pose pose_a[]; };
layout(std430, binding = 8) writeonly buffer LocalB { Pose pose_b[]; };
uniform int num_joints;
uniform int num_chars;

// #include sample.glsl

void main() {
    uint gid = flat_id();
    if (gid >= uint(num_chars * num_joints)) return;
    int n = int(gid) / num_joints, j = int(gid) % num_joints;
    ivec4 si = state_i[n];
    vec4 sf = state_f[n];
    if (si.z != 0) {
        pose_a[gid] = sample_clip(si.x, sf.x, j);
        pose_b[gid] = sample_clip(si.y, sf.y, j);
    } else {
        local_pose[gid] = sample_clip(si.y, sf.y, j);
    }
}
