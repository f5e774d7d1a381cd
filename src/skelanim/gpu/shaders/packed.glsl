// Sampling compressed clips (CLPZ) straight from their bit streams, the GLSL twin of
// compress/_sampler.py (pasted where "// #include packed.glsl" stands). The buffer's layout is in
// gpu/packed.py. Dequantization and the rebuilt component's sum of squares run in double, as on
// the CPU; the interpolation is the CPU's polynomial slerp in float.
layout(std430, binding = 31) readonly buffer Packed { uint pk[]; };

const int PK_HEADER = 12;
const uint PK_NONE = 0xFFFFFFFFu;

double pk_double(uint i) { return packDouble2x32(uvec2(pk[i], pk[i + 1u])); }

// w (0..24) bits at bit `bit` of the stream starting at word `base`
uint pk_bits(uint base, uint bit, uint w) {
    uint i = base + (bit >> 5u), sh = bit & 31u;
    uint v = pk[i] >> sh;
    if (sh != 0u) v |= pk[i + 1u] << (32u - sh);
    return w == 0u ? 0u : v & ((1u << w) - 1u);
}

// Eberly's polynomial slerp weight, as runtime/_numba_kernels.py
const float PK_U[8] = float[8](1.0 / 3.0, 1.0 / 10.0, 1.0 / 21.0, 1.0 / 36.0, 1.0 / 55.0, 1.0 / 78.0, 1.0 / 105.0,
                               1.85298109240830 / 136.0);
const float PK_V[8] = float[8](1.0 / 3.0, 2.0 / 5.0, 3.0 / 7.0, 4.0 / 9.0, 5.0 / 11.0, 6.0 / 13.0, 7.0 / 15.0,
                               1.85298109240830 * 8.0 / 17.0);
float pk_weight(float t, float xm1) {
    float tt = t * t, acc = 1.0;
    if (xm1 < -1e-3) {
        for (int i = 7; i >= 3; --i) acc = 1.0 + (PK_U[i] * tt - PK_V[i]) * xm1 * acc;
    }
    for (int i = 2; i >= 0; --i) acc = 1.0 + (PK_U[i] * tt - PK_V[i]) * xm1 * acc;
    return t * acc;
}

vec4 pk_slerp(vec4 a, vec4 b, float t) {
    float d = dot(a, b);
    if (d < 0.0) { b = -b; d = -d; }
    float xm1 = min(d, 1.0) - 1.0;
    vec4 q = pk_weight(1.0 - t, xm1) * a + pk_weight(t, xm1) * b;
    return q * inversesqrt(dot(q, q));
}

// the three dequantized components of key `k` (of segment g) of the track at record `tr`
dvec3 pk_key(uint tr, uint g, uint within, out uint L) {
    uint rec = pk[tr + 6u] + 3u * g;
    uint off = pk[rec], r0 = pk[rec + 1u], r1 = pk[rec + 2u];
    uint w = r0 >> 24u;
    L = r1 >> 24u;
    uint bit = off + within * 3u * w;
    uint base = pk[tr + 7u];
    const double inv255 = 1.0lf / 255.0lf;
    double inv = w > 0u ? 1.0lf / double((1u << w) - 1u) : 0.0lf;
    double h = w == 0u ? 0.5lf : 0.0lf;
    dvec3 v;
    for (int c = 0; c < 3; ++c) {
        double cmin = double(uintBitsToFloat(pk[tr + uint(c)]));
        double cext = double(uintBitsToFloat(pk[tr + 3u + uint(c)]));
        double lo = cmin + cext * (double((r0 >> (8u * uint(c))) & 255u) * inv255);
        double ext = cext * (double((r1 >> (8u * uint(c))) & 255u) * inv255);
        v[c] = lo + ext * (double(pk_bits(base, bit + uint(c) * w, w)) * inv + h);
    }
    return v;
}

// a rotation from its three stored components and the index of the rebuilt one
vec4 pk_quat(dvec3 v, uint L) {
    double ss = dot(v, v);
    float big = sqrt(float(max(0.0lf, 1.0lf - ss)));
    if (ss > 1.0lf) {
        v /= sqrt(ss);
        big = 0.0;
    }
    vec3 f = vec3(v);
    if (L == 0u) return vec4(big, f.x, f.y, f.z);
    if (L == 1u) return vec4(f.x, big, f.y, f.z);
    if (L == 2u) return vec4(f.x, f.y, big, f.z);
    return vec4(f.x, f.y, f.z, big);
}

uint pk_largest(uint hdr, uint tr, uint k, uint mode, uint L) {
    if (mode == 0u) return 3u;              // drop_w
    if (mode == 2u) return L;               // segment_largest: in the segment record
    uint a = pk[tr + 8u], na = pk[tr + 9u];
    return pk_bits(pk[hdr + 7u], (k * na + a) * 2u, 2u);
}

vec3 pk_lerp(vec3 a, vec3 b, float t) { return a + (b - a) * t; }   // the CPU's order (mix differs)

bool pk_is_packed(int clip) { return (pk[uint(clip * PK_HEADER)] & 1u) != 0u; }

// the dense buffers' row of a bank frame row (dense clips)
int pk_dense_row(int clip, int row) { return row + int(pk[uint(clip * PK_HEADER + 11)]); }

Pose sample_packed(int clip, float t_in, float duration, int j) {
    uint hdr = uint(clip * PK_HEADER);
    uint flags = pk[hdr], K = pk[hdr + 1u], G = pk[hdr + 2u];
    uint kt = pk[hdr + 3u], seg = pk[hdr + 4u];
    uint mode = (flags >> 8u) & 255u;
    int shift = int((flags >> 16u) & 255u) - 1;
    double t = clamp(double(t_in), 0.0lf, double(duration));
    int last = max(int(K) - 2, 0), i0;
    if ((flags & 2u) != 0u) {               // every frame kept: the interval is arithmetic
        i0 = clamp(int(t * pk_double(hdr + 8u)), 0, last);
    } else {                                // the last kept key at or before t
        int lo = 0, n = last + 1;
        while (n > 1) {
            int half_ = n >> 1;
            if (pk_double(kt + 2u * uint(lo + half_)) <= t) lo += half_;
            n -= half_;
        }
        i0 = lo;
    }
    int i1 = min(i0 + 1, int(K) - 1);
    double k0 = pk_double(kt + 2u * uint(i0)), k1 = pk_double(kt + 2u * uint(i1));
    float a = K > 1u ? 1.0 : 0.0;
    if (k1 > k0) a = float(clamp((t - k0) / (k1 - k0), 0.0lf, 1.0lf));
    uint g0;
    if (shift >= 0) g0 = min(uint(i0) >> uint(shift), G - 1u);
    else {
        int lo = 0, n = int(G);
        while (n > 1) {
            int half_ = n >> 1;
            if (int(pk[seg + uint(lo + half_)]) <= i0) lo += half_;
            n -= half_;
        }
        g0 = uint(lo);
    }
    uint g1 = uint(i1) < pk[seg + g0 + 1u] ? g0 : g0 + 1u;
    uint w0 = uint(i0) - pk[seg + g0], w1 = uint(i1) - pk[seg + g1];
    uint jt = pk[hdr + 5u] + 3u * uint(j), fx = pk[hdr + 6u] + 10u * uint(j);
    Pose p;
    uint L0, L1;
    uint tr = pk[jt];
    if (tr == PK_NONE) p.t = vec4(uintBitsToFloat(pk[fx]), uintBitsToFloat(pk[fx + 1u]), uintBitsToFloat(pk[fx + 2u]), 0.0);
    else p.t = vec4(pk_lerp(vec3(pk_key(tr, g0, w0, L0)), vec3(pk_key(tr, g1, w1, L1)), a), 0.0);
    tr = pk[jt + 1u];
    if (tr == PK_NONE) p.r = vec4(uintBitsToFloat(pk[fx + 3u]), uintBitsToFloat(pk[fx + 4u]), uintBitsToFloat(pk[fx + 5u]),
                                   uintBitsToFloat(pk[fx + 6u]));
    else {
        dvec3 u = pk_key(tr, g0, w0, L0), v = pk_key(tr, g1, w1, L1);
        p.r = pk_slerp(pk_quat(u, pk_largest(hdr, tr, uint(i0), mode, L0)),
                       pk_quat(v, pk_largest(hdr, tr, uint(i1), mode, L1)), a);
    }
    tr = pk[jt + 2u];
    if (tr == PK_NONE) p.s = vec4(uintBitsToFloat(pk[fx + 7u]), uintBitsToFloat(pk[fx + 8u]), uintBitsToFloat(pk[fx + 9u]), 0.0);
    else p.s = vec4(pk_lerp(vec3(pk_key(tr, g0, w0, L0)), vec3(pk_key(tr, g1, w1, L1)), a), 0.0);
    return p;
}
