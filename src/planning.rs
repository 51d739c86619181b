//! Planning on the fully observable team game: value iteration, and QMDP's table built on it.
//! Used by the relaxed start of `learn::init` and by the QMDP baseline.

use crate::model::team::{COLLISION_REWARD, GOAL_REWARD, TeamGame};
use rayon::prelude::*;

/// QMDP's table: value iteration on the fully observable team game, as a theta-shaped
/// `Q*(x, u)` (so `sum_x b(x) Q*(x, u)` is the same product as CAQL's Q-values). A goal step
/// is terminal; invalid joint states keep 0.
pub fn qmdp(game: &TeamGame) -> Vec<f32> {
    value_iteration(game, true)
}

/// Value iteration on the fully observable team game, to 1e-6. Without `collisions`, the
/// robots move independently and may share a cell (the relaxed game of `learn::init`), so every
/// joint-state index is a state.
pub fn value_iteration(game: &TeamGame, collisions: bool) -> Vec<f32> {
    let (nx, na, gamma) = (game.joint_states, game.joint_actions, game.gamma);
    let valid: Vec<bool> = (0..nx)
        .map(|x| !collisions || game.valid(&game.decode(x)))
        .collect();
    let goal: Vec<bool> = (0..nx).map(|x| game.is_goal(&game.decode(x))).collect();
    let mut v = vec![0.0f64; nx];
    let mut q = vec![0.0f64; nx * na];
    let mut w = vec![0.0f64; nx];
    for _ in 0..2000 {
        // What reaching y is worth, read once per successor below.
        w.par_iter_mut()
            .enumerate()
            .for_each(|(y, w)| *w = if goal[y] { GOAL_REWARD } else { gamma * v[y] });
        let w = &w;
        q.par_chunks_mut(na).enumerate().for_each(|(x, row)| {
            if !valid[x] {
                return;
            }
            let t = game.decode(x);
            for (u, qu) in row.iter_mut().enumerate() {
                let mut s = 0.0;
                let mut add = |y: usize, p: f64| s += p * w[y];
                *qu = if collisions && game.collides(&t, u) {
                    COLLISION_REWARD + gamma * v[x]
                } else {
                    game.for_each_independent_move(x, u, &mut add);
                    s
                };
            }
        });
        let next: Vec<f64> = q
            .par_chunks(na)
            .enumerate()
            .map(|(x, row)| {
                if valid[x] {
                    row.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                } else {
                    0.0
                }
            })
            .collect();
        let change = next
            .iter()
            .zip(&v)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        v = next;
        if change < 1e-6 {
            break;
        }
    }
    q.into_iter().map(|x| x as f32).collect()
}
