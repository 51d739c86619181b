// Predict and correct, unnormalised: belief_out(y) = O(z|y) sum_x P(y|x,u) belief_in(x), one
// invocation per (joint state, environment); each workgroup leaves its share of the
// normaliser in `partial`. Environments flagged SKIP copy their belief.

// Bindings 0-9 are declared in dynamics.wgsl.
@group(0) @binding(10) var<storage, read_write> partial: array<f32>;

var<workgroup> sums: array<f32, BLOCK>;

@compute @workgroup_size(BLOCK)
fn main(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wg: vec3<u32>,
) {
    let e = wg.y;
    let y = gid.x;
    let base = e * params.joint_states;
    var v = 0.0;
    if y < params.joint_states {
        if skip[e] != 0u {
            belief_out[base + y] = belief_in[base + y];
        } else {
            let pr = pull(base, y, actions[e]);
            if pr != 0.0 {
                v = likelihood_of(y, e * params.robots) * pr;
            }
            belief_out[base + y] = v;
        }
    }
    sums[li] = v;
    workgroupBarrier();
    for (var s = BLOCK / 2u; s > 0u; s >>= 1u) {
        if li < s {
            sums[li] += sums[li + s];
        }
        workgroupBarrier();
    }
    if li == 0u {
        partial[e * params.blocks + wg.x] = sums[0];
    }
}
