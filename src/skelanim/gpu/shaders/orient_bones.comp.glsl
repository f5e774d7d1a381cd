// OrientBones.comp: world matrices + parent table -> bone pyramid transforms (see runtime/orient.py).
layout(local_size_x = 64) in;
layout(std430, binding = 9) readonly buffer ParentTable { int parent[]; };
layout(std430, binding = 10) readonly buffer WorldSSBO { mat4 world[]; };
layout(std430, binding = 13) readonly buffer FirstChild { int first_child[]; };
layout(std430, binding = 14) writeonly buffer OrientSSBO { mat4 orient[]; };
uniform int num_joints;
uniform int num_chars;
uniform float leaf_fraction;
uniform float leaf_length;

void main() {
    uint gid = flat_id();
    if (gid >= uint(num_chars * num_joints)) return;
    int n = int(gid) / num_joints, j = int(gid) % num_joints, base = n * num_joints;
    mat4 w = world[gid];
    vec3 pos = w[3].xyz;
    int c = first_child[j], p = parent[j];
    vec3 d;
    if (c >= 0) {
        d = world[base + c][3].xyz - pos;
    } else {
        vec3 dp = p >= 0 ? pos - world[base + p][3].xyz : vec3(0.0);
        float lp = length(dp);
        d = lp > 1e-8 ? dp * leaf_fraction : vec3(0.0, leaf_length, 0.0);
    }
    float len = length(d);
    vec3 y = len > 1e-12 ? d / len : vec3(0.0, 1.0, 0.0);
    vec3 ax = normalize(w[0].xyz), az = normalize(w[2].xyz);
    vec3 xa = ax - dot(ax, y) * y, xb = az - dot(az, y) * y;
    vec3 x = length(xa) > 0.1 ? normalize(xa) : normalize(xb);
    vec3 z = cross(x, y);
    orient[gid] = mat4(vec4(x * len, 0.0), vec4(y * len, 0.0), vec4(z * len, 0.0), vec4(pos, 1.0));
}
