//! `--resume` of the experiments (`caql sweep`, `caql reproduce`, `caql teams`): where each run folder
//! stands against the config the experiment would make it with, and a finished run read back.

use anyhow::Result;
use caql::error::Error;
use caql::learn::train::Trained;
use std::path::Path;

/// Where a run folder stands against the config an experiment would make it with.
pub(crate) enum Stand {
    /// Nothing to go on from: trained anew.
    Fresh,
    /// Stopped with a checkpoint: resumed, with these resumable keys set to the experiment's values.
    Stopped(Vec<String>),
    /// Trained: only its missing evaluations are made.
    Finished,
}

/// Where `dir` stands against the experiment's config `cfg` for it. A run made with another config
/// is refused, naming the first key that differs, rather than mixed into the table; of the
/// keys a resumed run can take anew (`learn.transitions`, `eval.*`, ...), a stopped run is
/// given the experiment's values and a finished one must already have them.
pub(crate) fn state_of(dir: &Path, cfg: &caql::config::Config) -> Result<Stand> {
    let path = dir.join("config.toml");
    let stopped = dir.join("checkpoint.bin").exists();
    let finished = dir.join("params.bin").exists();
    if !path.exists() || !(stopped || finished) {
        return Ok(Stand::Fresh);
    }
    let run = caql::config::Config::load(Some(&path), &[])?;
    let mut differ = Vec::new();
    differing(
        &toml::Value::try_from(&run)?,
        &toml::Value::try_from(cfg)?,
        "",
        &mut differ,
    );
    let refuse = |key: &str, why: &str| -> Result<Stand> {
        Err(Error::invalid(
            path.display().to_string(),
            format!("{key} {why}; run without --resume to start it over"),
        )
        .into())
    };
    let mut set = Vec::new();
    for (key, value) in differ {
        let Some(value) = value.filter(|_| super::resumable(&key)) else {
            return refuse(&key, "differs from this experiment's");
        };
        if finished && (key == "learn.transitions" || key.starts_with("eval.")) {
            return refuse(&key, "of the finished run differs from this experiment's");
        }
        set.push(format!("{key}={value}"));
    }
    // params.bin is written last, and then the checkpoint removed: with both, the run ended.
    Ok(if finished {
        Stand::Finished
    } else {
        Stand::Stopped(set)
    })
}

/// The dotted keys whose values differ between `a` and `b`, with `b`'s value (`None`: the
/// key is unset in `b`).
fn differing(
    a: &toml::Value,
    b: &toml::Value,
    prefix: &str,
    out: &mut Vec<(String, Option<toml::Value>)>,
) {
    match (a, b) {
        (toml::Value::Table(x), toml::Value::Table(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => differing(p, q, &key, out),
                    (_, Some(q)) => out.push((key, Some(q.clone()))),
                    (Some(_), None) => out.push((key, None)),
                    (None, None) => {}
                }
            }
        }
        _ if a != b => out.push((prefix.to_string(), Some(b.clone()))),
        _ => {}
    }
}

/// A finished run folder read back as training left it, with its training's wall seconds.
fn finished(dir: &Path) -> Result<(Trained, f64)> {
    let caql::checkpoint::Saved {
        header,
        theta,
        history,
        ..
    } = caql::checkpoint::read(&dir.join("params.bin"))?;
    let (meta, curve) = super::plot::run_record(dir)?;
    let wall = meta["wall_s"]
        .as_f64()
        .ok_or_else(|| Error::invalid(dir.join("run.json").display().to_string(), "no wall_s"))?;
    let trained = Trained {
        theta,
        history,
        curve,
        transitions: header.transitions,
    };
    Ok((trained, wall))
}

/// The run of `cfg` in `dir` for an experiment: trained, or with `resume` read back where it
/// finished and resumed where it stopped. With it, the training's wall seconds where it was
/// read back (those of its whole run); a run trained or resumed here is timed by the caller.
pub(crate) fn train_or_resume(
    cli: &super::Session,
    cfg: &caql::config::Config,
    dir: &Path,
    resume: bool,
) -> Result<(Trained, Option<f64>)> {
    let stand = if resume {
        state_of(dir, cfg)?
    } else {
        Stand::Fresh
    };
    Ok(match stand {
        Stand::Finished => {
            let (trained, wall) = finished(dir)?;
            (trained, Some(wall))
        }
        Stand::Stopped(_) => (super::train_run(cli, cfg, dir, true, true)?, None),
        Stand::Fresh => (super::train_run(cli, cfg, dir, true, false)?, None),
    })
}
