//! Twin of `shaders/q_values.wgsl`.

use super::layout::Params;
use rayon::prelude::*;

pub fn q_values(p: &Params, belief: &[f32], theta: &[f32], q: &mut [f32]) {
    let (j, na) = (p.j(), p.u());
    q.par_chunks_mut(na).enumerate().for_each(|(e, qe)| {
        qe.fill(0.0);
        for (y, &b) in belief[e * j..(e + 1) * j].iter().enumerate() {
            if b != 0.0 {
                for (v, t) in qe.iter_mut().zip(&theta[y * na..(y + 1) * na]) {
                    *v += b * t;
                }
            }
        }
    });
}
