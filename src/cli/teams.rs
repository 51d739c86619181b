//! `caql teams`: the mixed-team experiment of docs/results.md, "Mixed teams". For each map,
//! seed and partner rule X: CAQL+CAQL, X+X and CAQL+X each learn and are judged as they
//! learnt; then CAQL+X and X+X are judged on CAQL+CAQL's own theta and history.

use super::resume::train_or_resume;
use super::{Session, bar_forced, device, eval_stats};
use anyhow::Result;
use caql::backend::device::Device;
use caql::config::{Config, Rule, Team};
use caql::error::Error;
use caql::learn::eval::EvalStats;
use caql::scenario::{self, Scenario};
use indicatif::ProgressBar;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The quick run's size, for CI.
const QUICK: [&str; 4] = [
    "learn.transitions=4000",
    "learn.envs=8",
    "eval.trials=40",
    "eval.horizon=60",
];

pub struct TeamsArgs {
    pub scenarios: Vec<String>,
    pub partners: Vec<String>,
    pub seeds: Vec<u64>,
    pub quick: bool,
    pub set: Vec<String>,
    pub out: PathBuf,
    pub resume: bool,
}

/// One team that learns: its config and run folder.
struct Learner {
    sc: &'static Scenario,
    seed: u64,
    rules: Vec<Rule>,
    cfg: Config,
}

impl Learner {
    fn team(&self) -> Team {
        Team::Rules(self.rules.clone())
    }
    fn dir(&self, out: &Path) -> PathBuf {
        out.join("runs").join(format!(
            "{}-{}-s{}",
            self.sc.id,
            self.team().name(),
            self.seed
        ))
    }
}

/// What one learner's job measured: its own team's figures, and (CAQL+CAQL only) the
/// figures of other teams on its theta, by team name.
struct Judged {
    own: EvalStats,
    on_theta: Vec<(String, EvalStats)>,
}

fn parse_rules(list: &[String]) -> Result<Vec<Rule>> {
    list.iter()
        .map(|r| {
            Rule::parse(r).filter(|&r| r != Rule::Caql).ok_or_else(|| {
                Error::invalid(
                    "--partners",
                    format!(
                        "'{}' is not a partner rule (known: no-coord, greedy, fixed, stubborn, random)",
                        caql::error::clip_quoted(r)
                    ),
                )
                .into()
            })
        })
        .collect()
}

pub fn teams(cli: &Session, a: &TeamsArgs) -> Result<()> {
    let partners = parse_rules(&a.partners)?;
    if partners.is_empty() || a.seeds.is_empty() {
        return Err(super::Usage("give at least one partner rule and one seed".into()).into());
    }
    caql::experiment::once("--scenarios", &a.scenarios)?;
    caql::experiment::once("--partners", &a.partners)?;
    caql::experiment::once("--seeds", &a.seeds)?;
    let ids: Vec<&'static Scenario> = if a.scenarios.is_empty() {
        scenario::SCENARIOS.iter().collect()
    } else {
        a.scenarios
            .iter()
            .map(|id| {
                scenario::find(id).ok_or_else(|| {
                    Error::invalid("--scenarios", format!("unknown scenario '{id}'"))
                })
            })
            .collect::<std::result::Result<_, _>>()?
    };
    let mut set: Vec<String> = if a.quick {
        QUICK.iter().map(|s| s.to_string()).collect()
    } else {
        Vec::new()
    };
    for kv in &a.set {
        let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).trim();
        if matches!(key, "team.rules" | "learn.seed" | "learn.method") {
            return Err(Error::invalid(
                format!("--set {key}"),
                "the experiment sets it for each run",
            )
            .into());
        }
        set.push(kv.clone());
    }
    // Every config is built and checked before anything runs.
    let mut learners = Vec::new();
    for &sc in &ids {
        for &seed in &a.seeds {
            let mut teams = vec![vec![Rule::Caql; 2]];
            for &x in &partners {
                teams.push(vec![x, x]);
                teams.push(vec![Rule::Caql, x]);
            }
            for rules in teams {
                let mut s = set.clone();
                s.push(format!("learn.seed={seed}"));
                s.push("game.robots=2".into());
                let names: Vec<String> =
                    rules.iter().map(|r| format!("\"{}\"", r.name())).collect();
                s.push(format!("team.rules=[{}]", names.join(", ")));
                let cfg =
                    Config::from_text(Some(sc.config), &format!("configs/{}.toml", sc.id), &s)?;
                learners.push(Learner {
                    sc,
                    seed,
                    rules,
                    cfg,
                });
            }
        }
    }
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let started = std::time::Instant::now();
    let side_by_side = matches!(device(cli)?, Device::Cpu);
    let pb = if side_by_side {
        cli.hide_bars();
        bar_forced(cli, learners.len() as u64, "teams")
    } else {
        ProgressBar::hidden()
    };
    let judged_on_caql: Vec<Team> = partners
        .iter()
        .flat_map(|&x| [Team::Rules(vec![Rule::Caql, x]), Team::Rules(vec![x, x])])
        .collect();
    let run = |l: &Learner| -> Result<Judged> {
        let game = super::game_of(&l.cfg)?;
        let dir = l.dir(&a.out);
        let (trained, _) = train_or_resume(cli, &l.cfg, &dir, a.resume)?;
        let judge = |team: &Team| {
            eval_stats(
                cli,
                &l.cfg,
                &game,
                team,
                &trained.theta,
                &trained.history,
                trained.transitions,
            )
        };
        let own = judge(&l.team())?;
        let mut on_theta = Vec::new();
        if l.rules == [Rule::Caql, Rule::Caql] {
            for team in &judged_on_caql {
                on_theta.push((team.name(), judge(team)?));
            }
        }
        pb.inc(1);
        Ok(Judged { own, on_theta })
    };
    let done: Vec<Judged> = if side_by_side {
        learners
            .par_iter()
            .with_max_len(1)
            .map(run)
            .collect::<Result<_>>()
    } else {
        learners.iter().map(run).collect::<Result<_>>()
    }
    .map_err(|e| {
        let then = "the same caql teams with --resume goes on from them";
        super::experiment_stopped(e, &a.out.join("runs"), then)
    })?;
    pb.finish_and_clear();
    let doc = summary(
        &ids,
        &partners,
        &a.seeds,
        &learners,
        &done,
        a,
        started.elapsed().as_secs_f64(),
    );
    caql::checkpoint::write_atomic(
        &a.out.join("teams.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    let md = table_md(&doc);
    caql::checkpoint::write_atomic(&a.out.join("teams.md"), md.as_bytes())?;
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print!("{md}");
    }
    Ok(())
}

/// Mean over seeds of each figure, the seeds' spread of the return, and each seed's own
/// figures, so that a claim can be checked seed by seed.
fn over_seeds(by_seed: &[(u64, &EvalStats)]) -> serde_json::Value {
    let stats: Vec<&EvalStats> = by_seed.iter().map(|&(_, s)| s).collect();
    let n = stats.len() as f64;
    let mean = |f: &dyn Fn(&EvalStats) -> f64| stats.iter().map(|s| f(s)).sum::<f64>() / n;
    let ret = mean(&|s| s.mean_return);
    let sd = (stats
        .iter()
        .map(|s| (s.mean_return - ret).powi(2))
        .sum::<f64>()
        / (n - 1.0).max(1.0))
    .sqrt();
    serde_json::json!({
        "seeds": stats.len(),
        "return": ret,
        "return_sd_over_seeds": sd,
        "success": mean(&|s| s.success),
        "coordination": mean(&|s| s.coordination),
        "collisions_per_trial": mean(&|s| s.collisions_per_trial),
        "conflict_steps": mean(&|s| s.conflict_steps),
        "trials_per_seed": stats[0].trials,
        "per_seed": by_seed.iter().map(|(seed, s)| serde_json::json!({
            "seed": seed,
            "return": s.mean_return,
            "success": s.success,
            "coordination": s.coordination,
            "collisions_per_trial": s.collisions_per_trial,
        })).collect::<Vec<_>>(),
    })
}

fn summary(
    ids: &[&'static Scenario],
    partners: &[Rule],
    seeds: &[u64],
    learners: &[Learner],
    done: &[Judged],
    a: &TeamsArgs,
    wall: f64,
) -> serde_json::Value {
    let own_of = |sc: &str, rules: &[Rule]| -> Vec<(u64, &EvalStats)> {
        learners
            .iter()
            .zip(done)
            .filter(|(l, _)| l.sc.id == sc && l.rules == rules)
            .map(|(l, d)| (l.seed, &d.own))
            .collect()
    };
    let on_caql_of = |sc: &str, team: &str| -> Vec<(u64, &EvalStats)> {
        learners
            .iter()
            .zip(done)
            .filter(|(l, _)| l.sc.id == sc)
            .flat_map(|(l, d)| {
                d.on_theta
                    .iter()
                    .filter(|(t, _)| t == team)
                    .map(|(_, s)| (l.seed, s))
            })
            .collect()
    };
    let mut maps = Vec::new();
    for sc in ids {
        let mut rows = Vec::new();
        for &x in partners {
            let (xx, cx) = (vec![x, x], vec![Rule::Caql, x]);
            rows.push(serde_json::json!({
                "partner": x.name(),
                "learnt": {
                    "caql+caql": over_seeds(&own_of(sc.id, &[Rule::Caql, Rule::Caql])),
                    "x+x": over_seeds(&own_of(sc.id, &xx)),
                    "caql+x": over_seeds(&own_of(sc.id, &cx)),
                },
                "on_caql_theta": {
                    "x+x": over_seeds(&on_caql_of(sc.id, &Team::Rules(xx).name())),
                    "caql+x": over_seeds(&on_caql_of(sc.id, &Team::Rules(cx).name())),
                },
            }));
        }
        maps.push(serde_json::json!({"id": sc.id, "label": sc.label, "rows": rows}));
    }
    serde_json::json!({
        "quick": a.quick, "set": a.set, "seeds": seeds, "wall_s": wall,
        "threads": rayon::current_num_threads(), "scenarios": maps,
    })
}

fn cell(v: &serde_json::Value) -> String {
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    format!(
        "{:.3} ± {:.3} ({:.1}%, coord {:.1}%, {:.2} coll.)",
        f("return"),
        f("return_sd_over_seeds"),
        100.0 * f("success"),
        100.0 * f("coordination"),
        f("collisions_per_trial")
    )
}

fn table_md(doc: &serde_json::Value) -> String {
    let mut s = String::new();
    let seeds: Vec<String> = doc["seeds"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|v| v.to_string())
        .collect();
    let _ = writeln!(
        s,
        "Mean discounted return ± its spread over seeds {} (success, coordination, collisions per \
         trial). {} run, wall time {:.0} s on {} threads{}.\n",
        seeds.join(", "),
        if doc["quick"].as_bool() == Some(true) {
            "Quick"
        } else {
            "Full"
        },
        doc["wall_s"].as_f64().unwrap_or(0.0),
        doc["threads"],
        match doc["set"].as_array() {
            Some(v) if !v.is_empty() => format!(
                ", --set {}",
                v.iter()
                    .filter_map(|x| x.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            _ => String::new(),
        }
    );
    for m in doc["scenarios"].as_array().into_iter().flatten() {
        let _ = writeln!(s, "### {}\n", m["label"].as_str().unwrap_or("?"));
        let _ = writeln!(
            s,
            "| X | CAQL+CAQL | X+X, learnt | CAQL+X, learnt | X+X on CAQL's theta | CAQL+X on CAQL's theta |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|");
        for r in m["rows"].as_array().into_iter().flatten() {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                r["partner"].as_str().unwrap_or("?"),
                cell(&r["learnt"]["caql+caql"]),
                cell(&r["learnt"]["x+x"]),
                cell(&r["learnt"]["caql+x"]),
                cell(&r["on_caql_theta"]["x+x"]),
                cell(&r["on_caql_theta"]["caql+x"]),
            );
        }
        let _ = writeln!(s);
        if seeds.len() > 1 {
            per_seed_md(&mut s, m, &seeds);
        }
    }
    s
}

/// One map's returns (and success) seed by seed: a row per team and way of judging.
fn per_seed_md(s: &mut String, m: &serde_json::Value, seeds: &[String]) {
    let _ = writeln!(
        s,
        "{} per seed: return (success)\n\n| team | {} |\n|---|{}",
        m["label"].as_str().unwrap_or("?"),
        seeds
            .iter()
            .map(|x| format!("seed {x}"))
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(seeds.len())
    );
    let row = |s: &mut String, name: &str, v: &serde_json::Value| {
        let cells: Vec<String> = v["per_seed"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|c| {
                let f = |k: &str| c[k].as_f64().unwrap_or(f64::NAN);
                format!("{:.3} ({:.1}%)", f("return"), 100.0 * f("success"))
            })
            .collect();
        let _ = writeln!(s, "| {name} | {} |", cells.join(" | "));
    };
    let rows = m["rows"].as_array().map_or(&[][..], Vec::as_slice);
    if let Some(first) = rows.first() {
        row(s, "CAQL+CAQL", &first["learnt"]["caql+caql"]);
    }
    for r in rows {
        let x = r["partner"].as_str().unwrap_or("?");
        row(s, &format!("{x}+{x}, learnt"), &r["learnt"]["x+x"]);
        row(s, &format!("CAQL+{x}, learnt"), &r["learnt"]["caql+x"]);
        row(
            s,
            &format!("{x}+{x} on CAQL's theta"),
            &r["on_caql_theta"]["x+x"],
        );
        row(
            s,
            &format!("CAQL+{x} on CAQL's theta"),
            &r["on_caql_theta"]["caql+x"],
        );
    }
    let _ = writeln!(s);
}
