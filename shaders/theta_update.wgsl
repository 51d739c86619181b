// The step's batched parameter update on the beliefs before the step, one invocation per
// joint state, environments taken in order (docs/model.md, "One update from many
// environments"). Environment e gives entry k = (y, a_e) the weight w = alpha b_e(y) and the
// term w c, where c is coeff_e (semi-gradient, form 0) or target_e - theta[k] (soft
// aggregation, form 1, theta as before the step). `accumulate` gathers both sums in
// `theta_add` and `theta_weight`; `apply` moves theta[k] by sum(w c) / max(1, sum(w)), so no
// entry passes its targets however many environments share it. alpha is params.alpha0
// (step 0), or the entry's own alpha0 (1 + n / scale)^(-power) (step 1), its visit count n
// raised by b_e(y) first.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> actions: array<u32>;
@group(0) @binding(2) var<storage, read> coeff: array<f32>;
@group(0) @binding(3) var<storage, read> target_value: array<f32>;
@group(0) @binding(4) var<storage, read> belief: array<f32>;
@group(0) @binding(5) var<storage, read_write> theta: array<f32>;
@group(0) @binding(6) var<storage, read_write> theta_add: array<f32>;
@group(0) @binding(7) var<storage, read_write> visits: array<f32>;
@group(0) @binding(8) var<storage, read_write> theta_weight: array<f32>;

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
        var alpha = params.alpha0;
        if params.step == 1u {
            visits[k] += b;
            alpha = params.alpha0 * pow(1.0 + visits[k] / params.alpha_scale, -params.alpha_power);
        }
        let w = alpha * b;
        var term = c;
        if params.form == 1u {
            term = target_value[e] - theta[k];
        }
        theta_add[k] += w * term;
        theta_weight[k] += w;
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
        let k = y * na + u;
        let w = theta_weight[k];
        if w != 0.0 {
            theta[k] += theta_add[k] / max(1.0, w);
        }
        theta_add[k] = 0.0;
        theta_weight[k] = 0.0;
    }
}
