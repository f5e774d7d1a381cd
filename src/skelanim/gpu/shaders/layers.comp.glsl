// layers.comp: a layer stack per character (ozz BlendingJob + additive layers, as
// runtime.blending.blend_layers): per (character, joint), the override layers in slot order give the
// running weighted mean (lerp T / S, slerp R by w / total so far; w = layer weight x mask weight),
// the rest pose fills in where the total is under the threshold, then the additive layers apply
// t += w·Δt, s *= 1 + w·(Δs − 1), r = r · slerp(identity, Δr, w). One invocation per (character, joint).
// Clips are sampled as animation.comp samples them (sample.glsl): compressed ones from their packed
// streams, the others from the dense buffers.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer TransSSBO { vec4 trans[]; };   // all frames of the dense clips
layout(std430, binding = 1) readonly buffer RotSSBO { vec4 rot[]; };
layout(std430, binding = 2) readonly buffer ScaleSSBO { vec4 scl[]; };
// #include keys.glsl
// #include packed.glsl
layout(std430, binding = 6) writeonly buffer LocalSSBO { Pose local_pose[]; };
layout(std430, binding = 40) readonly buffer LayerF { vec4 layer_f[]; };    // (n, l): (time, weight, -, -)
layout(std430, binding = 41) readonly buffer LayerI { ivec4 layer_i[]; };   // (n, l): (clip or -1, mask, mode, -)
layout(std430, binding = 42) readonly buffer Masks { float masks[]; };      // (M, J) per-joint weights
layout(std430, binding = 43) readonly buffer Rest { Pose rest[]; };         // (J) the skeleton's rest pose
uniform int num_joints;
uniform int num_chars;
uniform int num_layers;
uniform float threshold;

// #include sample.glsl

vec4 quat_mul(vec4 a, vec4 b) {
    return vec4(a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y, a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
                a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w, a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z);
}

void main() {
    uint gid = flat_id();
    if (gid >= uint(num_chars * num_joints)) return;
    int n = int(gid) / num_joints, j = int(gid) % num_joints;
    Pose o = rest[j];
    float tot = 0.0;
    for (int l = 0; l < num_layers; ++l) {
        ivec4 li = layer_i[n * num_layers + l];
        if (li.x < 0 || li.z != 0) continue;
        vec4 lf = layer_f[n * num_layers + l];
        float w = lf.y * masks[li.y * num_joints + j];
        if (w <= 0.0) continue;
        Pose p = sample_clip(li.x, lf.x, j);
        if (tot == 0.0) {                      // the first layer: a copy
            tot = w;
            o = p;
            continue;
        }
        tot += w;
        float f = w / tot;
        o.t = mix(o.t, p.t, f);
        o.s = mix(o.s, p.s, f);
        o.r = quat_slerp(o.r, p.r, f);
    }
    if (tot < threshold) {                     // ozz: the rest pose fills in up to the threshold
        Pose r = rest[j];
        float f = tot / threshold;
        o.t = mix(r.t, o.t, f);
        o.s = mix(r.s, o.s, f);
        o.r = quat_slerp(r.r, o.r, f);
    }
    for (int l = 0; l < num_layers; ++l) {
        ivec4 li = layer_i[n * num_layers + l];
        if (li.x < 0 || li.z != 1) continue;
        vec4 lf = layer_f[n * num_layers + l];
        float w = lf.y * masks[li.y * num_joints + j];
        if (w <= 0.0) continue;
        Pose p = sample_clip(li.x, lf.x, j);
        o.t.xyz += p.t.xyz * w;
        o.s.xyz *= vec3(1.0) + (p.s.xyz - vec3(1.0)) * w;
        o.r = quat_mul(o.r, quat_slerp(vec4(0.0, 0.0, 0.0, 1.0), p.r, w));
    }
    local_pose[gid] = o;
}
