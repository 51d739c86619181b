//! `caql reproduce`: every scenario x every method with the paper's protocol, Table I (ours
//! beside the paper's) and Figure 3 (total reward during learning, CAQL and No-Coord).

use super::plot::{Series, draw_both};
use super::resume::train_or_resume;
use super::{Session, bar_forced, device, eval_stats, game_of};
use anyhow::Result;
use caql::backend::device::Device;
use caql::config::Method;
use caql::error::Error;
use caql::scenario;
use indicatif::ProgressBar;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

/// The quick run's size: small enough for a few minutes on 2 cores.
const QUICK: [&str; 3] = [
    "learn.transitions=40000",
    "eval.trials=100",
    "eval.horizon=100",
];

struct Done {
    stats: caql::learn::eval::EvalStats,
    /// CAQL's run only: No-Coord's and Central's rules on CAQL's own theta and D_t, which
    /// separate what ABAP's coordination is worth from what learning produced.
    same_theta: Vec<(Method, caql::learn::eval::EvalStats)>,
    transitions: u64,
    train_s: f64,
    curve: Vec<caql::checkpoint::state::CurveRow>,
}

pub fn reproduce(
    cli: &Session,
    quick: bool,
    out: &Path,
    only: &[String],
    extra: &[String],
    resume: bool,
) -> Result<()> {
    // Every config must parse before anything starts.
    let ids: Vec<String> = if only.is_empty() {
        scenario::SCENARIOS
            .iter()
            .map(|s| s.id.to_string())
            .collect()
    } else {
        caql::experiment::once("--scenarios", only)?;
        for id in only {
            if scenario::find(id).is_none() {
                return Err(
                    Error::invalid("--scenarios", format!("unknown scenario '{id}'")).into(),
                );
            }
        }
        // Table I's order, whatever the order given.
        scenario::all()
            .filter(|s| only.iter().any(|o| o == s.id))
            .map(|s| s.id.to_string())
            .collect()
    };
    let mut set: Vec<String> = if quick {
        QUICK.iter().map(|s| s.to_string()).collect()
    } else {
        Vec::new()
    };
    set.extend(extra.iter().cloned());
    let jobs = caql::experiment::plan(&ids, &Method::ALL, None, &set)?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let started = std::time::Instant::now();
    // On the CPU the jobs run side by side, one per worker thread: each job's own parallel
    // loops are too fine-grained to keep the cores busy. Results do not depend on the order.
    let side_by_side = matches!(device(cli)?, Device::Cpu);
    let pb = if side_by_side {
        cli.hide_bars();
        bar_forced(cli, jobs.len() as u64, "reproduce")
    } else {
        ProgressBar::hidden()
    };
    // A bar hides itself off a terminal, and its println with it.
    let say = |line: String| {
        if pb.is_hidden() {
            eprintln!("{line}");
        } else {
            pb.println(line);
        }
    };
    let run = |job: &caql::experiment::Job| -> Result<Done> {
        let (sc, method, cfg) = (job.scenario, job.method, &job.cfg);
        let game = game_of(cfg)?;
        let t0 = std::time::Instant::now();
        let run_dir = out.join("runs").join(job.name());
        let (trained, read_back) = train_or_resume(cli, cfg, &run_dir, resume)?;
        // A resumed run's seconds are those of its last part.
        let train_s = read_back.unwrap_or_else(|| t0.elapsed().as_secs_f64());
        let stats = eval_stats(
            cli,
            cfg,
            &game,
            &method.into(),
            &trained.theta,
            &trained.history,
            trained.transitions,
        )?;
        let mut same_theta = Vec::new();
        if method == Method::Caql {
            for rule in caql::learn::eval::SAME_THETA_RULES {
                let st = eval_stats(
                    cli,
                    cfg,
                    &game,
                    &rule.into(),
                    &trained.theta,
                    &trained.history,
                    trained.transitions,
                )?;
                same_theta.push((rule, st));
            }
        }
        if !cli.quiet && !cli.json {
            say(format!(
                "{:<9} {:<9} return {:>7.3} ± {:>6.3}  success {:>6.2}%  coordination {:>5.1}%  ({:.0}s learning, {:.0}s total)",
                sc.label,
                method.name(),
                stats.mean_return,
                stats.std_return,
                100.0 * stats.success,
                100.0 * stats.coordination,
                train_s,
                t0.elapsed().as_secs_f64()
            ));
        }
        pb.inc(1);
        Ok(Done {
            stats,
            same_theta,
            transitions: trained.transitions,
            train_s,
            curve: trained.curve,
        })
    };
    let done: Vec<Done> = if side_by_side {
        jobs.par_iter()
            .with_max_len(1)
            .map(run)
            .collect::<Result<_>>()
    } else {
        jobs.iter().map(run).collect::<Result<_>>()
    }
    .map_err(|e| {
        let then = "the same caql reproduce with --resume goes on from them";
        super::experiment_stopped(e, &out.join("runs"), then)
    })?;
    pb.finish_and_clear();
    let mut rows = Vec::new();
    for (group, results) in jobs
        .chunks(Method::ALL.len())
        .zip(done.chunks(Method::ALL.len()))
    {
        let sc = group[0].scenario;
        let mut table = serde_json::Map::new();
        let mut series = Vec::new();
        for (job, d) in group.iter().zip(results) {
            let mut cell = serde_json::json!({"stats": d.stats, "transitions": d.transitions, "train_s": d.train_s});
            if !d.same_theta.is_empty() {
                let rules: serde_json::Map<_, _> = d
                    .same_theta
                    .iter()
                    .map(|(m, st)| (m.name().to_string(), serde_json::json!(st)))
                    .collect();
                cell["rules_on_this_theta"] = rules.into();
            }
            table.insert(job.method.name().into(), cell);
            if matches!(job.method, Method::Caql | Method::NoCoord) {
                series.push(Series::single(job.method.name(), &d.curve));
            }
        }
        draw_both(
            &out.join(format!("fig3-{}", sc.id)),
            &format!("{}: total reward during learning", sc.label),
            &series,
        )?;
        rows.push(serde_json::json!({"id": sc.id, "label": sc.label, "results": table, "paper": {"caql": {"return": sc.paper.0.0, "success": sc.paper.0.1}, "no-coord": {"return": sc.paper.1.0, "success": sc.paper.1.1}}}));
    }
    let wall = started.elapsed().as_secs_f64();
    let doc = serde_json::json!({"quick": quick, "wall_s": wall, "threads": rayon::current_num_threads(), "side_by_side": side_by_side, "set": extra, "scenarios": rows});
    caql::checkpoint::write_atomic(
        &out.join("table1.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    let md = table_md(&doc);
    caql::checkpoint::write_atomic(&out.join("table1.md"), md.as_bytes())?;
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print!("{md}");
    }
    Ok(())
}

/// "return ± std (success %)" of one `EvalStats` as JSON.
fn stats_cell(st: &serde_json::Value) -> String {
    let get = |k: &str| st[k].as_f64().unwrap_or(f64::NAN);
    caql::experiment::cell(get("mean_return"), get("std_return"), get("success"))
}

fn table_md(doc: &serde_json::Value) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Mean discounted return ± std (success %). Paper's figures in the last two columns."
    );
    let set: Vec<&str> = doc["set"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|v| v.as_str())
        .collect();
    let _ = writeln!(
        s,
        "{} run{}, wall time {:.0} s on {} threads.\n",
        if doc["quick"].as_bool() == Some(true) {
            "Quick"
        } else {
            "Full"
        },
        if set.is_empty() {
            String::new()
        } else {
            format!(" with --set {}", set.join(", "))
        },
        doc["wall_s"].as_f64().unwrap_or(0.0),
        doc["threads"]
    );
    let _ = writeln!(
        s,
        "| Env. | CAQL | No-Coord | Greedy | Central | QMDP | paper CAQL | paper No-Coord |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for r in doc["scenarios"].as_array().into_iter().flatten() {
        let cell = |m: &str| stats_cell(&r["results"][m]["stats"]);
        let paper = |m: &str| {
            format!(
                "{:.3} ({:.2}%)",
                r["paper"][m]["return"].as_f64().unwrap_or(f64::NAN),
                r["paper"][m]["success"].as_f64().unwrap_or(f64::NAN)
            )
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            r["label"].as_str().unwrap_or("?"),
            cell("caql"),
            cell("no-coord"),
            cell("greedy"),
            cell("central"),
            cell("qmdp"),
            paper("caql"),
            paper("no-coord")
        );
    }
    let _ = writeln!(
        s,
        "\nEach rule on CAQL's own theta, history and D_t (the columns above each learnt their own):\n"
    );
    let _ = writeln!(
        s,
        "| Env. | ABAP (CAQL) | No-Coord's rule | Central's rule | ABAP - No-Coord's rule |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for r in doc["scenarios"].as_array().into_iter().flatten() {
        let caql = &r["results"]["caql"];
        let rules = &caql["rules_on_this_theta"];
        let gap = caql["stats"]["mean_return"].as_f64().unwrap_or(f64::NAN)
            - rules["no-coord"]["mean_return"]
                .as_f64()
                .unwrap_or(f64::NAN);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:+.3} |",
            r["label"].as_str().unwrap_or("?"),
            stats_cell(&caql["stats"]),
            stats_cell(&rules["no-coord"]),
            stats_cell(&rules["central"]),
            gap
        );
    }
    s
}
