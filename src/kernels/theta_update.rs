//! Twin of `shaders/theta_update.wgsl` (entry points `accumulate` and `apply`).

use super::layout::Params;

// One argument per binding of the shader's entry point.
#[allow(clippy::too_many_arguments)]
pub fn accumulate(
    p: &Params,
    actions: &[u32],
    coeff: &[f32],
    target: &[f32],
    belief: &[f32],
    theta: &[f32],
    theta_add: &mut [f32],
    visits: &mut [f32],
    theta_weight: &mut [f32],
) {
    let (j, na) = (p.j(), p.u());
    for e in 0..p.e() {
        if coeff[e] == 0.0 {
            continue;
        }
        for (y, &b) in belief[e * j..(e + 1) * j].iter().enumerate() {
            if b == 0.0 {
                continue;
            }
            let k = y * na + actions[e] as usize;
            let mut alpha = p.alpha0;
            if p.step == 1 {
                visits[k] += b;
                alpha = p.alpha0 * (1.0 + visits[k] / p.alpha_scale).powf(-p.alpha_power);
            }
            let w = alpha * b;
            let term = if p.form == 1 {
                target[e] - theta[k]
            } else {
                coeff[e]
            };
            theta_add[k] += w * term;
            theta_weight[k] += w;
        }
    }
}

pub fn apply(theta: &mut [f32], theta_add: &mut [f32], theta_weight: &mut [f32]) {
    for ((t, a), w) in theta
        .iter_mut()
        .zip(theta_add.iter_mut())
        .zip(theta_weight.iter_mut())
    {
        if *w != 0.0 {
            *t += *a / w.max(1.0);
        }
        *a = 0.0;
        *w = 0.0;
    }
}
