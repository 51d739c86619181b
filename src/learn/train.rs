//! Learning runs, the paper's evaluation protocol, and the QMDP planning reference.

use super::run::Envs;
use crate::backend::Device;
use crate::config::{Config, Method};
use crate::error::Result;
use crate::history::History;
use crate::model::team::{COLLISION_REWARD, GOAL_REWARD, TeamGame};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// One learning-curve row (cumulative counts since the start of learning).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    pub transitions: u64,
    pub total_reward: f64,
    pub successes: u64,
    pub collisions: u64,
    pub env_steps_per_s: f64,
    pub delta: f64,
    pub epsilon: f64,
    pub tau: f64,
    /// Share of this row's steps whose joint action was in D_t.
    pub coordination: f64,
}

pub struct Trained {
    pub theta: Vec<f32>,
    pub history: History,
    pub curve: Vec<CurveRow>,
    pub transitions: u64,
}

/// Learns `cfg.learn.transitions` transitions with `cfg.learn.envs` environments.
/// `progress(done, total)` is called after every step.
pub fn train(
    cfg: &Config,
    game: &Arc<TeamGame>,
    device: &Device,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Trained> {
    let method = cfg.learn.method;
    let mut history = History::new(cfg.abap.history, cfg.abap.metric);
    let mut curve = Vec::new();
    if method == Method::Qmdp {
        return Ok(Trained {
            theta: qmdp(game),
            history,
            curve,
            transitions: 0,
        });
    }
    let e = cfg.learn.envs;
    let mut backend = device.backend(game, e)?;
    if cfg.learn.theta0 != 0.0 {
        backend.set_theta(&vec![
            cfg.learn.theta0 as f32;
            game.joint_states * game.joint_actions
        ]);
    }
    let mut envs = Envs::new(game.clone(), backend, cfg.learn.seed, 0);
    let done = vec![false; e];
    let mut rewards = vec![0.0; e];
    let total = cfg.learn.transitions;
    let (mut t, mut reward, mut goals, mut collisions) = (0u64, 0.0, 0u64, 0u64);
    let (mut window_steps, mut window_coord) = (0u64, 0u64);
    let mut next_log = cfg.learn.log_every;
    let mut clock = std::time::Instant::now();
    let mut clock_t = 0u64;
    while t < total {
        let delta = cfg.delta(t);
        let s = envs.step(
            cfg,
            method,
            &mut history,
            t,
            true,
            delta,
            &done,
            &mut rewards,
        );
        t += e as u64;
        reward += s.reward;
        goals += s.goals;
        collisions += s.collisions;
        window_steps += e as u64;
        window_coord += s.coordinated;
        if t >= next_log || t >= total {
            let secs = clock.elapsed().as_secs_f64().max(1e-9);
            curve.push(CurveRow {
                transitions: t,
                total_reward: reward,
                successes: goals,
                collisions,
                env_steps_per_s: (t - clock_t) as f64 / secs,
                delta,
                epsilon: cfg.epsilon(t),
                tau: cfg.tau(t),
                coordination: window_coord as f64 / window_steps.max(1) as f64,
            });
            (window_steps, window_coord) = (0, 0);
            clock = std::time::Instant::now();
            clock_t = t;
            while next_log <= t {
                next_log += cfg.learn.log_every;
            }
        }
        progress(t.min(total), total);
    }
    Ok(Trained {
        theta: envs.backend.theta(),
        history,
        curve,
        transitions: t,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalStats {
    pub trials: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub success: f64,
    pub coordination: f64,
    pub collisions_per_trial: f64,
}

/// The paper's protocol: exploration off, `trials` independent trials of `horizon` steps from
/// the start configuration and the initial belief; a trial ends at the goal. The history is
/// read, not extended, so trials are independent.
pub fn evaluate(
    cfg: &Config,
    game: &Arc<TeamGame>,
    method: Method,
    theta: &[f32],
    history: &History,
    learnt_t: u64,
    device: &Device,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<EvalStats> {
    let ev = &cfg.eval;
    let delta = if method == Method::Qmdp {
        0.0
    } else {
        cfg.delta(learnt_t)
    };
    let mut hist = history.clone();
    let (mut returns, mut successes, mut coord, mut steps, mut collisions) =
        (Vec::with_capacity(ev.trials), 0usize, 0u64, 0u64, 0u64);
    let mut first = 0;
    while first < ev.trials {
        let b = ev.batch.min(ev.trials - first);
        let mut backend = device.backend(game, b)?;
        backend.set_theta(theta);
        let mut envs = Envs::new(game.clone(), backend, ev.seed, first);
        let mut done = vec![false; b];
        let mut ret = vec![0.0f64; b];
        let mut rewards = vec![0.0; b];
        let mut disc = 1.0;
        for _ in 0..ev.horizon {
            let s = envs.step(
                cfg,
                method,
                &mut hist,
                learnt_t,
                false,
                delta,
                &done,
                &mut rewards,
            );
            coord += s.coordinated;
            collisions += s.collisions;
            steps += done.iter().filter(|d| !**d).count() as u64;
            for i in 0..b {
                if !done[i] {
                    ret[i] += disc * rewards[i];
                    if envs.last_goal[i] {
                        done[i] = true;
                        successes += 1;
                    }
                }
            }
            disc *= game.gamma;
            if done.iter().all(|&d| d) {
                break;
            }
        }
        returns.extend(ret);
        first += b;
        progress(first as u64, ev.trials as u64);
    }
    let n = returns.len() as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / (n - 1.0).max(1.0);
    Ok(EvalStats {
        trials: returns.len(),
        mean_return: mean,
        std_return: var.sqrt(),
        success: successes as f64 / n,
        coordination: coord as f64 / steps.max(1) as f64,
        collisions_per_trial: collisions as f64 / n,
    })
}

/// QMDP's table: value iteration on the fully observable team game, as a theta-shaped
/// `Q*(x, u)` (so `sum_x b(x) Q*(x, u)` is the same product as CAQL's Q-values). A goal step
/// is terminal; invalid joint states keep 0.
pub fn qmdp(game: &TeamGame) -> Vec<f32> {
    let (nx, na, gamma) = (game.joint_states, game.joint_actions, game.gamma);
    let valid: Vec<bool> = (0..nx).map(|x| game.valid(&game.decode(x))).collect();
    let goal: Vec<bool> = (0..nx).map(|x| game.is_goal(&game.decode(x))).collect();
    let mut v = vec![0.0f64; nx];
    let mut q = vec![0.0f64; nx * na];
    for _ in 0..2000 {
        q.par_chunks_mut(na).enumerate().for_each(|(x, row)| {
            if !valid[x] {
                return;
            }
            let t = game.decode(x);
            for (u, qu) in row.iter_mut().enumerate() {
                *qu = if game.collides(&t, u) {
                    COLLISION_REWARD + gamma * v[x]
                } else {
                    let mut s = 0.0;
                    game.for_each_successor(x, u, |y, p| {
                        s += p * if goal[y] { GOAL_REWARD } else { gamma * v[y] }
                    });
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
