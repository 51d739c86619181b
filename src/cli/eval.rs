//! `caql eval`: the paper's protocol on a run folder or a parameter file.

use super::*;
use anyhow::Result;
use caql::checkpoint;
use caql::config::{Config, Method, Team};
use caql::error::Error;
use caql::learn::eval::EvalStats;
use caql::model::team::TeamGame;
use std::path::Path;
use std::sync::Arc;

pub(crate) fn eval_stats(
    cli: &Session,
    cfg: &Config,
    game: &Arc<TeamGame>,
    team: &Team,
    theta: &[f32],
    history: &caql::abap::history::History,
    t: u64,
) -> Result<EvalStats> {
    eval_watched(
        cli,
        cfg,
        game,
        team,
        theta,
        history,
        t,
        "eval",
        &mut caql::learn::eval::Blind,
    )
}

/// `eval_stats` with `watch` looking on, under a bar labelled `what`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_watched(
    cli: &Session,
    cfg: &Config,
    game: &Arc<TeamGame>,
    team: &Team,
    theta: &[f32],
    history: &caql::abap::history::History,
    t: u64,
    what: &str,
    watch: &mut dyn caql::learn::eval::Watch,
) -> Result<EvalStats> {
    let pb = bar(
        cli,
        cfg.eval.trials as u64,
        &format!("{what} {}", team.name()),
    );
    let s = caql::learn::eval::evaluate_watched(
        cfg,
        game,
        team,
        theta,
        history,
        t,
        device(cli)?,
        &mut |d, _| pb.set_position(d),
        watch,
    )?;
    pb.finish_and_clear();
    Ok(s)
}

/// A run folder's (or a parameter file's) config, game and learnt parameters.
pub(crate) struct Loaded {
    pub cfg: Config,
    pub game: Arc<TeamGame>,
    pub header: checkpoint::Header,
    pub theta: Vec<f32>,
    pub history: caql::abap::history::History,
}

impl Loaded {
    /// The run's own team unless `--method` (or `--rules`, `--set team.rules`) says otherwise.
    pub fn team(&self, method: Option<Method>) -> Team {
        method.map_or_else(|| self.cfg.team(), Team::All)
    }
}

/// Reads `run` (a folder, or a params.bin or checkpoint.bin in one) with `set` and `--rules`.
pub(crate) fn load_run(run: &Path, set: &[String], rules: Option<&str>) -> Result<Loaded> {
    let folder = if run.is_file() {
        run.parent().unwrap_or(Path::new("."))
    } else {
        run
    };
    let cfg_path = folder.join("config.toml");
    if !cfg_path.exists() {
        let why = if !run.exists() {
            "no such file or folder"
        } else if run.is_file() {
            "no config.toml beside it (a parameter file is read with its run folder's config)"
        } else {
            "not a run folder (no config.toml)"
        };
        return Err(Error::invalid(run.display().to_string(), why).into());
    }
    let cfg = load_with_rules(&cfg_path, set, rules)?;
    let game = game_of(&cfg)?;
    let params = if run.is_file() {
        run.to_path_buf()
    } else {
        run.join("params.bin")
    };
    // An interrupted run has a checkpoint but no final parameters yet.
    if !run.is_file() && !params.exists() && run.join("checkpoint.bin").exists() {
        return Err(Error::invalid(
            params.display().to_string(),
            format!(
                "missing: the run was interrupted; give {} to use its checkpoint, or finish it with caql train --resume {}",
                run.join("checkpoint.bin").display(),
                run.display()
            ),
        )
        .into());
    }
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
    Ok(Loaded {
        cfg,
        game,
        header,
        theta,
        history,
    })
}

pub(crate) fn eval_run(
    cli: &Session,
    run: &Path,
    set: &[String],
    method: Option<Method>,
    rules: Option<&str>,
) -> Result<()> {
    if method.is_some() && rules.is_some() {
        return Err(Usage(
            "give --method (every robot) or --rules (one per robot), not both".into(),
        )
        .into());
    }
    let loaded = load_run(run, set, rules)?;
    let team = loaded.team(method);
    let Loaded {
        cfg,
        game,
        header,
        theta,
        history,
    } = loaded;
    let s = eval_stats(
        cli,
        &cfg,
        &game,
        &team,
        &theta,
        &history,
        header.transitions,
    )?;
    // A folder's evaluation under its own config is kept for `caql report`: its own method's
    // as eval.json, another rule's on the same theta and history as eval-<rule>.json.
    if run.is_dir() && set.is_empty() && rules.is_none() {
        let own = team.name() == header.method;
        let doc = serde_json::json!({"method": team.name(), "learnt_by": header.method, "trials": cfg.eval.trials, "horizon": cfg.eval.horizon, "stats": s});
        let name = if own {
            "eval.json".to_string()
        } else {
            format!("eval-{}.json", team.name())
        };
        checkpoint::write_atomic(
            &run.join(name),
            serde_json::to_string_pretty(&doc)?.as_bytes(),
        )?;
    }
    if cli.json {
        println!(
            "{}",
            serde_json::json!({"run": run, "method": team.name(), "stats": s})
        );
    } else {
        println!(
            "{} on {}: discounted return {:.3} ± {:.3}, success {:.2}%, coordination {:.1}%, collisions/trial {:.2}, first step colliding {:.2}%, failed stalled {:.2}%, conflicts in D_t {:.1}% of steps ({} trials of {} steps)",
            team.name(),
            game.map.name,
            s.mean_return,
            s.std_return,
            100.0 * s.success,
            100.0 * s.coordination,
            s.collisions_per_trial,
            100.0 * s.first_step_collisions,
            100.0 * s.stalled_failures,
            100.0 * s.conflict_steps,
            s.trials,
            cfg.eval.horizon
        );
    }
    Ok(())
}
