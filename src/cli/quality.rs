//! `caql bench --quality`: wall-clock seconds of training until CAQL's evaluated return
//! reaches a share of QMDP's, per backend, scenario and E. Training stops every
//! `--quality-every` transitions to evaluate; only training time counts.

use super::game_of;
use anyhow::Result;
use caql::backend::device::Device;
use caql::config::{Config, Method, Team};
use caql::learn::{eval, train};
use serde_json::{Value, json};
use std::time::Instant;

pub struct QualityArgs {
    /// The share of QMDP's return to reach (0.95).
    pub share: f64,
    /// Transitions between evaluations.
    pub every: u64,
    /// Transitions at most.
    pub budget: u64,
    /// Trials per evaluation.
    pub trials: usize,
    /// One run per seed.
    pub seeds: Vec<u64>,
}

/// One row: seconds of training to the target, or null when the budget ran out first.
pub fn time_to_quality(
    base: &Config,
    dev: &Device,
    scenario: &str,
    e: usize,
    seed: u64,
    q: &QualityArgs,
) -> Result<Value> {
    let mut cfg = base.clone();
    cfg.game.scenario = scenario.into();
    cfg.learn.envs = e;
    cfg.learn.seed = seed;
    cfg.learn.transitions = q.budget;
    cfg.eval.trials = q.trials;
    let game = game_of(&cfg)?;
    let qmdp = caql::planning::qmdp(&game);
    let empty = caql::abap::history::History::new(1, cfg.abap.metric);
    let reference = eval::evaluate(
        &cfg,
        &game,
        &Team::All(Method::Qmdp),
        &qmdp,
        &empty,
        0,
        dev,
        &mut |_, _| {},
    )?;
    let target = q.share * reference.mean_return;
    let clock = Instant::now();
    let mut trainer = train::Trainer::new(&cfg, &game, dev)?;
    let mut trained_s = clock.elapsed().as_secs_f64();
    let mut points = Vec::new();
    let mut reached = Value::Null;
    while trainer.t() < q.budget {
        let next = (trainer.t() / q.every + 1) * q.every;
        let clock = Instant::now();
        trainer.run(next.min(q.budget), &mut |_, _| {}, &|| false)?;
        let theta = trainer.theta();
        trained_s += clock.elapsed().as_secs_f64();
        let s = eval::evaluate(
            &cfg,
            &game,
            &Team::All(Method::Caql),
            &theta,
            &trainer.history,
            trainer.t(),
            dev,
            &mut |_, _| {},
        )?;
        points.push(json!({"transitions": trainer.t(), "train_s": trained_s, "return": s.mean_return, "success": s.success}));
        if s.mean_return >= target {
            reached = json!(trained_s);
            break;
        }
    }
    Ok(json!({
        "backend": dev.describe(), "scenario": scenario, "envs": e, "seed": seed,
        "qmdp_return": reference.mean_return, "target_return": target,
        "seconds_to_target": reached, "transitions": trainer.t(), "points": points,
    }))
}
