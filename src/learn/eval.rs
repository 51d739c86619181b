//! The paper's evaluation protocol: exploration off, independent trials from the start
//! configuration and the initial belief, under one method's rule on a learnt theta.

use super::initial_row::InitialRow;
use super::run::Envs;
use crate::abap::history::History;
use crate::backend::device::Device;
use crate::config::{Config, Method, Team};
use crate::error::Result;
use crate::model::team::TeamGame;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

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
    /// Share of steps whose D_t holds two joint actions that do not combine into members of
    /// D_t (`JointSpace::conflict`): where independent picks can miscoordinate.
    #[serde(default)]
    pub conflict_steps: f64,
}

/// The rules that judge CAQL's own theta, history and D_t beside ABAP in `reproduce` and
/// `sweep`: what coordination is worth, apart from what learning produced.
pub const SAME_THETA_RULES: [Method; 2] = [Method::NoCoord, Method::Central];

/// How long a failed trial must sit in one joint state, at the end, to count as stalled.
pub const STALL_STEPS: usize = 30;

/// One trial's outcome, for a `Watch`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    pub discounted_return: f64,
    pub success: bool,
    /// Failed with the team in one joint state for the last `STALL_STEPS` steps.
    pub stalled: bool,
    pub steps: usize,
}

/// Looks inside an evaluation (`caql trace`): called around every step of every batch.
pub trait Watch {
    /// Before step `k` of the batch whose first trial is `first`: the true states and the
    /// beliefs the robots decide on.
    fn before(&mut self, first: usize, k: usize, envs: &mut Envs, done: &[bool]) -> Result<()>;
    /// After it: the decision and its outcome; `ran[i]` says trial `first + i` took the step,
    /// `still[i]` counts the steps its joint state has not changed.
    fn after(
        &mut self,
        first: usize,
        k: usize,
        envs: &Envs,
        rewards: &[f64],
        ran: &[bool],
        still: &[usize],
    );
    /// After each batch; returning false ends the evaluation there.
    fn batch_end(&mut self, first: usize, outcomes: &[Outcome]) -> Result<bool>;
}

/// Watches nothing.
pub struct Blind;

impl Watch for Blind {
    fn before(&mut self, _: usize, _: usize, _: &mut Envs, _: &[bool]) -> Result<()> {
        Ok(())
    }
    fn after(&mut self, _: usize, _: usize, _: &Envs, _: &[f64], _: &[bool], _: &[usize]) {}
    fn batch_end(&mut self, _: usize, _: &[Outcome]) -> Result<bool> {
        Ok(true)
    }
}

/// The paper's protocol: exploration off, `trials` independent trials of `horizon` steps from
/// the start configuration and the initial belief; a trial ends at the goal. With
/// `eval.history = "extend"` the trials' plays enter (a copy of) the history, stamped with one
/// clock that runs on across batches, so "most recent" stays well defined.
#[allow(clippy::too_many_arguments)] // one call site per command; a struct would only rename them
pub fn evaluate(
    cfg: &Config,
    game: &Arc<TeamGame>,
    team: &Team,
    theta: &[f32],
    history: &History,
    learnt_t: u64,
    device: &Device,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<EvalStats> {
    evaluate_watched(
        cfg, game, team, theta, history, learnt_t, device, progress, &mut Blind,
    )
}

/// `evaluate`, with `watch` called around every step.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_watched(
    cfg: &Config,
    game: &Arc<TeamGame>,
    team: &Team,
    theta: &[f32],
    history: &History,
    learnt_t: u64,
    device: &Device,
    progress: &mut dyn FnMut(u64, u64),
    watch: &mut dyn Watch,
) -> Result<EvalStats> {
    let ev = &cfg.eval;
    let sizes = crate::footprint::Sizes::new(game.map.cells, game.robots);
    crate::footprint::evaluation(cfg, sizes, history.len(), matches!(device, Device::Gpu(_)))
        .check(
            &format!("evaluating {} trials", ev.trials),
            cfg.memory_limit_bytes as u128,
        )?;
    let delta = if team.is_qmdp() {
        0.0
    } else {
        cfg.delta(learnt_t)
    };
    let mut hist = history.clone();
    let (mut returns, mut successes, mut coord, mut steps, mut collisions) =
        (Vec::with_capacity(ev.trials), 0usize, 0u64, 0u64, 0u64);
    let (mut first_collisions, mut stalled, mut conflicts) = (0u64, 0u64, 0u64);
    let mut first = 0;
    let mut clock = learnt_t;
    // A theta learnt with `learn.initial_row` carries the initial belief's row after it.
    let (table, row) = InitialRow::split(theta, game.joint_states, game.joint_actions);
    let row = row.map(|r| InitialRow {
        theta: r.to_vec(),
        visits: vec![0.0; r.len()],
    });
    while first < ev.trials {
        let b = ev.batch.min(ev.trials - first);
        let mut backend = device.backend(game, b)?;
        backend.set_theta(table);
        let mut envs = Envs::new(game.clone(), backend, ev.seed, first);
        envs.initial_row = row.clone();
        let mut done = vec![false; b];
        let mut ret = vec![0.0f64; b];
        let mut rewards = vec![0.0; b];
        let mut disc = 1.0;
        // Steps since each trial's true joint state last changed, and that state.
        let mut still = vec![0usize; b];
        let mut last = envs.states.clone();
        let mut steps_taken = vec![0usize; b];
        let (mut ran, mut members) = (vec![false; b], Vec::new());
        for k in 0..ev.horizon {
            watch.before(first, k, &mut envs, &done)?;
            for (r, d) in ran.iter_mut().zip(&done) {
                *r = !d;
            }
            let s = envs.step(
                cfg,
                team,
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
            for i in (0..b).filter(|&i| !done[i]) {
                envs.d_members_into(i, &mut members);
                conflicts += envs.space.conflict(&members) as u64;
            }
            for i in 0..b {
                if !done[i] {
                    steps_taken[i] += 1;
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
            watch.after(first, k, &envs, &rewards, &ran, &still);
            disc *= game.gamma;
            if done.iter().all(|&d| d) {
                break;
            }
        }
        let stall = STALL_STEPS.min(ev.horizon);
        let outcomes: Vec<Outcome> = (0..b)
            .map(|i| Outcome {
                discounted_return: ret[i],
                success: done[i],
                stalled: !done[i] && still[i] >= stall,
                steps: steps_taken[i],
            })
            .collect();
        stalled += outcomes.iter().filter(|o| o.stalled).count() as u64;
        returns.extend(ret);
        first += b;
        progress(first as u64, ev.trials as u64);
        if !watch.batch_end(first - b, &outcomes)? {
            break;
        }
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
        conflict_steps: conflicts as f64 / steps.max(1) as f64,
    })
}
