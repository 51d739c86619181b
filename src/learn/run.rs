//! E team environments stepped together: action selection, the true dynamics, the belief
//! backend and (when learning) the summed approximate Q-learning update of SPEC section 4.

use super::bap::JointSpace;
use super::policy::{self, Shared};
use crate::backend::{Backend, UpdateForm};
use crate::config::{Config, EvalHistory, Form, Method};
use crate::history::{BeliefKey, History, Play, Scratch};
use crate::model::team::TeamGame;
use crate::rng::Stream;
use rayon::prelude::*;
use std::sync::Arc;

/// One step's totals over the environments.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTotals {
    pub reward: f64,
    pub goals: u64,
    pub collisions: u64,
    pub coordinated: u64,
    pub fallbacks: u64,
    /// Episodes that ended this step (at the goal, or at `learn.episode_limit`).
    pub episodes: u64,
}

pub struct Envs {
    pub game: Arc<TeamGame>,
    pub backend: Box<dyn Backend>,
    pub states: Vec<usize>,
    pub env_rng: Vec<Stream>,
    pub agent_rng: Vec<Vec<Stream>>,
    pub space: JointSpace,
    q: Vec<f32>,
    q_next: Vec<f32>,
    mask: Vec<u32>,
    /// Per-step work space, kept so that a step allocates little.
    near: Vec<Vec<(u32, u64)>>,
    in_d: Vec<bool>,
    skip: Vec<bool>,
    coeff: Vec<f32>,
    target: Vec<f32>,
    keys: Vec<BeliefKey>,
    /// Each environment's last joint action.
    pub actions: Vec<u32>,
    obs: Vec<u32>,
    pub last_goal: Vec<bool>,
    /// Steps since each environment's last reset (for `learn.episode_limit`).
    pub episode_steps: Vec<u64>,
}

impl Envs {
    /// Environment `e` draws from streams numbered `first + e`.
    pub fn new(game: Arc<TeamGame>, backend: Box<dyn Backend>, seed: u64, first: usize) -> Envs {
        let e = backend.envs();
        let n = game.robots;
        let space = JointSpace { agents: n, own: 4 };
        Envs {
            states: vec![game.start_state(); e],
            env_rng: (0..e).map(|i| Stream::for_env(seed, first + i)).collect(),
            agent_rng: (0..e)
                .map(|i| {
                    (0..n)
                        .map(|a| Stream::for_agent(seed, first + i, a))
                        .collect()
                })
                .collect(),
            space,
            q: vec![0.0; e * game.joint_actions],
            q_next: vec![0.0; e * game.joint_actions],
            mask: vec![0; e * crate::backend::mask_words(game.joint_actions)],
            near: vec![Vec::new(); e],
            in_d: vec![false; game.joint_actions],
            skip: vec![false; e],
            coeff: vec![0.0; e],
            target: vec![0.0; e],
            keys: vec![BeliefKey::default(); e],
            actions: vec![0; e],
            obs: vec![0; e * n],
            last_goal: vec![false; e],
            episode_steps: vec![0; e],
            game,
            backend,
        }
    }

    pub fn len(&self) -> usize {
        self.states.len()
    }
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// Puts environments back at the start configuration and the initial belief.
    pub fn reset(&mut self, envs: &[usize]) {
        for &e in envs {
            self.states[e] = self.game.start_state();
            self.episode_steps[e] = 0;
        }
        self.backend.reset(envs);
    }

    /// One step of every environment not in `done`. With `learn`, theta is updated and the
    /// plays enter the history. Returns the totals and each environment's reward.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        cfg: &Config,
        method: Method,
        history: &mut History,
        t: u64,
        learn: bool,
        delta: f64,
        done: &[bool],
        rewards: &mut [f64],
    ) -> StepTotals {
        let na = self.game.joint_actions;
        let e_count = self.len();
        let use_history = method == Method::Caql;
        self.backend.observe(
            delta,
            &mut self.q,
            &mut self.mask,
            use_history.then_some(&mut self.keys[..]),
        );
        let words = crate::backend::mask_words(na);
        if use_history {
            let m = cfg.abap.m;
            let h = &*history;
            self.near
                .par_iter_mut()
                .zip(self.keys.par_iter())
                .zip(done.par_iter())
                .for_each_init(Scratch::default, |w, ((out, k), &finished)| {
                    out.clear();
                    if finished {
                        return;
                    }
                    out.extend(h.nearest_in(k, m, w).into_iter().map(|n| {
                        let p = h.play(n.slot);
                        (p.action, p.time)
                    }));
                });
        }
        let explore = learn.then(|| (cfg.epsilon(t), cfg.tau(t)));
        let mut totals = StepTotals::default();
        let in_d = &mut self.in_d;
        for e in 0..e_count {
            if done[e] {
                continue;
            }
            let q = &self.q[e * na..(e + 1) * na];
            let m = &self.mask[e * words..(e + 1) * words];
            for (u, d) in in_d.iter_mut().enumerate() {
                *d = crate::backend::in_mask(m, u);
            }
            let shared = Shared {
                space: self.space,
                q,
                delta,
                plays: &self.near[e],
                m: cfg.abap.m,
                k: cfg.abap.k,
                uninformed: cfg.abap.uninformed,
            };
            let u = policy::joint_action(method, &shared, in_d, explore, &mut self.agent_rng[e]);
            self.actions[e] = u;
            totals.coordinated += in_d[u as usize] as u64;
        }
        // The true dynamics and the observations.
        let n = self.game.robots;
        let skip = &mut self.skip;
        for e in 0..e_count {
            rewards[e] = 0.0;
            self.last_goal[e] = false;
            if done[e] {
                skip[e] = true;
                continue;
            }
            let (x, r, collided, goal) = self.game.step(
                self.states[e],
                self.actions[e] as usize,
                &mut self.env_rng[e],
            );
            self.states[e] = x;
            rewards[e] = r;
            totals.reward += r;
            totals.collisions += collided as u64;
            totals.goals += goal as u64;
            self.last_goal[e] = goal;
            skip[e] = goal;
            if !goal {
                let t = self.game.decode(x);
                for i in 0..n {
                    self.obs[e * n + i] =
                        self.game.observe_robot(t[i], &mut self.env_rng[e]) as u32;
                }
            }
        }
        totals.fallbacks = self
            .backend
            .filter(
                &self.actions,
                &self.obs,
                skip,
                learn.then_some(&mut self.q_next[..]),
            )
            .fallbacks as u64;
        if learn {
            let (step, alpha) = cfg.step_size(t);
            let alpha = alpha as f32;
            let gamma = self.game.gamma as f32;
            let (coeff, target) = (&mut self.coeff, &mut self.target);
            coeff.fill(0.0);
            target.fill(0.0);
            for e in 0..e_count {
                if done[e] {
                    continue;
                }
                let boot = if self.last_goal[e] {
                    0.0
                } else {
                    self.q_next[e * na..(e + 1) * na]
                        .iter()
                        .copied()
                        .fold(f32::NEG_INFINITY, f32::max)
                };
                target[e] = rewards[e] as f32 + gamma * boot;
                coeff[e] = match cfg.learn.form {
                    Form::SemiGradient => {
                        alpha * (target[e] - self.q[e * na + self.actions[e] as usize])
                    }
                    Form::SoftAggregation => alpha,
                };
            }
            let form = match cfg.learn.form {
                Form::SemiGradient => UpdateForm::SemiGradient,
                Form::SoftAggregation => UpdateForm::SoftAggregation,
            };
            self.backend.learn(form, step, &self.actions, coeff, target);
        }
        if use_history && (learn || cfg.eval.history == EvalHistory::Extend) {
            for e in (0..e_count).filter(|&e| !done[e]) {
                history.push(Play {
                    key: self.keys[e],
                    action: self.actions[e],
                    time: t,
                });
            }
        }
        // A goal ends the episode; in learning, so does `learn.episode_limit` steps without one
        // (a time limit, not a terminal state: that step's target bootstrapped as usual).
        let limit = if learn { cfg.learn.episode_limit } else { 0 };
        let mut ends: Vec<usize> = Vec::new();
        for e in 0..e_count {
            if done[e] {
                continue;
            }
            self.episode_steps[e] += 1;
            if self.last_goal[e] || (limit > 0 && self.episode_steps[e] >= limit) {
                ends.push(e);
            }
        }
        totals.episodes = ends.len() as u64;
        if !ends.is_empty() {
            self.reset(&ends);
        }
        totals
    }
}
