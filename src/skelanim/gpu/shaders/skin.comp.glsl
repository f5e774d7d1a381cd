// skin.comp: morph targets, then linear blend skinning (or, per Skin.method, dual-quaternion skinning
// blended per vertex: (1 - b) * linear + b * DQ with b = dq_w[v]), for read-back / headless use.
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
layout(std430, binding = 30) readonly buffer DqWeights { float dq_w[]; };         // (V,) share of DQ skinning
uniform int skin_dq;        // 0: linear only (dq_w unused)
uniform int num_weights;
uniform int num_joints;
uniform int num_chars;
uniform int num_vertices;

// rotation part of a skinning matrix (columns normalized: scale dropped) as a unit quaternion (x, y, z, w)
vec4 rigid_quat(mat4 m) {
    mat3 r = mat3(normalize(m[0].xyz), normalize(m[1].xyz), normalize(m[2].xyz));
    float m00 = r[0][0], m11 = r[1][1], m22 = r[2][2];
    float tr = m00 + m11 + m22;
    vec4 q;
    if (tr >= m00 && tr >= m11 && tr >= m22) {
        float s = sqrt(max(1.0 + tr, 1e-30)) * 2.0;
        q = vec4((r[1][2] - r[2][1]) / s, (r[2][0] - r[0][2]) / s, (r[0][1] - r[1][0]) / s, 0.25 * s);
    } else if (m00 >= m11 && m00 >= m22) {
        float s = sqrt(max(1.0 + m00 - m11 - m22, 1e-30)) * 2.0;
        q = vec4(0.25 * s, (r[1][0] + r[0][1]) / s, (r[2][0] + r[0][2]) / s, (r[1][2] - r[2][1]) / s);
    } else if (m11 >= m22) {
        float s = sqrt(max(1.0 - m00 + m11 - m22, 1e-30)) * 2.0;
        q = vec4((r[1][0] + r[0][1]) / s, 0.25 * s, (r[2][1] + r[1][2]) / s, (r[2][0] - r[0][2]) / s);
    } else {
        float s = sqrt(max(1.0 - m00 - m11 + m22, 1e-30)) * 2.0;
        q = vec4((r[2][0] + r[0][2]) / s, (r[2][1] + r[1][2]) / s, 0.25 * s, (r[0][1] - r[1][0]) / s);
    }
    return normalize(q);
}

vec4 qmul(vec4 a, vec4 b) {
    return vec4(a.w * b.xyz + b.w * a.xyz + cross(a.xyz, b.xyz), a.w * b.w - dot(a.xyz, b.xyz));
}

// dual-quaternion skinning of p (Kavan et al.), as skinning.skin_dqs: signs aligned to the first influence
vec3 dq_skin(int base, ivec4 jj, vec4 ww, vec3 p) {
    vec4 br = vec4(0.0), bd = vec4(0.0), q0 = vec4(0.0);
    for (int k = 0; k < 4; ++k) {
        float w = ww[k];
        if (k > 0 && w == 0.0) continue;
        mat4 m = skin_mat[base + jj[k]];
        vec4 q = rigid_quat(m);
        if (k == 0) q0 = q;
        float sg = dot(q, q0) < 0.0 ? -1.0 : 1.0;
        vec4 d = 0.5 * qmul(vec4(m[3].xyz, 0.0), q);
        br += w * sg * q;
        bd += w * sg * d;
    }
    float n = length(br);
    br /= n; bd /= n;
    vec3 t = 2.0 * qmul(bd, vec4(-br.xyz, br.w)).xyz;
    return p + 2.0 * cross(br.xyz, cross(br.xyz, p) + br.w * p) + t;
}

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
    vec3 lin = (m * vec4(p, 1.0)).xyz;
    if (skin_dq != 0 && dq_w[v] > 0.0) lin = mix(lin, dq_skin(base, jj, ww, p), dq_w[v]);
    skinned[gid] = vec4(lin, 1.0);
}
