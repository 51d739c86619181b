//! The initial theta. `constant` sets every entry to `learn.theta0`. `relaxed` starts from an
//! optimistic table built from a relaxed model of the team:
//! - a joint action that collides gets `R_collision + gamma * R_goal * min_i W_i(x_i)`;
//! - any other gets `R_goal * min_i Q_i(x_i, u_i)`.
//! Here `Q_i` and `W_i` are robot i's optimal values for `E[gamma^(T_i - 1)]`, where `T_i` is the
//! step on which it reaches its goal cell, with the map to itself (value iteration on the
//! single-robot model).
//!
//! Why this is sound:
//! - The team is paid only once every robot is in its goal cell. So for every robot i, its
//!   return from `(x, u)` is at most `R_goal * Q_i(x_i, u_i)`, and the table bounds `Q*` from
//!   above. Optimism keeps every joint action that might be optimal worth trying, as a constant
//!   `theta0` does.
//! - Q-learning's fixed point does not depend on where theta starts, so the relaxed start
//!   changes how fast the +20 is found, not what is learnt. Without it, the goal has to be found
//!   by a random walk first.
//! - What the relaxation leaves out is exactly what the team has to learn: one robot yielding
//!   to another in a shared corridor, beyond the one-step collision rule. At such a belief the
//!   two orders are nearly tied, so `D_t` holds both, and agreeing on one is ABAP's job.

use crate::model::team::{COLLISION_REWARD, GOAL_REWARD, TeamGame};

/// `Q_i(s, a)` for robot `i` alone, `[s * 4 + a]`, value iteration to `tol`.
pub fn solo_q(game: &TeamGame, robot: usize, tol: f64) -> Vec<f64> {
    let goal = game.goal_cells[robot];
    let gamma = game.gamma;
    let mut w = vec![0.0f64; game.s1];
    let mut q = vec![0.0f64; game.s1 * 4];
    loop {
        let mut change = 0.0f64;
        for s in 0..game.s1 {
            for a in 0..4 {
                q[s * 4 + a] = game
                    .robot_moves(s, a)
                    .iter()
                    .map(|(to, p)| p * if to / 4 == goal { 1.0 } else { gamma * w[to] })
                    .sum::<f64>();
            }
            let best = q[s * 4..s * 4 + 4]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            change = change.max((best - w[s]).abs());
            w[s] = best;
        }
        if change < tol {
            return q;
        }
    }
}

/// The relaxed model's table, theta-shaped (joint state major). Joint states with two robots
/// in one cell, which no belief ever weighs, get 0.
pub fn relaxed_theta(game: &TeamGame) -> Vec<f32> {
    let q: Vec<Vec<f64>> = (0..game.robots).map(|i| solo_q(game, i, 1e-9)).collect();
    let w = |i: usize, s: usize| q[i][s * 4..s * 4 + 4].iter().copied().fold(0.0, f64::max);
    let na = game.joint_actions;
    let mut theta = vec![0.0f32; game.joint_states * na];
    for (x, row) in theta.chunks_mut(na).enumerate() {
        let t = game.decode(x);
        if !game.valid(&t) {
            continue;
        }
        let stay = (0..game.robots)
            .map(|i| w(i, t[i]))
            .fold(f64::INFINITY, f64::min);
        for (u, v) in row.iter_mut().enumerate() {
            *v = if game.collides(&t, u) {
                COLLISION_REWARD + game.gamma * GOAL_REWARD * stay
            } else {
                GOAL_REWARD
                    * (0..game.robots)
                        .map(|i| q[i][t[i] * 4 + game.action_of(u, i)])
                        .fold(f64::INFINITY, f64::min)
            } as f32;
        }
    }
    theta
}
