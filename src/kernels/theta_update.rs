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
    theta: &mut [f32],
    theta_add: &mut [f32],
    visits: &mut [f32],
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
            let mut alpha = 1.0f32;
            if p.step == 1 {
                visits[k] += b;
                alpha = p.alpha0 * (1.0 + visits[k] / p.alpha_scale).powf(-p.alpha_power);
            }
            if p.form == 0 {
                theta[k] += alpha * coeff[e] * b;
            } else {
                theta_add[k] += alpha * coeff[e] * b * (target[e] - theta[k]);
            }
        }
    }
}

pub fn apply(theta: &mut [f32], theta_add: &mut [f32]) {
    for (t, a) in theta.iter_mut().zip(theta_add.iter_mut()) {
        *t += *a;
        *a = 0.0;
    }
}
