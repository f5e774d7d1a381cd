// animation.comp: sample each character's clip(s) at its time into local transforms.
// One invocation per (character, joint). Blending characters fill clip A's and clip B's locals,
// the others the local buffer directly.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer TransSSBO { vec4 trans[]; };   // all frames of all clips
layout(std430, binding = 1) readonly buffer RotSSBO { vec4 rot[]; };
layout(std430, binding = 2) readonly buffer ScaleSSBO { vec4 scl[]; };
layout(std430, binding = 3) readonly buffer ClipSSBO { vec4 clips[]; };    // (first frame, frames, fps or -1, duration)
layout(std430, binding = 24) readonly buffer KeyTimes { float key_times[]; };  // every clip's key times
layout(std430, binding = 4) readonly buffer StateF { vec4 state_f[]; };   // (time A, time B, factor, -)
layout(std430, binding = 5) readonly buffer StateI { ivec4 state_i[]; };  // (clip A, clip B, blending, -)
layout(std430, binding = 6) writeonly buffer LocalSSBO { Pose local_pose[]; };
layout(std430, binding = 7) writeonly buffer LocalA { Pose pose_a[]; };
layout(std430, binding = 8) writeonly buffer LocalB { Pose pose_b[]; };
uniform int num_joints;
uniform int num_chars;

// Key rows (global) i0, i1 and the blend factor at clip-local time t, as ClipBank.frame_coords:
// uniform clips (fps > 0) index directly, the others (fps = -1) binary-search their key times for
// the last key at or before t (right-continuous: at a step, two keys at one time, the later wins).
void clip_coords(int clip, float t, out int k0, out int k1, out float a) {
    vec4 c = clips[clip];
    int first = int(c.x), frames = int(c.y), last = max(frames - 2, 0);
    float tc = clamp(t, 0.0, c.w);
    int i0;
    if (c.z > 0.0) {
        float u = tc * c.z;
        i0 = clamp(int(floor(u)), 0, last);
        a = u - float(i0);
    } else {
        int lo = 0, hi = frames;
        while (lo < hi) {
            int mid = (lo + hi) >> 1;
            if (key_times[first + mid] <= tc) lo = mid + 1; else hi = mid;
        }
        i0 = clamp(lo - 1, 0, last);
        float t0 = key_times[first + i0], span = key_times[first + min(i0 + 1, frames - 1)] - t0;
        a = span > 0.0 ? (tc - t0) / span : 1.0;
    }
    a = frames > 1 ? clamp(a, 0.0, 1.0) : 0.0;
    k0 = first + i0;
    k1 = first + min(i0 + 1, frames - 1);
}

Pose sample_clip(int clip, float t, int j) {
    int f0, f1;
    float a;
    clip_coords(clip, t, f0, f1, a);
    int k0 = f0 * num_joints + j, k1 = f1 * num_joints + j;
    Pose p;
    p.t = mix(trans[k0], trans[k1], a);
    p.s = mix(scl[k0], scl[k1], a);
    p.r = quat_slerp(rot[k0], rot[k1], a);
    return p;
}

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
