//! The experiments `caql reproduce` and `caql sweep` share: one job per (scenario, method,
//! seed), every config parsed before anything runs, and the Table I cell they both print.

use crate::config::{Config, Method};
use crate::error::{Error, Result};
use crate::scenario::{self, Scenario};

/// One run of an experiment and the overrides that make its config.
#[derive(Clone)]
pub struct Job {
    pub scenario: &'static Scenario,
    pub method: Method,
    /// `None`: the config's own seed.
    pub seed: Option<u64>,
    /// The `--set` list that makes `cfg` from the scenario's config.
    pub overrides: Vec<String>,
    pub cfg: Config,
}

impl Job {
    /// The run folder's name: `<scenario>-<method>` or `<scenario>-<method>-s<seed>`.
    pub fn name(&self) -> String {
        match self.seed {
            None => format!("{}-{}", self.scenario.id, self.method.name()),
            Some(s) => format!("{}-{}-s{s}", self.scenario.id, self.method.name()),
        }
    }
}

/// Refuses a list flag that names one value twice: two runs of one name would share a folder
/// (and, run side by side, write it at once), and a repeated bench row measures nothing new.
pub fn once<T: PartialEq + std::fmt::Display>(flag: &str, items: &[T]) -> Result<()> {
    for (i, x) in items.iter().enumerate() {
        if items[..i].contains(x) {
            return Err(Error::invalid(flag, format!("names {x} twice")));
        }
    }
    Ok(())
}

/// Every job of scenarios x methods x seeds, in that order, each config checked. `overrides`
/// apply to every run and may not name `learn.method` or `learn.seed`, which the plan sets.
pub fn plan(
    scenarios: &[String],
    methods: &[Method],
    seeds: Option<&[u64]>,
    overrides: &[String],
) -> Result<Vec<Job>> {
    for kv in overrides {
        let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).trim();
        if key == "learn.method" || (seeds.is_some() && key == "learn.seed") {
            return Err(Error::invalid(
                format!("--set {key}"),
                "the experiment sets it for each run",
            ));
        }
    }
    once("--scenarios", scenarios)?;
    let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
    once("--methods", &names)?;
    once("--seeds", seeds.unwrap_or(&[]))?;
    let mut jobs = Vec::new();
    for id in scenarios {
        let sc = scenario::find(id)
            .ok_or_else(|| Error::invalid("--scenarios", format!("unknown scenario '{id}'")))?;
        for &method in methods {
            let per_seed: Vec<Option<u64>> = match seeds {
                None => vec![None],
                Some(s) => s.iter().map(|&x| Some(x)).collect(),
            };
            for seed in per_seed {
                let mut set = overrides.to_vec();
                set.push(format!("learn.method=\"{}\"", method.name()));
                if let Some(s) = seed {
                    set.push(format!("learn.seed={s}"));
                }
                let origin = format!("configs/{}.toml", sc.id);
                let cfg = Config::from_text(Some(sc.config), &origin, &set)?;
                jobs.push(Job {
                    scenario: sc,
                    method,
                    seed,
                    overrides: set,
                    cfg,
                });
            }
        }
    }
    Ok(jobs)
}

/// A Table I cell: "return ± std (success %)".
pub fn cell(mean: f64, std: f64, success: f64) -> String {
    format!("{mean:.3} ± {std:.3} ({:.2}%)", 100.0 * success)
}
