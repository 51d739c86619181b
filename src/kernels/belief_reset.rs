//! Twin of `shaders/belief_reset.wgsl`.

use super::layout::Params;

pub fn belief_reset(p: &Params, reset: &[u32], initial: &[f32], belief: &mut [f32]) {
    for (e, b) in belief.chunks_mut(p.j()).enumerate() {
        if reset[e] != 0 {
            b.copy_from_slice(initial);
        }
    }
}
