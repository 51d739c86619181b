//! Twin of `shaders/belief_normalise.wgsl`.

use super::belief_predict::predicted;
use super::layout::{Params, Tables};
use rayon::prelude::*;

#[allow(clippy::too_many_arguments)]
pub fn belief_normalise(
    p: &Params,
    tb: &Tables,
    actions: &[u32],
    skip: &[u32],
    belief_in: &[f32],
    belief_out: &mut [f32],
    partial: &[f32],
    fallback: &mut [u32],
) {
    let (j, b) = (p.j(), p.blocks as usize);
    belief_out
        .par_chunks_mut(j)
        .zip(fallback.par_iter_mut())
        .enumerate()
        .for_each(|(e, (out, fell))| {
            *fell = 0;
            if skip[e] != 0 {
                return;
            }
            let norm: f32 = partial[e * b..(e + 1) * b].iter().sum();
            if norm > 0.0 && norm.is_finite() {
                let inv = 1.0 / norm;
                out.iter_mut().for_each(|v| *v *= inv);
            } else {
                *fell = 1;
                let before = &belief_in[e * j..(e + 1) * j];
                for (y, v) in out.iter_mut().enumerate() {
                    *v = predicted(p, tb, before, y, actions[e] as usize);
                }
                let inv = 1.0 / out.iter().sum::<f32>();
                out.iter_mut().for_each(|v| *v *= inv);
            }
        });
}
