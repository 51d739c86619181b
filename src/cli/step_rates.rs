//! The step measurements `caql bench` compares: the belief + Q step alone and the full
//! training step of a method. Each keeps its state between calls to `run`, so a bench can
//! take them in turns: this machine's speed drifts between minutes, and a ratio of two
//! figures measured minutes apart carries that drift, one of figures measured in alternating
//! rounds much less.

use caql::abap::history::History;
use caql::abap::key::BeliefKey;
use caql::backend::device::Device;
use caql::backend::{Backend, StepSize, UpdateForm, mask_words};
use caql::config::{Config, Method, Team};
use caql::learn::phases::Phases;
use caql::learn::run::Envs;
use caql::model::team::TeamGame;
use caql::rng::Stream;
use serde_json::{Value, json};
use std::sync::Arc;
use std::time::Instant;

/// Random play of E environments, which gives the belief + Q step beliefs to filter.
struct Sim {
    game: Arc<TeamGame>,
    xs: Vec<usize>,
    rng: Stream,
    actions: Vec<u32>,
    obs: Vec<u32>,
    skip: Vec<bool>,
}

impl Sim {
    fn new(game: Arc<TeamGame>, e: usize) -> Sim {
        Sim {
            xs: vec![game.start_state(); e],
            rng: Stream::new(7, 0),
            actions: vec![0; e],
            obs: vec![0; e * game.robots],
            skip: vec![false; e],
            game,
        }
    }

    /// One step of every environment; the ones that reached the goal.
    fn step(&mut self) -> Vec<usize> {
        let g = &*self.game;
        let mut goals = Vec::new();
        for e in 0..self.xs.len() {
            let u = self.rng.below(g.joint_actions);
            let (y, _, _, goal) = g.step(self.xs[e], u, &mut self.rng);
            self.actions[e] = u as u32;
            self.skip[e] = goal;
            self.xs[e] = if goal { g.start_state() } else { y };
            if goal {
                goals.push(e);
            } else {
                let t = g.decode(y);
                for i in 0..g.robots {
                    self.obs[e * g.robots + i] = g.observe_robot(t[i], &mut self.rng) as u32;
                }
            }
        }
        goals
    }
}

/// The belief + Q step of a backend, with the key and update phases timed beside it.
pub struct BeliefQ {
    backend: Box<dyn Backend>,
    sim: Sim,
    q: Vec<f32>,
    q_next: Vec<f32>,
    mask: Vec<u32>,
    keys: Vec<BeliefKey>,
    coeff: Vec<f32>,
    target: Vec<f32>,
    /// The config's step size at the start (by default one that counts each entry's visits).
    step: StepSize,
    /// Seconds in: filter, Q and virtual game, keys, update; and the steps measured.
    filter: f64,
    observe: f64,
    key: f64,
    learn: f64,
    steps: u64,
}

/// Steps of one call to `BeliefQ::run` at most: at small E a step takes microseconds, and
/// beyond this the figure no longer moves.
const MAX_BELIEF_STEPS: u64 = 2000;

impl BeliefQ {
    /// Warms up for at most a tenth of `seconds`: beliefs leave the initial one, which is
    /// diffuse.
    pub fn new(
        mut backend: Box<dyn Backend>,
        game: &Arc<TeamGame>,
        cfg: &Config,
        seconds: f64,
    ) -> BeliefQ {
        let e = backend.envs();
        let na = game.joint_actions;
        let mut sim = Sim::new(game.clone(), e);
        let clock = Instant::now();
        for _ in 0..3 {
            sim.step();
            backend.filter(&sim.actions, &sim.obs, &sim.skip, None);
            if clock.elapsed().as_secs_f64() > seconds / 10.0 {
                break;
            }
        }
        BeliefQ {
            backend,
            sim,
            q: vec![0.0; e * na],
            q_next: vec![0.0; e * na],
            mask: vec![0; e * mask_words(na)],
            keys: vec![BeliefKey::default(); e],
            coeff: vec![1e-3; e],
            step: cfg.step_size(0),
            target: vec![0.0; e],
            filter: 0.0,
            observe: 0.0,
            key: 0.0,
            learn: 0.0,
            steps: 0,
        }
    }

    /// Measures until the belief + Q step has taken `seconds` more (at least one step).
    pub fn run(&mut self, seconds: f64) {
        let step = self.step;
        let until = self.filter + self.observe + seconds;
        let first = self.steps;
        while (self.filter + self.observe < until || self.steps == first)
            && self.steps < first + MAX_BELIEF_STEPS
        {
            let goals = self.sim.step();
            let b = &mut self.backend;
            let t = Instant::now();
            b.filter(
                &self.sim.actions,
                &self.sim.obs,
                &self.sim.skip,
                Some(&mut self.q_next),
            );
            let t1 = Instant::now();
            b.observe(0.5, &mut self.q, &mut self.mask, None);
            let t2 = Instant::now();
            b.observe(0.5, &mut self.q, &mut self.mask, Some(&mut self.keys));
            let t3 = Instant::now();
            b.learn(
                UpdateForm::SemiGradient,
                step,
                &self.sim.actions,
                &self.coeff,
                &self.target,
            );
            b.reset(&goals);
            let _ = b.theta().len();
            let t4 = Instant::now();
            self.filter += (t1 - t).as_secs_f64();
            self.observe += (t2 - t1).as_secs_f64();
            self.key += ((t3 - t2).as_secs_f64() - (t2 - t1).as_secs_f64()).max(1e-9);
            self.learn += (t4 - t3).as_secs_f64();
            self.steps += 1;
        }
    }

    /// Env-steps per second of each phase, of the belief + Q step, and the belief's mean
    /// number of non-zeros.
    pub fn report(&mut self) -> (Value, f64, f64) {
        let e = self.backend.envs();
        let nnz: f64 = (0..e.min(64))
            .map(|i| self.backend.belief(i).len() as f64)
            .sum::<f64>()
            / e.min(64) as f64;
        let s = self.steps as f64;
        let rate = |secs: f64| e as f64 * s / secs.max(1e-12);
        (
            json!({
                "filter_and_q_next": rate(self.filter),
                "q_and_virtual_game": rate(self.observe),
                "keys": rate(self.key),
                "learn_with_theta_readback": rate(self.learn),
            }),
            rate(self.filter + self.observe),
            nnz,
        )
    }
}

/// The steps that learn `at` transitions at E environments (at least one).
pub fn warm_steps(at: u64, e: usize) -> u64 {
    at.div_ceil(e as u64).max(1)
}

/// What `TrainStep` measured.
pub struct TrainReport {
    /// Env-steps per second of the whole step.
    pub rate: f64,
    pub env_steps: f64,
    /// Seconds spent in each phase.
    pub phases: Phases,
    /// Transitions learnt before the measured steps, and the config's delta_t there.
    pub at: u64,
    pub delta: f64,
}

/// The full training step of a method, as `caql train` runs it at a point of the run.
pub struct TrainStep {
    cfg: Config,
    team: Team,
    envs: Envs,
    history: History,
    done: Vec<bool>,
    rewards: Vec<f64>,
    t: u64,
    /// Transitions and phases before the first measured step; steps and seconds measured since.
    before_t: u64,
    before: Phases,
    steps: u64,
    seconds: f64,
}

impl TrainStep {
    /// Learns for `at` transitions first (at least one step), so that theta, D_t and the
    /// history are those of a run at that point: at theta = 0 every D_t
    /// holds every joint action and every environment searches, while later in a run many
    /// D_t hold one member and need no search. The point is a number of transitions, never
    /// a time, so that the figures do not depend on `--seconds` or the machine's speed.
    pub fn new(
        device: &Device,
        game: &Arc<TeamGame>,
        base: &Config,
        e: usize,
        at: u64,
        method: Method,
        progress: &indicatif::ProgressBar,
    ) -> caql::error::Result<TrainStep> {
        let mut cfg = base.clone();
        cfg.learn.method = method;
        cfg.learn.envs = e;
        // As `caql train` starts: the config's initial theta and seed.
        let mut backend = device.backend(game, e)?;
        if let Some(theta) = caql::learn::init::initial_theta(&cfg.learn, game) {
            backend.set_theta(&theta);
        }
        let mut envs = Envs::new(game.clone(), backend, cfg.learn.seed, 0);
        envs.initial_row =
            caql::learn::initial_row::InitialRow::for_run(&cfg.learn, game.joint_actions);
        let history = History::new(cfg.history_capacity(), cfg.abap.metric);
        let mut me = TrainStep {
            team: Team::All(method),
            envs,
            history,
            done: vec![false; e],
            rewards: vec![0.0; e],
            t: 0,
            before_t: 0,
            before: Phases::default(),
            steps: 0,
            seconds: 0.0,
            cfg,
        };
        for _ in 0..warm_steps(at, e) {
            me.step()?;
            progress.inc(e as u64);
        }
        me.before = me.envs.phases;
        me.before_t = me.t;
        Ok(me)
    }

    /// One training step as `caql train` runs it at `t`: its epsilon, tau and delta_t (and so
    /// D_t, which decides how many environments' rules read the history).
    fn step(&mut self) -> caql::error::Result<()> {
        let e = self.envs.len() as u64;
        self.envs.step(
            &self.cfg,
            &self.team,
            &mut self.history,
            self.t,
            true,
            self.cfg.delta(self.t),
            &self.done,
            &mut self.rewards,
        )?;
        self.t += e;
        Ok(())
    }

    /// Measures for `seconds` more (at least one step).
    pub fn run(&mut self, seconds: f64) -> caql::error::Result<()> {
        let start = Instant::now();
        let first = self.steps;
        while start.elapsed().as_secs_f64() < seconds || self.steps == first {
            self.step()?;
            self.steps += 1;
        }
        self.seconds += start.elapsed().as_secs_f64();
        Ok(())
    }

    pub fn report(&self) -> TrainReport {
        let n = (self.steps * self.envs.len() as u64) as f64;
        TrainReport {
            rate: n / self.seconds.max(1e-12),
            env_steps: n,
            phases: self.envs.phases.since(&self.before),
            at: self.before_t,
            delta: self.cfg.delta(self.before_t),
        }
    }
}
