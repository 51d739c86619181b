// Q(b_e, u) = sum_y b_e(y) theta[y, u] for every environment and joint action, one workgroup
// per environment, joint actions taken Q_CHUNK at a time.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> belief: array<f32>;
@group(0) @binding(2) var<storage, read> theta: array<f32>;
@group(0) @binding(3) var<storage, read_write> q: array<f32>;

var<workgroup> part: array<f32, Q_BLOCK * Q_CHUNK>;

@compute @workgroup_size(Q_BLOCK)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let e = wg.x;
    let base = e * params.joint_states;
    let na = params.joint_actions;
    for (var u0 = 0u; u0 < na; u0 += Q_CHUNK) {
        let width = min(Q_CHUNK, na - u0);
        var acc: array<f32, Q_CHUNK>;
        for (var y = li; y < params.joint_states; y += Q_BLOCK) {
            let b = belief[base + y];
            if b != 0.0 {
                let row = y * na + u0;
                for (var k = 0u; k < width; k++) {
                    acc[k] += b * theta[row + k];
                }
            }
        }
        for (var k = 0u; k < Q_CHUNK; k++) {
            part[k * Q_BLOCK + li] = acc[k];
        }
        workgroupBarrier();
        for (var s = Q_BLOCK / 2u; s > 0u; s >>= 1u) {
            if li < s {
                for (var k = 0u; k < Q_CHUNK; k++) {
                    part[k * Q_BLOCK + li] += part[k * Q_BLOCK + li + s];
                }
            }
            workgroupBarrier();
        }
        if li < width {
            q[e * na + u0 + li] = part[li * Q_BLOCK];
        }
        workgroupBarrier();
    }
}
