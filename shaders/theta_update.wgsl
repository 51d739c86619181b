// The step's summed parameter update on the beliefs before the step, one invocation per
// joint state, environments taken in order. Semi-gradient (form 0): theta[y, a_e] +=
// coeff_e b_e(y). Soft aggregation (form 1): the terms coeff_e b_e(y) (target_e - theta[y, a_e])
// all read theta before the step, so they gather in `theta_add` and `apply` adds them.
// With per-entry step sizes (step 1) each term is scaled by alpha0 (1 + n / scale)^(-power),
// the entry's visit count n raised by b_e(y) first.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> actions: array<u32>;
@group(0) @binding(2) var<storage, read> coeff: array<f32>;
@group(0) @binding(3) var<storage, read> target_value: array<f32>;
@group(0) @binding(4) var<storage, read> belief: array<f32>;
@group(0) @binding(5) var<storage, read_write> theta: array<f32>;
@group(0) @binding(6) var<storage, read_write> theta_add: array<f32>;
@group(0) @binding(7) var<storage, read_write> visits: array<f32>;

@compute @workgroup_size(BLOCK)
fn accumulate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let y = gid.x;
    if y >= params.joint_states {
        return;
    }
    let na = params.joint_actions;
    for (var e = 0u; e < params.envs; e++) {
        let c = coeff[e];
        if c == 0.0 {
            continue;
        }
        let b = belief[e * params.joint_states + y];
        if b == 0.0 {
            continue;
        }
        let k = y * na + actions[e];
        var alpha = 1.0;
        if params.step == 1u {
            visits[k] += b;
            alpha = params.alpha0 * pow(1.0 + visits[k] / params.alpha_scale, -params.alpha_power);
        }
        if params.form == 0u {
            theta[k] += alpha * c * b;
        } else {
            theta_add[k] += alpha * c * b * (target_value[e] - theta[k]);
        }
    }
}

@compute @workgroup_size(BLOCK)
fn apply(@builtin(global_invocation_id) gid: vec3<u32>) {
    let y = gid.x;
    if y >= params.joint_states {
        return;
    }
    let na = params.joint_actions;
    for (var u = 0u; u < na; u++) {
        theta[y * na + u] += theta_add[y * na + u];
        theta_add[y * na + u] = 0.0;
    }
}
