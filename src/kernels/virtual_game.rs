//! Twin of `shaders/virtual_game.wgsl`.

use super::layout::Params;

pub fn virtual_game(p: &Params, q: &[f32], mask: &mut [u32]) {
    let (na, w) = (p.u(), p.mask_words as usize);
    for e in 0..p.e() {
        let qe = &q[e * na..(e + 1) * na];
        let best = qe.iter().copied().fold(qe[0], f32::max);
        let floor = best - p.delta;
        let m = &mut mask[e * w..(e + 1) * w];
        m.fill(0);
        for (u, &v) in qe.iter().enumerate() {
            if v >= floor {
                m[u / 32] |= 1 << (u % 32);
            }
        }
    }
}
