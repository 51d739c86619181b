//! E team environments stepped together: action selection, the true dynamics, the belief
//! backend and (when learning) the summed approximate Q-learning update of docs/model.md, "Learning".

use super::decide::{Decider, choose_in_turn};
use super::initial_row::InitialRow;
use super::nearest::{Asking, Searches};
use super::phases::{Clock, Phases};
use super::policy::Why;
use crate::abap::bap::JointSpace;
use crate::abap::history::{History, Play};
use crate::abap::key::BeliefKey;
use crate::backend::{Backend, UpdateForm};
use crate::config::{Config, EvalHistory, Form, SameKey, Team};
use crate::model::team::MAX_ROBOTS;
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
    /// ABAP's searches and their answers.
    searches: Searches,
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
    /// Seconds spent in each phase of `step` so far (for `caql bench`).
    pub phases: Phases,
    /// Whether each environment's last step collided.
    pub collided: Vec<bool>,
    /// Why each robot of each environment took its last action (filled while `record`).
    pub why: Vec<[Why; MAX_ROBOTS]>,
    pub record: bool,
    /// The initial belief's own Q-row, where `learn.initial_row` asks for it.
    pub initial_row: Option<InitialRow>,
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
            searches: Searches::default(),
            skip: vec![false; e],
            coeff: vec![0.0; e],
            target: vec![0.0; e],
            keys: vec![BeliefKey::default(); e],
            actions: vec![0; e],
            obs: vec![0; e * n],
            last_goal: vec![false; e],
            episode_steps: vec![0; e],
            phases: Phases::default(),
            collided: vec![false; e],
            why: Vec::new(),
            record: false,
            initial_row: None,
            game,
            backend,
        }
    }

    /// Environment `e`'s Q-values at its last decision.
    pub fn q_row(&self, e: usize) -> &[f32] {
        let na = self.game.joint_actions;
        &self.q[e * na..(e + 1) * na]
    }
    /// Environment `e`'s D_t at its last decision, as joint actions.
    pub fn d_members(&self, e: usize) -> Vec<u32> {
        let mut out = Vec::new();
        self.d_members_into(e, &mut out);
        out
    }
    /// `d_members` into a buffer the caller keeps.
    pub fn d_members_into(&self, e: usize, out: &mut Vec<u32>) {
        let w = crate::backend::mask_words(self.game.joint_actions);
        let m = &self.mask[e * w..(e + 1) * w];
        out.clear();
        out.extend(
            (0..self.game.joint_actions as u32).filter(|&u| crate::backend::in_mask(m, u as usize)),
        );
    }
    /// The nearest plays (joint action, time) ABAP sampled from at `e`'s last decision.
    pub fn plays(&self, e: usize) -> &[(u32, u64)] {
        &self.near[e]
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
        team: &Team,
        history: &mut History,
        t: u64,
        learn: bool,
        delta: f64,
        done: &[bool],
        rewards: &mut [f64],
    ) -> crate::error::Result<StepTotals> {
        let na = self.game.joint_actions;
        let e_count = self.len();
        let use_history = team.uses_history();
        let steps = &self.episode_steps;
        self.phases.initial += (0..e_count).filter(|&e| !done[e] && steps[e] == 0).count() as f64;
        let mut clock = Clock::start();
        self.backend.observe(
            delta,
            &mut self.q,
            &mut self.mask,
            use_history.then_some(&mut self.keys[..]),
        );
        if let Some(msg) = self.backend.fault() {
            return Err(crate::error::Error::Device(msg));
        }
        if let Some(row) = &self.initial_row {
            row.add_to(&mut self.q, &mut self.mask, delta, |e| {
                at_start(done, steps, e)
            });
        }
        // A non-finite Q-value would leave D_t empty or full of garbage: stop here, before the
        // rules draw from it or the update spreads it.
        finite(&self.q, na, done, t, "Q-value")?;
        clock.lap(&mut self.phases.wall.observe, &mut self.phases.cpu.observe);
        // Plays enter the history while learning and in an extending evaluation. In turn
        // stands for that entry, so a frozen evaluation decides at once: its trials stay
        // independent.
        let record_plays = use_history && (learn || cfg.eval.history == EvalHistory::Extend);
        let in_turn = record_plays && cfg.abap.same_key == SameKey::InTurn;
        if use_history {
            // In turn, the choice writes each running environment's plays itself.
            let ask = Asking {
                keys: &self.keys,
                mask: &self.mask,
                space: &self.space,
                record: self.record,
                done,
            };
            self.phases.searches += self.searches.search(history, cfg, &ask) as f64;
            if self.record || !in_turn {
                self.searches.fill(&mut self.near);
            }
        }
        clock.lap(&mut self.phases.wall.search, &mut self.phases.cpu.search);
        let explore = learn.then(|| (cfg.epsilon(t), cfg.tau(t)));
        let mut totals = StepTotals::default();
        if self.record {
            self.why.resize(e_count, [Why::default(); MAX_ROBOTS]);
        }
        let decider = Decider {
            cfg,
            team,
            space: self.space,
            q: &self.q,
            mask: &self.mask,
            delta,
            explore,
        };
        if in_turn {
            let turns = choose_in_turn(
                &decider,
                &mut self.agent_rng,
                &mut self.near,
                &self.searches.query_of,
                &self.searches.answers,
                t,
                done,
            );
            for (e, u, inside, why) in turns {
                let e = e as usize;
                self.actions[e] = u;
                totals.coordinated += inside as u64;
                if self.record {
                    self.why[e] = why;
                }
            }
        } else {
            // Every environment draws from its own streams, so the environments run in parallel
            // with the same result on any number of threads.
            let near = &self.near;
            let record = self.record;
            totals.coordinated = self
                .actions
                .par_iter_mut()
                .zip(self.agent_rng.par_iter_mut())
                .enumerate()
                .with_min_len(64)
                .map_init(
                    || vec![false; na],
                    |in_d, (e, (action, rng))| {
                        if done[e] {
                            return (e, None);
                        }
                        let (u, inside, why) = decider.decide(e, &near[e], in_d, rng);
                        *action = u;
                        (e, Some((inside, why)))
                    },
                )
                .collect::<Vec<_>>()
                .into_iter()
                .filter_map(|(e, c)| {
                    let (coordinated, why) = c?;
                    if record {
                        self.why[e] = why;
                    }
                    Some(coordinated as u64)
                })
                .sum();
        }
        clock.lap(&mut self.phases.wall.choose, &mut self.phases.cpu.choose);
        // The true dynamics and the observations.
        let n = self.game.robots;
        let game = &self.game;
        self.states
            .par_iter_mut()
            .zip(self.env_rng.par_iter_mut())
            .zip(self.obs.par_chunks_mut(n))
            .zip(rewards.par_iter_mut())
            .zip(self.last_goal.par_iter_mut())
            .zip(self.collided.par_iter_mut())
            .zip(self.skip.par_iter_mut())
            .zip(self.actions.par_iter())
            .zip(done.par_iter())
            .with_min_len(64)
            .for_each(
                |((((((((x, rng), obs), r), goal), collided), skip), &u), &done)| {
                    (*r, *goal, *collided) = (0.0, false, false);
                    if done {
                        *skip = true;
                        return;
                    }
                    let (next, reward, hit, reached) = game.step(*x, u as usize, rng);
                    (*x, *r, *collided, *goal, *skip) = (next, reward, hit, reached, reached);
                    if !reached {
                        let t = game.decode(next);
                        for (i, o) in obs.iter_mut().enumerate() {
                            *o = game.observe_robot(t[i], rng) as u32;
                        }
                    }
                },
            );
        // Summed in environment order, so the totals do not depend on the threads either.
        for e in (0..e_count).filter(|&e| !done[e]) {
            totals.reward += rewards[e];
            totals.collisions += self.collided[e] as u64;
            totals.goals += self.last_goal[e] as u64;
        }
        clock.lap(
            &mut self.phases.wall.dynamics,
            &mut self.phases.cpu.dynamics,
        );
        // The plays enter the history beside the filter: the insertions are serial, and the
        // two share nothing, so neither result depends on the other.
        let (keys, actions) = (&self.keys, &self.actions);
        let (report, inserting) = rayon::join(
            || {
                self.backend.filter(
                    actions,
                    &self.obs,
                    &self.skip,
                    learn.then_some(&mut self.q_next[..]),
                )
            },
            || {
                let clock = std::time::Instant::now();
                if record_plays {
                    let admit = Admit::new(e_count, history.capacity(), t);
                    for e in (0..e_count).filter(|&e| !done[e] && admit.admits(e)) {
                        history.push(Play {
                            key: keys[e],
                            action: actions[e],
                            time: t,
                        });
                    }
                    history.settle();
                }
                clock.elapsed().as_secs_f64()
            },
        );
        self.phases.insert += inserting;
        totals.fallbacks = report.fallbacks as u64;
        if let Some(msg) = self.backend.fault() {
            return Err(crate::error::Error::Device(msg));
        }
        clock.lap(&mut self.phases.wall.filter, &mut self.phases.cpu.filter);
        if learn {
            finite(&self.q_next, na, done, t, "Q-value of the next belief")?;
            let step = cfg.step_size(t);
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
                    Form::SemiGradient => target[e] - self.q[e * na + self.actions[e] as usize],
                    Form::SoftAggregation => 1.0,
                };
            }
            let form = match cfg.learn.form {
                Form::SemiGradient => UpdateForm::SemiGradient,
                Form::SoftAggregation => UpdateForm::SoftAggregation,
            };
            if let Some(row) = &mut self.initial_row {
                let steps = &self.episode_steps;
                row.learn(step, &self.actions, coeff, |e| at_start(done, steps, e));
            }
            self.backend.learn(form, step, &self.actions, coeff, target);
        }
        clock.lap(&mut self.phases.wall.learn, &mut self.phases.cpu.learn);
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
        clock.lap(&mut self.phases.wall.resets, &mut self.phases.cpu.resets);
        Ok(totals)
    }
}

/// Whether environment `e` is running and its episode has made no step: it is at the
/// initial belief.
fn at_start(done: &[bool], steps: &[u64], e: usize) -> bool {
    !done[e] && steps[e] == 0
}

/// Fails on the first non-finite value among the running environments' rows of `q`.
fn finite(q: &[f32], na: usize, done: &[bool], t: u64, what: &str) -> crate::error::Result<()> {
    let bad = q
        .chunks_exact(na)
        .zip(done)
        .enumerate()
        .filter(|(_, (_, d))| !**d)
        .find_map(|(e, (row, _))| {
            row.iter()
                .position(|v| !v.is_finite())
                .map(|u| (e, u, row[u]))
        });
    match bad {
        None => Ok(()),
        Some((e, u, v)) => Err(crate::error::Error::Diverged {
            transitions: t,
            what: format!("{what} of joint action {u} in environment {e} is {v}"),
        }),
    }
}

/// Which environments' plays enter the history in one step: all of them while a step's plays
/// fill at most half the history, else an even spread of half the capacity, turned by the
/// step's time so that over a few steps every environment's plays enter (docs/model.md,
/// "ABAP history").
pub struct Admit {
    envs: usize,
    keep: usize,
    turn: usize,
}

impl Admit {
    pub fn new(envs: usize, capacity: usize, t: u64) -> Admit {
        let keep = envs.min((capacity / 2).max(1));
        // The time hashed (Fibonacci hashing), not taken as is: training's t moves by E a
        // step, which would leave the offset where it was.
        let turn = if keep == envs {
            0
        } else {
            ((t.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) % envs as u64) as usize
        };
        Admit { envs, keep, turn }
    }

    /// Whether environment `e`'s play enters: of the environments in turned order, those at
    /// which the count `floor(i * keep / envs)` steps up.
    #[inline]
    pub fn admits(&self, e: usize) -> bool {
        if self.keep == self.envs {
            return true;
        }
        let i = ((e + self.turn) % self.envs) as u128;
        let (keep, envs) = (self.keep as u128, self.envs as u128);
        (i + 1) * keep / envs > i * keep / envs
    }
}
