//! `caql train`: a run folder, trained from a config or resumed from its checkpoint.

use super::*;
use anyhow::{Result, bail};
use caql::backend::device::Device;
use caql::checkpoint;
use caql::config::{Config, Method};
use caql::error::Error;
use caql::learn::train;
use std::path::Path;

/// The overrides a resumed run can honour: those that change nothing its checkpoint holds.
pub(crate) fn resumable_overrides(set: &[String]) -> Result<()> {
    for o in set {
        let key = o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim();
        if !resumable(key) {
            bail!(Usage(format!(
                "--set {key}: a resumed run keeps the settings its checkpoint was made with; only \
                 learn.transitions, learn.checkpoint_every, eval.* and memory_limit_bytes can change"
            )));
        }
    }
    Ok(())
}

/// Whether a resumed run can take a new value of `key` (a dotted config key).
pub(crate) fn resumable(key: &str) -> bool {
    matches!(
        key,
        "learn.transitions" | "learn.checkpoint_every" | "memory_limit_bytes"
    ) || key.starts_with("eval.")
}

/// Training stopped by Ctrl-C after a checkpoint (exit status 130).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Interrupted(pub(crate) String);

/// An experiment of many runs (under `runs`) stopped by a signal: says so for the whole, and
/// what running it again does (`then`), where one run's message would point at that run alone.
pub(crate) fn experiment_stopped(e: anyhow::Error, runs: &Path, then: &str) -> anyhow::Error {
    if e.downcast_ref::<Interrupted>().is_none() {
        return e;
    }
    Interrupted(format!(
        "interrupted: the runs under {} that were under way keep their checkpoints; {then}",
        runs.display()
    ))
    .into()
}

/// Trains and writes the run folder: config.toml and run.json first, checkpoint.bin every
/// `learn.checkpoint_every` transitions and on Ctrl-C, then curve.csv, curve.jsonl and
/// params.bin. With `resume`, goes on from the folder's checkpoint.bin. With `silent`, no
/// summary line (a caller reports instead).
pub(crate) fn train_run(
    cli: &Session,
    cfg: &Config,
    dir: &Path,
    silent: bool,
    resume: bool,
) -> Result<train::Trained> {
    // Before the model and the initial theta are built, so that a signal in the first seconds
    // still ends in a checkpoint.
    interrupt::watch();
    let game = game_of(cfg)?;
    let started = std::time::Instant::now();
    let device = device(cli)?;
    // Refused before the run folder is touched.
    train::check_footprint(cfg, &game, device)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    checkpoint::remove_stale_temps(dir);
    let ck_path = dir.join("checkpoint.bin");
    if cfg.learn.method == Method::Qmdp {
        let trained = train::train(cfg, &game, device, &mut |_, _| {})?;
        caql::runs::write_run(
            cfg,
            &game,
            &trained,
            dir,
            started.elapsed().as_secs_f64(),
            &git_revision(),
        )?;
        return Ok(trained);
    }
    let mut trainer = if resume {
        let checkpoint::Saved {
            header,
            theta,
            visits,
            history,
        } = checkpoint::read(&ck_path)?;
        let snap = header.resume.ok_or_else(|| {
            Error::invalid(ck_path.display().to_string(), "holds no resume state")
        })?;
        if header.joint_states != game.joint_states
            || header.joint_actions != game.joint_actions
            || header.method != cfg.team().name()
        {
            return Err(Error::invalid(
                ck_path.display().to_string(),
                "was written for another game or method than the run's config",
            )
            .into());
        }
        let trainer =
            train::Trainer::resume(cfg, &game, device, &theta, visits.as_deref(), history, snap)
                .map_err(|e| match e {
                    // Keep the type (exit status 2) and name the file once.
                    Error::Invalid { msg, .. } => {
                        Error::invalid(ck_path.display().to_string(), msg)
                    }
                    other => other,
                })?;
        // The overrides taken (`--set learn.transitions=...`) are recorded only once the
        // checkpoint is known to resume: a refused resume leaves the folder as it was.
        let cfg_path = dir.join("config.toml");
        let toml = cfg.to_toml();
        if std::fs::read_to_string(&cfg_path).ok().as_deref() != Some(toml.as_str()) {
            checkpoint::write_atomic(&cfg_path, toml.as_bytes())?;
        }
        trainer
    } else {
        let w = |name: &str, bytes: &[u8]| checkpoint::write_atomic(&dir.join(name), bytes);
        w("config.toml", cfg.to_toml().as_bytes())?;
        train::Trainer::new(cfg, &game, device)?
    };
    let pb = bar(
        cli,
        cfg.learn.transitions,
        &format!("train {}", cfg.team().name()),
    );
    let total = cfg.learn.transitions;
    let every = cfg.learn.checkpoint_every;
    let stop = interrupt::requested;
    while trainer.t() < total {
        let next = trainer
            .t()
            .checked_div(every)
            .map_or(total, |k| (k + 1) * every);
        if let Err(e) = trainer.run(next, &mut |d, _| pb.set_position(d), &stop) {
            // The last periodic checkpoint, if any, stays: it holds finite values.
            pb.finish_and_clear();
            let kept = if ck_path.exists() {
                format!("; the last checkpoint ({}) is kept", ck_path.display())
            } else {
                String::new()
            };
            return Err(anyhow::anyhow!(e).context(format!("{}{kept}", dir.display())));
        }
        if stop() || trainer.t() < total {
            let (theta, visits, snap) = trainer.snapshot();
            let header =
                caql::runs::header_of(cfg, &game, &trainer.history, trainer.t(), Some(snap));
            checkpoint::write_atomic(
                &ck_path,
                &checkpoint::encode(&header, &theta, visits.as_deref(), &trainer.history),
            )?;
            caql::runs::write_curve(dir, &trainer.curve)?;
        }
        if stop() {
            pb.finish_and_clear();
            return Err(Interrupted(format!(
                "interrupted after {} transitions; checkpoint written; go on with: caql train --resume {}",
                trainer.t(),
                dir.display()
            ))
            .into());
        }
    }
    let trained = trainer.finish()?;
    pb.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    caql::runs::write_run(cfg, &game, &trained, dir, wall, &git_revision())?;
    let _ = std::fs::remove_file(&ck_path);
    if silent {
    } else if cli.json {
        println!(
            "{}",
            serde_json::json!({"run": dir, "transitions": trained.transitions, "wall_s": wall, "final": trained.curve.last(),
                "peak_memory_bytes": peak_memory_bytes(),
                "estimated_memory_bytes": caql::footprint::training(cfg, caql::footprint::Sizes::new(game.map.cells, game.robots), matches!(device, Device::Gpu(_))).total() as u64})
        );
    } else if !cli.quiet {
        let last = trained.curve.last();
        println!(
            "trained {} on {} for {} transitions in {wall:.1}s: total reward {:.0}, {} goals -> {}",
            cfg.team().name(),
            game.map.name,
            trained.transitions,
            last.map_or(0.0, |r| r.total_reward),
            last.map_or(0, |r| r.successes),
            dir.display()
        );
    }
    Ok(trained)
}
