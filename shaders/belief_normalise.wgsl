// Normalise each environment's corrected belief (one workgroup per environment). When the
// normaliser is zero or not finite, the belief becomes the prediction alone, renormalised
// (docs/model.md, "The common belief"), and `fallback[e]` is set.

// Bindings 0-9 are declared in dynamics.wgsl.
@group(0) @binding(10) var<storage, read> partial: array<f32>;
@group(0) @binding(11) var<storage, read_write> fallback: array<u32>;

var<workgroup> sums: array<f32, BLOCK>;

fn workgroup_sum(li: u32, v: f32) -> f32 {
    sums[li] = v;
    workgroupBarrier();
    for (var s = BLOCK / 2u; s > 0u; s >>= 1u) {
        if li < s {
            sums[li] += sums[li + s];
        }
        workgroupBarrier();
    }
    return workgroupUniformLoad(&sums[0]);
}

fn finite_positive(x: f32) -> bool {
    return x > 0.0 && x <= 3.4028235e38;
}

@compute @workgroup_size(BLOCK)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let e = wg.x;
    let base = e * params.joint_states;
    let live = skip[e] == 0u;
    // A skipped environment walks empty ranges, so that every barrier stays uniform.
    let blocks = select(0u, params.blocks, live);
    let states = select(0u, params.joint_states, live);
    var s = 0.0;
    for (var b = li; b < blocks; b += BLOCK) {
        s += partial[e * params.blocks + b];
    }
    let norm = workgroup_sum(li, s);
    if finite_positive(norm) {
        let inv = 1.0 / norm;
        for (var y = li; y < states; y += BLOCK) {
            belief_out[base + y] *= inv;
        }
    } else {
        var s2 = 0.0;
        for (var y = li; y < states; y += BLOCK) {
            let p = pull(base, y, actions[e]);
            belief_out[base + y] = p;
            s2 += p;
        }
        let norm2 = workgroup_sum(li, s2);
        let inv2 = 1.0 / norm2;
        for (var y = li; y < states; y += BLOCK) {
            belief_out[base + y] *= inv2;
        }
    }
    if li == 0u {
        fallback[e] = select(0u, 1u, live && !finite_positive(norm));
    }
}
