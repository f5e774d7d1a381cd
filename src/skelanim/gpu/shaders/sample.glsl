// A clip's local pose at clip-local time t for joint j: compressed clips (CLPZ) from their packed
// streams (packed.glsl), the others from the dense T / R / S buffers, whose rows are shifted past
// the packed clips' frames (pk_dense_row). Shared by animation.comp and layers.comp (pasted where
// "// #include sample.glsl" stands): each declares bindings 0-2 (trans / rot / scl), includes
// keys.glsl and packed.glsl and declares `uniform int num_joints` before it.
Pose sample_clip(int clip, float t, int j) {
    if (pk_is_packed(clip)) return sample_packed(clip, t, clips[clip].w, j);   // compressed: its streams
    int f0, f1;
    float a;
    clip_coords(clip, t, f0, f1, a);
    int k0 = pk_dense_row(clip, f0) * num_joints + j, k1 = pk_dense_row(clip, f1) * num_joints + j;
    Pose p;
    p.t = mix(trans[k0], trans[k1], a);
    p.s = mix(scl[k0], scl[k1], a);
    p.r = quat_slerp(rot[k0], rot[k1], a);
    return p;
}
