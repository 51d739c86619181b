// Environments flagged in `reset` go back to the initial belief.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> reset: array<u32>;
@group(0) @binding(2) var<storage, read> initial: array<f32>;
@group(0) @binding(3) var<storage, read_write> belief: array<f32>;

@compute @workgroup_size(BLOCK)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wg: vec3<u32>) {
    let e = wg.y;
    let y = gid.x;
    if y < params.joint_states && reset[e] != 0u {
        belief[e * params.joint_states + y] = initial[y];
    }
}
