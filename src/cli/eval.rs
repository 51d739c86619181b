//! `caql eval`: the paper's protocol on a run folder or a parameter file.

use super::*;
use anyhow::Result;
use caql::checkpoint;
use caql::config::{Config, Method};
use caql::error::Error;
use caql::learn::eval::EvalStats;
use caql::model::team::TeamGame;
use std::path::Path;
use std::sync::Arc;

pub(crate) fn eval_stats(
    cli: &Session,
    cfg: &Config,
    game: &Arc<TeamGame>,
    method: Method,
    theta: &[f32],
    history: &caql::abap::history::History,
    t: u64,
) -> Result<EvalStats> {
    let pb = bar(
        cli,
        cfg.eval.trials as u64,
        &format!("eval {}", method.name()),
    );
    let device = device(cli)?;
    let s =
        caql::learn::eval::evaluate(cfg, game, method, theta, history, t, device, &mut |d, _| {
            pb.set_position(d)
        })?;
    pb.finish_and_clear();
    Ok(s)
}

pub(crate) fn eval_run(
    cli: &Session,
    run: &Path,
    set: &[String],
    rule: Option<&str>,
) -> Result<()> {
    let folder = if run.is_file() {
        run.parent().unwrap_or(Path::new("."))
    } else {
        run
    };
    let cfg_path = folder.join("config.toml");
    if !cfg_path.exists() {
        return Err(Error::invalid(
            run.display().to_string(),
            "not a run folder (no config.toml)",
        )
        .into());
    }
    let cfg = Config::load(Some(&cfg_path), set)?;
    let game = game_of(&cfg)?;
    let params = if run.is_file() {
        run.to_path_buf()
    } else {
        run.join("params.bin")
    };
    let checkpoint::Saved {
        header,
        theta,
        history,
        ..
    } = checkpoint::read(&params)?;
    if header.joint_states != game.joint_states || header.joint_actions != game.joint_actions {
        return Err(Error::invalid(
            params.display().to_string(),
            format!(
                "parameters for {} x {}, but the config's game has {} x {}",
                header.joint_states, header.joint_actions, game.joint_states, game.joint_actions
            ),
        )
        .into());
    }
    let method = Method::parse(rule.unwrap_or(&header.method)).ok_or_else(|| {
        Error::invalid(
            params.display().to_string(),
            format!("unknown method '{}'", header.method),
        )
    })?;
    let s = eval_stats(
        cli,
        &cfg,
        &game,
        method,
        &theta,
        &history,
        header.transitions,
    )?;
    // A folder's evaluation under its own config is kept for `caql report`: its own method's
    // as eval.json, another rule's on the same theta and history as eval-<rule>.json.
    if run.is_dir() && set.is_empty() {
        let own = method.name() == header.method;
        let doc = serde_json::json!({"method": method.name(), "learnt_by": header.method, "trials": cfg.eval.trials, "horizon": cfg.eval.horizon, "stats": s});
        let name = if own {
            "eval.json".to_string()
        } else {
            format!("eval-{}.json", method.name())
        };
        checkpoint::write_atomic(
            &run.join(name),
            serde_json::to_string_pretty(&doc)?.as_bytes(),
        )?;
    }
    if cli.json {
        println!(
            "{}",
            serde_json::json!({"run": run, "method": method.name(), "stats": s})
        );
    } else {
        println!(
            "{} on {}: discounted return {:.3} ± {:.3}, success {:.2}%, coordination {:.1}%, collisions/trial {:.2}, first step colliding {:.2}%, failed stalled {:.2}% ({} trials of {} steps)",
            method.name(),
            game.map.name,
            s.mean_return,
            s.std_return,
            100.0 * s.success,
            100.0 * s.coordination,
            s.collisions_per_trial,
            100.0 * s.first_step_collisions,
            100.0 * s.stalled_failures,
            s.trials,
            cfg.eval.horizon
        );
    }
    Ok(())
}
