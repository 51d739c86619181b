//! Learning runs, the paper's evaluation protocol, and the QMDP planning reference.

use super::initial_row::InitialRow;
use super::run::Envs;
use crate::abap::history::History;
use crate::backend::device::Device;
use crate::checkpoint::state::{CurveRow, Snapshot, Totals};
use crate::config::{Config, Method};
use crate::error::Result;
use crate::model::team::TeamGame;
use crate::rng::Stream;
use std::sync::Arc;

pub struct Trained {
    pub theta: Vec<f32>,
    pub history: History,
    pub curve: Vec<CurveRow>,
    pub transitions: u64,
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
        let mut envs = Envs::new(game.clone(), backend, cfg.learn.seed, 0);
        envs.initial_row = InitialRow::for_run(&cfg.learn, game.joint_actions);
        Ok(Trainer {
            envs,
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
        let (j, na) = (game.joint_states, game.joint_actions);
        let (table, row) = InitialRow::split(theta, j, na);
        if row.is_some() != cfg.learn.initial_row {
            let held = if row.is_some() { "holds" } else { "holds no" };
            return Err(crate::error::Error::invalid(
                "checkpoint",
                format!(
                    "{held} the initial belief's own row, against learn.initial_row = {}; set it \
                     as the run was started",
                    cfg.learn.initial_row
                ),
            ));
        }
        let mut tr = Trainer::start(cfg, game, device, Some(table))?;
        if let (true, Some(v)) = (counted, visits) {
            let (v_table, v_row) = InitialRow::split(v, j, na);
            tr.envs.backend.set_visits(v_table);
            if let (Some(r), Some(n)) = (tr.envs.initial_row.as_mut(), v_row) {
                r.visits = n.to_vec();
            }
        }
        if let (Some(r), Some(t)) = (tr.envs.initial_row.as_mut(), row) {
            r.theta = t.to_vec();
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
    ///
    /// A run of at most `IN_LINE_ENVS` environments steps on one thread of its own, in
    /// stretches of `IN_LINE_STEPS` steps between the checks of `stop` and `progress`: its
    /// parallel parts are too small to share, and handing each to the pool and waiting for it
    /// cost more than the work (docs/experiments.md, "Would the command run better on one of
    /// the pool's threads?"). The results do not depend on the threads.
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
        let (pool, stretch) = match in_line(cfg.learn.envs) {
            Some(pool) => (Some(pool), IN_LINE_STEPS * e),
            None => (None, e),
        };
        let team = cfg.team();
        while self.totals.t < until && !stop() {
            let end = until.min(self.totals.t + stretch);
            match pool {
                Some(pool) => pool.install(|| self.steps(end, &team))?,
                None => self.steps(end, &team)?,
            }
            progress(self.totals.t.min(total), total);
        }
        Ok(())
    }

    /// Steps until `end` transitions.
    fn steps(&mut self, end: u64, team: &crate::config::Team) -> Result<()> {
        let cfg = self.cfg;
        let e = cfg.learn.envs as u64;
        let total = cfg.learn.transitions;
        while self.totals.t < end {
            let tt = &mut self.totals;
            let delta = cfg.delta(tt.t);
            let s = self.envs.step(
                cfg,
                team,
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
        }
        Ok(())
    }

    /// theta as it stands (between steps), with the initial row after it if there is one.
    pub fn theta(&mut self) -> Vec<f32> {
        let mut theta = self.envs.backend.theta();
        if let Some(r) = &self.envs.initial_row {
            theta.extend_from_slice(&r.theta);
        }
        theta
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
        let visits = (self.cfg.learn.alpha_by == crate::config::AlphaBy::Visits).then(|| {
            let mut v = self.envs.backend.visits();
            if let Some(r) = &self.envs.initial_row {
                v.extend_from_slice(&r.visits);
            }
            v
        });
        (self.theta(), visits, snap)
    }

    /// Fails on a device fault met while reading the results back.
    pub fn finish(mut self) -> Result<Trained> {
        let theta = self.theta();
        if let Some(msg) = self.envs.backend.fault() {
            return Err(crate::error::Error::Device(msg));
        }
        Ok(Trained {
            theta,
            history: self.history,
            curve: self.curve,
            transitions: self.totals.t,
        })
    }
}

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

/// Learns `cfg.learn.transitions` transitions with `cfg.learn.envs` environments.
/// `progress(done, total)` is called after every step.
pub fn train(
    cfg: &Config,
    game: &Arc<TeamGame>,
    device: &Device,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Trained> {
    if cfg.learn.method == Method::Qmdp {
        check_footprint(cfg, game, device)?;
        return Ok(Trained {
            theta: crate::planning::qmdp(game),
            history: History::new(cfg.history_capacity(), cfg.abap.metric),
            curve: Vec::new(),
            transitions: 0,
        });
    }
    let mut tr = Trainer::new(cfg, game, device)?;
    tr.run(cfg.learn.transitions, progress, &|| false)?;
    tr.finish()
}

/// Runs of at most this many environments step on one thread (`Trainer::run`). Measured on 2
/// cores, MIT follow, 2·10^5 transitions, the whole command on one pool thread against the
/// main thread handing each part to the pool: E = 8 and 16 ran 23% to 26% and 11% faster so,
/// E = 32 10% slower.
const IN_LINE_ENVS: usize = 16;

/// Steps between the checks of `stop` and `progress` in such a run (some 50 ms at E = 8).
const IN_LINE_STEPS: u64 = 64;

/// The one-thread pool that small runs step on (and `caql bench`'s measure of their step),
/// made the first time one asks. `None` for a
/// larger run, for one already on a pool's thread (`caql reproduce` runs its jobs side by side
/// on the workers, whose parts then start inside the pool, and one shared thread would take
/// them in turn), or where no thread could be started: the run then steps as any other.
pub fn in_line(envs: usize) -> Option<&'static rayon::ThreadPool> {
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    if envs > IN_LINE_ENVS || rayon::current_thread_index().is_some() {
        return None;
    }
    POOL.get_or_init(|| rayon::ThreadPoolBuilder::new().num_threads(1).build().ok())
        .as_ref()
}
