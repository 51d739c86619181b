//! Twin of `shaders/belief_predict.wgsl`.

use super::layout::{NONE, Params, Tables};
use rayon::prelude::*;

pub(crate) fn decode(p: &Params, x: usize) -> [usize; 4] {
    let mut t = [0; 4];
    let mut v = x;
    for slot in t.iter_mut().take(p.n()) {
        *slot = v % p.s1 as usize;
        v /= p.s1 as usize;
    }
    t
}

fn distinct_cells(p: &Params, t: &[usize; 4]) -> bool {
    (1..p.n()).all(|i| (0..i).all(|j| t[i] / 4 != t[j] / 4))
}

fn own(u: usize, i: usize) -> usize {
    (u >> (2 * i)) & 3
}

fn collision(p: &Params, tb: &Tables, t: &[usize; 4], u: usize) -> bool {
    let cells = |i: usize| {
        let r = (t[i] * 4 + own(u, i)) * 4;
        &tb.support[r..r + 3]
    };
    (1..p.n()).any(|i| (0..i).any(|j| cells(i).iter().any(|&c| c != NONE && cells(j).contains(&c))))
}

/// What `before` (one environment's belief) puts on `y` under joint action `u`.
pub(crate) fn predicted(p: &Params, tb: &Tables, before: &[f32], y: usize, u: usize) -> f32 {
    let t = decode(p, y);
    if !distinct_cells(p, &t) {
        return 0.0;
    }
    let mut sum = if collision(p, tb, &t, u) {
        before[y]
    } else {
        0.0
    };
    let n = p.n();
    let ranges: Vec<std::ops::Range<usize>> = (0..n)
        .map(|i| {
            let r = t[i] * 4 + own(u, i);
            tb.pre_start[r] as usize..tb.pre_start[r + 1] as usize
        })
        .collect();
    if ranges.iter().any(|r| r.is_empty()) {
        return sum;
    }
    // Predecessor combinations, robot 0 varying fastest.
    let combos: usize = ranges.iter().map(|r| r.len()).product();
    for c in 0..combos {
        let (mut rest, mut x, mut prob, mut idx, mut place) = (c, [0usize; 4], 1.0f32, 0, 1);
        for i in 0..n {
            let e = tb.pre[ranges[i].start + rest % ranges[i].len()];
            rest /= ranges[i].len();
            x[i] = e.state as usize;
            prob *= e.p;
            idx += e.state as usize * place;
            place *= p.s1 as usize;
        }
        if distinct_cells(p, &x) && !collision(p, tb, &x, u) && before[idx] != 0.0 {
            sum += prob * before[idx];
        }
    }
    sum
}

pub(crate) fn likelihood(p: &Params, tb: &Tables, y: usize, z: &[u32]) -> f32 {
    let t = decode(p, y);
    (0..p.n()).fold(1.0f32, |l, i| {
        l * tb.likelihood[t[i] * p.obs_symbols as usize + z[i] as usize]
    })
}

#[allow(clippy::too_many_arguments)]
pub fn belief_predict(
    p: &Params,
    tb: &Tables,
    actions: &[u32],
    obs: &[u32],
    skip: &[u32],
    belief_in: &[f32],
    belief_out: &mut [f32],
    partial: &mut [f32],
) {
    let (j, b) = (p.j(), p.blocks as usize);
    let block = super::layout::BLOCK as usize;
    belief_out
        .par_chunks_mut(j)
        .zip(partial.par_chunks_mut(b))
        .enumerate()
        .for_each(|(e, (out, part))| {
            let before = &belief_in[e * j..(e + 1) * j];
            let z = &obs[e * p.n()..(e + 1) * p.n()];
            part.fill(0.0);
            for y in 0..j {
                if skip[e] != 0 {
                    out[y] = before[y];
                    continue;
                }
                let pr = predicted(p, tb, before, y, actions[e] as usize);
                let v = if pr != 0.0 {
                    likelihood(p, tb, y, z) * pr
                } else {
                    0.0
                };
                out[y] = v;
                part[y / block] += v;
            }
        });
}
