//! Twin of `shaders/belief_key.wgsl`.

use super::layout::{KEY_LEN, KeyEntry, NONE, Params};
use rayon::prelude::*;

pub fn belief_key(p: &Params, belief: &[f32], keys: &mut [KeyEntry]) {
    let (j, k) = (p.j(), KEY_LEN as usize);
    keys.par_chunks_mut(k).enumerate().for_each(|(e, out)| {
        let mut all: Vec<(u32, f32)> = belief[e * j..(e + 1) * j]
            .iter()
            .enumerate()
            .filter(|(_, b)| **b > 0.0)
            .map(|(y, &b)| (y as u32, b))
            .collect();
        all.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        for (s, slot) in out.iter_mut().enumerate() {
            *slot = match all.get(s) {
                Some(&(idx, p)) => KeyEntry { idx, p },
                None => KeyEntry { idx: NONE, p: 0.0 },
            };
        }
    });
}
