//! Learning runs, the paper's evaluation protocol, and the QMDP planning reference.

use super::run::Envs;
use crate::backend::Device;
use crate::belief::sparse::SparseBelief;
use crate::config::{Config, Method};
use crate::error::Result;
use crate::history::History;
use crate::model::team::{COLLISION_REWARD, GOAL_REWARD, TeamGame};
use crate::rng::{Stream, StreamState};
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
    /// Episodes ended since the start (at the goal, or at `learn.episode_limit`).
    #[serde(default)]
    pub episodes: u64,
}

pub struct Trained {
    pub theta: Vec<f32>,
    pub history: History,
    pub curve: Vec<CurveRow>,
    pub transitions: u64,
}

/// The running totals of a learning run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    pub t: u64,
    pub reward: f64,
    pub goals: u64,
    pub collisions: u64,
    pub window_steps: u64,
    pub window_coord: u64,
    pub next_log: u64,
    #[serde(default)]
    pub episodes: u64,
}

/// Everything besides theta and the history that a run needs to go on exactly where it
/// stopped: totals, the curve so far, the true states, every random stream, the beliefs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub totals: Totals,
    pub curve: Vec<CurveRow>,
    pub states: Vec<usize>,
    pub env_rng: Vec<StreamState>,
    pub agent_rng: Vec<Vec<StreamState>>,
    pub beliefs: Vec<SparseBelief>,
    #[serde(default)]
    pub episode_steps: Vec<u64>,
}

/// A learning run that can stop between steps, be saved, and go on.
pub struct Trainer<'a> {
    cfg: &'a Config,
    envs: Envs,
    pub history: History,
    totals: Totals,
    pub curve: Vec<CurveRow>,
    clock: std::time::Instant,
    clock_t: u64,
    done: Vec<bool>,
    rewards: Vec<f64>,
}

impl<'a> Trainer<'a> {
    pub fn new(cfg: &'a Config, game: &Arc<TeamGame>, device: &Device) -> Result<Trainer<'a>> {
        check_footprint(cfg, game, device)?;
        let theta = super::init::initial_theta(&cfg.learn, game);
        Trainer::start(cfg, game, device, theta.as_deref())
    }

    /// A fresh run whose theta is `theta` (`None`: all zeros).
    fn start(
        cfg: &'a Config,
        game: &Arc<TeamGame>,
        device: &Device,
        theta: Option<&[f32]>,
    ) -> Result<Trainer<'a>> {
        let e = cfg.learn.envs;
        let mut backend = device.backend(game, e)?;
        if let Some(theta) = theta {
            backend.set_theta(theta);
        }
        Ok(Trainer {
            envs: Envs::new(game.clone(), backend, cfg.learn.seed, 0),
            history: History::new(cfg.history_capacity(), cfg.abap.metric),
            totals: Totals {
                t: 0,
                reward: 0.0,
                goals: 0,
                collisions: 0,
                window_steps: 0,
                window_coord: 0,
                next_log: cfg.learn.log_every,
                episodes: 0,
            },
            curve: Vec::new(),
            clock: std::time::Instant::now(),
            clock_t: 0,
            done: vec![false; e],
            rewards: vec![0.0; e],
            cfg,
        })
    }

    /// Goes on from a checkpoint's theta, history and snapshot (checked against the memory
    /// limit by the caller's `check_footprint`).
    pub fn resume(
        cfg: &'a Config,
        game: &Arc<TeamGame>,
        device: &Device,
        theta: &[f32],
        visits: Option<&[f32]>,
        history: History,
        snap: Snapshot,
    ) -> Result<Trainer<'a>> {
        check_memory(cfg, game, device)?;
        let e = cfg.learn.envs;
        let counted = cfg.learn.alpha_by == crate::config::AlphaBy::Visits;
        if counted && visits.is_none() {
            return Err(crate::error::Error::invalid(
                "checkpoint",
                "holds no visit counts, which learn.alpha_by = \"visits\" needs (it was written \
                 by a run that counted transitions, or by an older caql); to go on as it ran, set \
                 learn.alpha_by = \"transitions\" in the run's config.toml",
            ));
        }
        let n = game.robots;
        let fits = snap.states.len() == e
            && snap.env_rng.len() == e
            && snap.beliefs.len() == e
            && snap.agent_rng.iter().all(|a| a.len() == n)
            && snap.agent_rng.len() == e
            && snap.states.iter().all(|&x| x < game.joint_states)
            && snap.beliefs.iter().all(|b| {
                b.idx.len() == b.p.len() && b.idx.iter().all(|&x| (x as usize) < game.joint_states)
            });
        if !fits {
            return Err(crate::error::Error::invalid(
                "checkpoint",
                format!("its saved state does not fit {e} environments of this game"),
            ));
        }
        let mut tr = Trainer::start(cfg, game, device, Some(theta))?;
        if let (true, Some(v)) = (counted, visits) {
            tr.envs.backend.set_visits(v);
        }
        tr.envs.backend.load_beliefs(&snap.beliefs);
        tr.envs.states = snap.states;
        if snap.episode_steps.len() == e {
            tr.envs.episode_steps = snap.episode_steps;
        }
        tr.envs.env_rng = snap.env_rng.iter().map(Stream::restore).collect();
        tr.envs.agent_rng = snap
            .agent_rng
            .iter()
            .map(|a| a.iter().map(Stream::restore).collect())
            .collect();
        tr.history = history;
        tr.totals = snap.totals;
        tr.curve = snap.curve;
        tr.clock_t = tr.totals.t;
        Ok(tr)
    }

    pub fn t(&self) -> u64 {
        self.totals.t
    }

    /// Steps until `until` transitions or until `stop()` says so (checked between steps).
    /// Fails, between steps, when learning diverges (`Error::Diverged`).
    pub fn run(
        &mut self,
        until: u64,
        progress: &mut dyn FnMut(u64, u64),
        stop: &dyn Fn() -> bool,
    ) -> Result<()> {
        let cfg = self.cfg;
        let e = cfg.learn.envs as u64;
        let total = cfg.learn.transitions;
        let until = until.min(total);
        let method = cfg.learn.method;
        while self.totals.t < until && !stop() {
            let tt = &mut self.totals;
            let delta = cfg.delta(tt.t);
            let s = self.envs.step(
                cfg,
                method,
                &mut self.history,
                tt.t,
                true,
                delta,
                &self.done,
                &mut self.rewards,
            )?;
            tt.t += e;
            tt.reward += s.reward;
            tt.goals += s.goals;
            tt.collisions += s.collisions;
            tt.window_steps += e;
            tt.window_coord += s.coordinated;
            tt.episodes += s.episodes;
            if tt.t >= tt.next_log || tt.t >= total {
                let secs = self.clock.elapsed().as_secs_f64().max(1e-9);
                self.curve.push(CurveRow {
                    transitions: tt.t,
                    total_reward: tt.reward,
                    successes: tt.goals,
                    collisions: tt.collisions,
                    env_steps_per_s: (tt.t - self.clock_t) as f64 / secs,
                    delta,
                    epsilon: cfg.epsilon(tt.t),
                    tau: cfg.tau(tt.t),
                    coordination: tt.window_coord as f64 / tt.window_steps.max(1) as f64,
                    episodes: tt.episodes,
                });
                (tt.window_steps, tt.window_coord) = (0, 0);
                self.clock = std::time::Instant::now();
                self.clock_t = tt.t;
                while tt.next_log <= tt.t {
                    tt.next_log += cfg.learn.log_every;
                }
            }
            progress(tt.t.min(total), total);
        }
        Ok(())
    }

    /// theta, the visit counts (when the step size counts visits) and the saved state, between
    /// steps.
    pub fn snapshot(&mut self) -> (Vec<f32>, Option<Vec<f32>>, Snapshot) {
        let seed = self.cfg.learn.seed;
        let snap = Snapshot {
            totals: self.totals,
            curve: self.curve.clone(),
            states: self.envs.states.clone(),
            env_rng: self.envs.env_rng.iter().map(|r| r.state(seed)).collect(),
            agent_rng: self
                .envs
                .agent_rng
                .iter()
                .map(|a| a.iter().map(|r| r.state(seed)).collect())
                .collect(),
            beliefs: self.envs.backend.save_beliefs(),
            episode_steps: self.envs.episode_steps.clone(),
        };
        let visits = (self.cfg.learn.alpha_by == crate::config::AlphaBy::Visits)
            .then(|| self.envs.backend.visits());
        (self.envs.backend.theta(), visits, snap)
    }

    pub fn finish(mut self) -> Trained {
        Trained {
            theta: self.envs.backend.theta(),
            history: self.history,
            curve: self.curve,
            transitions: self.totals.t,
        }
    }
}

/// Learns `cfg.learn.transitions` transitions with `cfg.learn.envs` environments.
/// `progress(done, total)` is called after every step.
/// Refuses, before allocating, a run that would pass `memory_limit_bytes` or whose relaxed
/// start would take far longer than learning.
pub fn check_footprint(cfg: &Config, game: &TeamGame, device: &Device) -> Result<()> {
    check_memory(cfg, game, device)?;
    let sizes = crate::footprint::Sizes::new(game.map.cells, game.robots);
    if cfg.learn.init == crate::config::Init::Relaxed || cfg.learn.method == Method::Qmdp {
        crate::footprint::check_relaxed_work(sizes)?;
    }
    Ok(())
}

/// The memory part of `check_footprint`.
fn check_memory(cfg: &Config, game: &TeamGame, device: &Device) -> Result<()> {
    let sizes = crate::footprint::Sizes::new(game.map.cells, game.robots);
    let gpu = matches!(device, Device::Gpu(_));
    crate::footprint::training(cfg, sizes, gpu).check(
        &format!("training {} environments", cfg.learn.envs),
        cfg.memory_limit_bytes as u128,
    )
}

pub fn train(
    cfg: &Config,
    game: &Arc<TeamGame>,
    device: &Device,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Trained> {
    if cfg.learn.method == Method::Qmdp {
        check_footprint(cfg, game, device)?;
        return Ok(Trained {
            theta: qmdp(game),
            history: History::new(cfg.history_capacity(), cfg.abap.metric),
            curve: Vec::new(),
            transitions: 0,
        });
    }
    let mut tr = Trainer::new(cfg, game, device)?;
    tr.run(cfg.learn.transitions, progress, &|| false)?;
    Ok(tr.finish())
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalStats {
    pub trials: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub success: f64,
    pub coordination: f64,
    pub collisions_per_trial: f64,
    /// Share of trials whose first joint action collides: the move made blind, at the initial
    /// belief, where the Q-values of every joint action lie close together.
    #[serde(default)]
    pub first_step_collisions: f64,
    /// Share of trials that failed with the team in one joint state for the last
    /// `STALL_STEPS` steps of the horizon: with theta frozen, a joint action that leaves the
    /// state as it is, or collides, at a belief that no longer changes.
    #[serde(default)]
    pub stalled_failures: f64,
}

/// How long a failed trial must sit in one joint state, at the end, to count as stalled.
pub const STALL_STEPS: usize = 30;

/// The paper's protocol: exploration off, `trials` independent trials of `horizon` steps from
/// the start configuration and the initial belief; a trial ends at the goal. With
/// `eval.history = "extend"` the trials' plays enter (a copy of) the history, stamped with one
/// clock that runs on across batches, so "most recent" stays well defined.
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
    let sizes = crate::footprint::Sizes::new(game.map.cells, game.robots);
    crate::footprint::evaluation(cfg, sizes, history.len(), matches!(device, Device::Gpu(_)))
        .check(
            &format!("evaluating {} trials", ev.trials),
            cfg.memory_limit_bytes as u128,
        )?;
    let delta = if method == Method::Qmdp {
        0.0
    } else {
        cfg.delta(learnt_t)
    };
    let mut hist = history.clone();
    let (mut returns, mut successes, mut coord, mut steps, mut collisions) =
        (Vec::with_capacity(ev.trials), 0usize, 0u64, 0u64, 0u64);
    let (mut first_collisions, mut stalled) = (0u64, 0u64);
    let mut first = 0;
    let mut clock = learnt_t;
    while first < ev.trials {
        let b = ev.batch.min(ev.trials - first);
        let mut backend = device.backend(game, b)?;
        backend.set_theta(theta);
        let mut envs = Envs::new(game.clone(), backend, ev.seed, first);
        let mut done = vec![false; b];
        let mut ret = vec![0.0f64; b];
        let mut rewards = vec![0.0; b];
        let mut disc = 1.0;
        // Steps since each trial's true joint state last changed, and that state.
        let mut still = vec![0usize; b];
        let mut last = envs.states.clone();
        for k in 0..ev.horizon {
            let s = envs.step(
                cfg,
                method,
                &mut hist,
                clock,
                false,
                delta,
                &done,
                &mut rewards,
            )?;
            clock += 1;
            coord += s.coordinated;
            collisions += s.collisions;
            if k == 0 {
                first_collisions += s.collisions;
            }
            steps += done.iter().filter(|d| !**d).count() as u64;
            for i in 0..b {
                if !done[i] {
                    ret[i] += disc * rewards[i];
                    if envs.states[i] == last[i] {
                        still[i] += 1;
                    } else {
                        (still[i], last[i]) = (0, envs.states[i]);
                    }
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
        let stall = STALL_STEPS.min(ev.horizon);
        stalled += (0..b).filter(|&i| !done[i] && still[i] >= stall).count() as u64;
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
        first_step_collisions: first_collisions as f64 / n,
        stalled_failures: stalled as f64 / n,
    })
}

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
    for _ in 0..2000 {
        q.par_chunks_mut(na).enumerate().for_each(|(x, row)| {
            if !valid[x] {
                return;
            }
            let t = game.decode(x);
            for (u, qu) in row.iter_mut().enumerate() {
                let mut s = 0.0;
                let mut add =
                    |y: usize, p: f64| s += p * if goal[y] { GOAL_REWARD } else { gamma * v[y] };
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
