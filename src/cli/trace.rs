//! `caql trace`: the protocol's trials replayed step by step into a JSON-lines file.

use super::eval::{Loaded, load_run};
use super::{Session, Usage};
use anyhow::Result;
use caql::config::Method;
use caql::error::Error;
use caql::trace::{Header, Keep, Recorder};
use std::path::Path;

pub struct TraceArgs<'a> {
    pub run: &'a Path,
    pub trials: usize,
    pub from: usize,
    pub keep: Keep,
    pub method: Option<Method>,
    pub rules: Option<&'a str>,
    pub set: &'a [String],
    pub out: &'a Path,
}

pub fn trace(cli: &Session, a: &TraceArgs) -> Result<()> {
    if a.trials == 0 {
        return Err(Error::invalid("--trials", "must be at least 1").into());
    }
    let loaded = load_run(a.run, a.set, a.rules)?;
    let team = loaded.team(a.method);
    let Loaded {
        cfg,
        game,
        header,
        theta,
        history,
    } = loaded;
    if a.from >= cfg.eval.trials {
        return Err(Error::invalid(
            "--from",
            format!(
                "trial {} is past the protocol's {} trials (eval.trials)",
                a.from, cfg.eval.trials
            ),
        )
        .into());
    }
    if a.out.is_dir() {
        return Err(Usage(format!(
            "-o {}: is a folder; give the trace file",
            a.out.display()
        ))
        .into());
    }
    let rules: Vec<String> = (0..game.robots)
        .map(|i| team.rule(i).map_or(team.name(), |r| r.name().to_string()))
        .collect();
    let head = Header {
        caql_version: env!("CARGO_PKG_VERSION").into(),
        scenario: cfg.game.scenario.clone(),
        map_name: game.map.name.clone(),
        map_text: game.map.to_text(&format!("{}, as traced", game.map.name)),
        robots: game.robots,
        team: team.name(),
        horizon: cfg.eval.horizon,
        eval_seed: cfg.eval.seed,
        gamma: game.gamma,
        learnt_transitions: header.transitions,
        delta: if team.is_qmdp() {
            0.0
        } else {
            cfg.delta(header.transitions)
        },
    };
    let mut rec = Recorder::new(game.clone(), rules, head, a.keep, a.from, a.trials);
    super::eval::eval_watched(
        cli,
        &cfg,
        &game,
        &team,
        &theta,
        &history,
        header.transitions,
        "trace",
        &mut rec,
    )?;
    let mut text = String::new();
    for line in &rec.lines {
        text.push_str(&serde_json::to_string(line)?);
        text.push('\n');
    }
    caql::checkpoint::write_atomic(a.out, text.as_bytes())?;
    if !cli.quiet {
        eprintln!(
            "traced {} trial(s) of {} on {} -> {}",
            rec.kept,
            team.name(),
            game.map.name,
            a.out.display()
        );
    }
    Ok(())
}
