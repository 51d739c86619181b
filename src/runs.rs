//! A run folder on disk: what it holds, how a new run claims it, and how a finished run and
//! its learning curve are written (each file atomically, see `checkpoint::write_atomic`).

use crate::abap::history::History;
use crate::checkpoint::{self, state::CurveRow};
use crate::config::Config;
use crate::error::{Error, Result};
use crate::learn::train::Trained;
use crate::model::team::TeamGame;
use std::path::Path;

/// What a run folder holds besides its config.
pub const RUN_FILES: [&str; 5] = [
    "params.bin",
    "run.json",
    "curve.csv",
    "curve.jsonl",
    "checkpoint.bin",
];

/// A new run may go into `dir` when it holds no run; with `force`, the old run's files are
/// removed first, so the folder never pairs a new config with old results.
pub fn claim_run_folder(dir: &Path, force: bool) -> Result<()> {
    let held: Vec<&str> = RUN_FILES
        .iter()
        .copied()
        .filter(|f| dir.join(f).exists())
        .collect();
    if held.is_empty() {
        return Ok(());
    }
    if !force {
        let hint = if held.contains(&"checkpoint.bin") {
            format!(
                "go on with --resume {}, or pass --force to replace it",
                dir.display()
            )
        } else {
            "pass --force to replace it".into()
        };
        return Err(Error::invalid(
            dir.display().to_string(),
            format!("holds a run ({}); {hint}", held.join(", ")),
        ));
    }
    for f in held.iter().chain(&["config.toml"]) {
        let p = dir.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    Ok(())
}

/// The largest run record (run.json, eval*.json) read: a few kilobytes in practice.
pub const MAX_RECORD_BYTES: u64 = 64 << 20;

/// Checks that `dir` holds a finished run before its files are read, so that a mistyped path
/// is named as such rather than by the first file inside it that is missing.
pub fn finished_run(dir: &Path) -> Result<()> {
    let why = if !dir.exists() {
        "no such file or folder"
    } else if !dir.is_dir() {
        "not a run folder (give the folder, not a file in it)"
    } else if !dir.join("run.json").exists() {
        "not a finished run (no run.json)"
    } else {
        return Ok(());
    };
    Err(Error::invalid(dir.display().to_string(), why))
}

/// Checks that `dir` holds a run that `--resume` can go on with, before anything in it is
/// read or written.
pub fn stopped_run(dir: &Path) -> Result<()> {
    let why = if !dir.exists() {
        "no such file or folder"
    } else if !dir.join("config.toml").exists() {
        "not a run folder (no config.toml)"
    } else if dir.join("checkpoint.bin").exists() {
        return Ok(());
    } else if dir.join("params.bin").exists() {
        "the run is finished: there is no checkpoint.bin to resume from"
    } else {
        "holds no checkpoint.bin to resume from"
    };
    Err(Error::invalid(dir.display().to_string(), why))
}

/// The parameter file's header for a run of `cfg` at `transitions`.
pub fn header_of(
    cfg: &Config,
    game: &TeamGame,
    history: &History,
    transitions: u64,
    resume: Option<crate::checkpoint::state::Snapshot>,
) -> checkpoint::Header {
    checkpoint::Header {
        scenario: cfg.game.scenario.clone(),
        method: cfg.team().name(),
        joint_states: game.joint_states,
        joint_actions: game.joint_actions,
        transitions,
        history_capacity: history.capacity(),
        metric: history.metric(),
        plays: history.len(),
        resume,
        visits: false,
        initial_row: false,
    }
}

pub fn write_curve(dir: &Path, curve: &[CurveRow]) -> Result<()> {
    let csv_path = dir.join("curve.csv");
    let bad = |e: String| Error::io(&csv_path, std::io::Error::other(e));
    let mut csv = csv::Writer::from_writer(Vec::new());
    let mut jsonl = String::new();
    for r in curve {
        csv.serialize(r).map_err(|e| bad(e.to_string()))?;
        jsonl.push_str(&serde_json::to_string(r).map_err(|e| bad(e.to_string()))?);
        jsonl.push('\n');
    }
    let bytes = csv.into_inner().map_err(|e| bad(e.to_string()))?;
    checkpoint::write_atomic(&csv_path, &bytes)?;
    checkpoint::write_atomic(&dir.join("curve.jsonl"), jsonl.as_bytes())?;
    Ok(())
}

pub fn write_run(
    cfg: &Config,
    game: &TeamGame,
    trained: &Trained,
    dir: &Path,
    wall: f64,
    git_revision: &str,
) -> Result<()> {
    let w = |name: &str, bytes: &[u8]| checkpoint::write_atomic(&dir.join(name), bytes);
    w("config.toml", cfg.to_toml().as_bytes())?;
    let meta = serde_json::json!({
        "scenario": cfg.game.scenario, "map": game.map.name, "method": cfg.team().name(), "seed": cfg.learn.seed,
        "git_revision": git_revision, "transitions": trained.transitions, "wall_s": wall, "caql_version": env!("CARGO_PKG_VERSION"),
    });
    let meta = serde_json::to_string_pretty(&meta).unwrap_or_else(|_| meta.to_string());
    w("run.json", meta.as_bytes())?;
    write_curve(dir, &trained.curve)?;
    let header = header_of(cfg, game, &trained.history, trained.transitions, None);
    w(
        "params.bin",
        &checkpoint::encode(&header, &trained.theta, None, &trained.history),
    )?;
    Ok(())
}
