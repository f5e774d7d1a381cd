// skin.comp: morph targets, then linear blend skinning, for read-back / headless use.
// One invocation per (character, vertex). Morphs: p + sum_k w[first + k] * delta[base + k * stride]
// with (base, stride, first, count) per vertex (runtime/morph.py's layout).
layout(local_size_x = 128) in;
layout(std430, binding = 12) readonly buffer SkinMats { mat4 skin_mat[]; };
layout(std430, binding = 15) readonly buffer Positions { vec4 positions[]; };
layout(std430, binding = 16) readonly buffer Joints { ivec4 joints[]; };
layout(std430, binding = 17) readonly buffer Weights { vec4 weights[]; };
layout(std430, binding = 18) writeonly buffer Skinned { vec4 skinned[]; };
layout(std430, binding = 26) readonly buffer MorphWeights { float morph_w[]; };  // (characters, W)
layout(std430, binding = 27) readonly buffer MorphDeltas { vec4 morph_d[]; };
layout(std430, binding = 29) readonly buffer MorphInfo { ivec4 morph_v[]; };
uniform int num_weights;
uniform int num_joints;
uniform int num_chars;
uniform int num_vertices;

void main() {
    uint gid = flat_id();
    if (gid >= uint(num_chars * num_vertices)) return;
    int n = int(gid) / num_vertices, v = int(gid) % num_vertices, base = n * num_joints;
    ivec4 jj = joints[v];
    vec4 ww = weights[v];
    mat4 m = ww.x * skin_mat[base + jj.x] + ww.y * skin_mat[base + jj.y]
           + ww.z * skin_mat[base + jj.z] + ww.w * skin_mat[base + jj.w];
    vec3 p = positions[v].xyz;
    if (num_weights > 0) {
        ivec4 mi = morph_v[v];
        for (int k = 0; k < mi.w; ++k) {
            float w = morph_w[n * num_weights + mi.z + k];
            if (w != 0.0) p += w * morph_d[mi.x + k * mi.y].xyz;
        }
    }
    skinned[gid] = vec4((m * vec4(p, 1.0)).xyz, 1.0);
}
