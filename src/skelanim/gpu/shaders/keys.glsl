// Key search shared by animation.comp, layers.comp and morph_weights.comp (pasted where "// #include keys.glsl" stands).
layout(std430, binding = 3) readonly buffer ClipSSBO { vec4 clips[]; };    // (first frame, frames, fps or -1, duration)
layout(std430, binding = 24) readonly buffer KeyTimes { float key_times[]; };  // every clip's key times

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
