//! The initial theta. `constant` sets every entry to `learn.theta0`. `relaxed` (the default)
//! starts from an optimistic table: the team game's optimal Q-values with the interaction
//! between the robots relaxed. `solo` is a looser bound from each robot alone.
//!
//! The relaxed game lets robots pass through each other: there is no collision rule, and each
//! robot moves by the single-robot model whatever the others do. It is solved by value
//! iteration on the fully observable game. The one-step collision rule is then put back, so a
//! joint action that collides in x starts at `R_collision + gamma V_relaxed(x)`.
//!
//! Why this is sound:
//! - Any team policy of the real game can be followed in the relaxed one. Where the real game
//!   collides, the relaxed one stays put too (stay is the identity) and pays 0, not -10. So
//!   `V_relaxed >= V*`, and the table bounds `Q*` from above. That optimism keeps every joint
//!   action that might be optimal worth trying, as a constant `theta0` does.
//! - Q-learning's fixed point does not depend on where theta starts, so the relaxed start
//!   changes how soon the +20 is found, not what is learnt. From a constant, the goal has to be
//!   found by a random walk first.
//! - What the relaxation leaves out is what the team must learn: who waits for whom in a shared
//!   corridor, beyond the one-step collision rule. At such a belief the orders start nearly
//!   tied, so `D_t` holds them all, and agreeing on one is ABAP's job.

use crate::config::{Init, LearnConfig};
use crate::model::team::{COLLISION_REWARD, GOAL_REWARD, TeamGame};

/// The theta a fresh run starts from (`None`: all zeros, which every backend starts with).
pub fn initial_theta(learn: &LearnConfig, game: &TeamGame) -> Option<Vec<f32>> {
    match learn.init {
        Init::Relaxed => Some(relaxed_theta(game)),
        Init::Solo => Some(solo_theta(game)),
        Init::Constant if learn.theta0 != 0.0 => Some(vec![
            learn.theta0 as f32;
            game.joint_states * game.joint_actions
        ]),
        Init::Constant => None,
    }
}

/// The relaxed table, theta-shaped (joint state major). Joint states with two robots in one
/// cell, which no belief ever weighs, get 0.
pub fn relaxed_theta(game: &TeamGame) -> Vec<f32> {
    let mut theta = crate::planning::value_iteration(game, false);
    let na = game.joint_actions;
    for (x, row) in theta.chunks_mut(na).enumerate() {
        let t = game.decode(x);
        if !game.valid(&t) {
            row.fill(0.0);
            continue;
        }
        let v = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        for (u, q) in row.iter_mut().enumerate() {
            if game.collides(&t, u) {
                *q = (COLLISION_REWARD + game.gamma * v) as f32;
            }
        }
    }
    theta
}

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

/// The per-robot table (`learn.init = "solo"`): a collision starts at
/// `R_collision + gamma R_goal min_i W_i(x_i)`, any other joint action at
/// `R_goal min_i Q_i(x_i, u_i)`. The team is paid only once every robot is home, so this too
/// bounds `Q*` from above, more loosely than `relaxed` (and ties every robot but the slowest).
pub fn solo_theta(game: &TeamGame) -> Vec<f32> {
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
