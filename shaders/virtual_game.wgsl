// The delta-optimal virtual game of each environment: D_t = {u : Q(b,u) >= max Q - delta},
// as a bit mask of `mask_words` words (bit u % 32 of word u / 32).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read_write> mask: array<u32>;

@compute @workgroup_size(VG_BLOCK)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let e = gid.x;
    if e >= params.envs {
        return;
    }
    let na = params.joint_actions;
    var best = q[e * na];
    for (var u = 1u; u < na; u++) {
        best = max(best, q[e * na + u]);
    }
    let floor = best - params.delta;
    for (var w = 0u; w < params.mask_words; w++) {
        var bits = 0u;
        for (var b = 0u; b < 32u; b++) {
            let u = w * 32u + b;
            if u < na && q[e * na + u] >= floor {
                bits |= 1u << b;
            }
        }
        mask[e * params.mask_words + w] = bits;
    }
}
