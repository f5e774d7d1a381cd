// Shared by the compute shaders: quaternion helpers and the pose record (std430, vec4 aligned).
struct Pose { vec4 t; vec4 r; vec4 s; };

vec4 quat_slerp(vec4 a, vec4 b, float t) {
    float d = dot(a, b);
    if (d < 0.0) { b = -b; d = -d; }
    vec4 q;
    if (d > 0.9995) {
        q = mix(a, b, t);                    // small angle: normalized lerp
    } else {
        float th = acos(clamp(d, -1.0, 1.0));
        float s = sin(th);
        q = (sin((1.0 - t) * th) / s) * a + (sin(t * th) / s) * b;
    }
    return normalize(q);
}

mat4 trs_matrix(vec3 t, vec4 q, vec3 s) {
    float x = q.x, y = q.y, z = q.z, w = q.w;
    mat4 m;
    m[0] = vec4((1.0 - 2.0 * (y * y + z * z)) * s.x, 2.0 * (x * y + w * z) * s.x, 2.0 * (x * z - w * y) * s.x, 0.0);
    m[1] = vec4(2.0 * (x * y - w * z) * s.y, (1.0 - 2.0 * (x * x + z * z)) * s.y, 2.0 * (y * z + w * x) * s.y, 0.0);
    m[2] = vec4(2.0 * (x * z + w * y) * s.z, 2.0 * (y * z - w * x) * s.z, (1.0 - 2.0 * (x * x + y * y)) * s.z, 0.0);
    m[3] = vec4(t, 1.0);
    return m;
}

// Flat invocation index over a 2D dispatch (more than 65535 work groups are split over y).
uint flat_id() {
    return gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * gl_WorkGroupSize.x;
}
