// morph_weights.comp: each character's morph target weights, sampled at the same keys as its joints
// (lerp) and cross-faded like them (mix by the blend factor). One invocation per (character, weight).
layout(local_size_x = 64) in;
// #include keys.glsl
layout(std430, binding = 4) readonly buffer StateF { vec4 state_f[]; };   // (time A, time B, factor, -)
layout(std430, binding = 5) readonly buffer StateI { ivec4 state_i[]; };  // (clip A, clip B, blending, -)
layout(std430, binding = 25) readonly buffer ClipWeights { float clip_w[]; };  // (all frames, W)
layout(std430, binding = 26) writeonly buffer MorphWeights { float morph_w[]; };  // (characters, W)
uniform int num_chars;
uniform int num_weights;

float track(int clip, float t, int m) {
    int k0, k1;
    float a;
    clip_coords(clip, t, k0, k1, a);
    return mix(clip_w[k0 * num_weights + m], clip_w[k1 * num_weights + m], a);
}

void main() {
    uint gid = flat_id();
    if (gid >= uint(num_chars * num_weights)) return;
    int n = int(gid) / num_weights, m = int(gid) % num_weights;
    ivec4 si = state_i[n];
    vec4 sf = state_f[n];
    float w = track(si.y, sf.y, m);
    if (si.z != 0) w = mix(track(si.x, sf.x, m), w, sf.z);
    morph_w[gid] = w;
}
