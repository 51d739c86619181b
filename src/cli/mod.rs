//! The `caql` command line. Flags become validated settings before any work; errors from a
//! person's input come back as `caql::error::Error` and leave with exit status 2.

mod bench;
mod interrupt;
mod plot;
mod quality;
mod reproduce;
mod show;
mod sweep;

use anyhow::{Context, Result, bail};
use caql::backend::Backend;
use caql::backend::device::{BackendChoice, Device};
use caql::belief::exact;
use caql::checkpoint;
use caql::config::{Config, Method};
use caql::error::Error;
use caql::learn::eval::EvalStats;
use caql::learn::train;
use caql::model::navigation::ACTION_NAMES;
use caql::model::team::{Sensing, SensingKind, TeamGame, belief_bytes};
use caql::model::{import, navigation, pomdp::Pomdp};
use caql::rng::Stream;
use caql::scenario;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "caql",
    version,
    about = "Coordinated approximate Q-learning for robot teams under partial observability"
)]
pub struct Cli {
    /// No progress bars or step-by-step output.
    #[arg(long, global = true)]
    quiet: bool,
    /// Print a machine-readable JSON summary.
    #[arg(long, global = true)]
    json: bool,
    /// Worker threads (default: all cores; at most 4 per core). Results do not depend on it.
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// Where beliefs and theta live: `auto` takes a hardware GPU adapter when one exists
    /// (and says which), else the CPU; `gpu` takes any adapter, software ones included.
    #[arg(long, global = true, default_value = "auto", value_parser = ["auto", "gpu", "cpu"])]
    backend: String,
    #[arg(skip)]
    device: std::sync::OnceLock<Device>,
    /// Set while jobs run side by side, whose own bars would overwrite each other.
    #[arg(skip)]
    bars_hidden: std::sync::atomic::AtomicBool,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// List the scenarios with their sizes.
    Scenarios,
    /// Draw a scenario's map with each robot's start and goal.
    Show { scenario: String },
    /// Run a random team and print reward, collisions and the belief step by step.
    Simulate {
        scenario: String,
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 2)]
        robots: usize,
        #[arg(long, value_parser = ["camera", "onboard"], default_value = "camera")]
        sensing: String,
    },
    /// Turn a Cassandra navigation `.POMDP` file into a caql map, or check it against one.
    Import {
        file: PathBuf,
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Regenerate the model from the imported map and report the largest difference.
        #[arg(long)]
        verify: bool,
    },
    /// Learn from a config and write a run folder (checkpoints on the way and on Ctrl-C).
    Train {
        /// The config (not with --resume, which reads the run folder's own).
        config: Option<PathBuf>,
        /// Go on from the run folder's checkpoint, ending as an uninterrupted run would.
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Override a config key, e.g. --set learn.seed=3 (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Run folder (default: runs/<scenario>-<method>-s<seed>).
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Replace a finished or interrupted run in the run folder.
        #[arg(long)]
        force: bool,
    },
    /// Evaluate a run folder (its params.bin) or any checkpoint file with the paper's protocol.
    Eval {
        /// A run folder, or a params.bin or checkpoint.bin file.
        run: PathBuf,
        /// Override a config key of the evaluation, e.g. --set eval.trials=500 (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Choose joint actions by another method's rule on the same theta and history
        /// (e.g. central: what CAQL's theta is worth with coordination for free).
        #[arg(long, value_parser = ["caql", "no-coord", "greedy", "central", "qmdp"])]
        method: Option<String>,
    },
    /// Table I and Figure 3: every scenario x every method.
    Reproduce {
        /// A small run that finishes in minutes on 2 cores.
        #[arg(long)]
        quick: bool,
        #[arg(short, long, default_value = "results")]
        out: PathBuf,
        /// Only these scenario ids (default: all six).
        #[arg(long, value_delimiter = ',')]
        scenarios: Vec<String>,
        /// Override a config key in every run, after `--quick`'s sizes (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
    },
    /// Learning curves of runs (mean and band over seeds of each scenario and method).
    Plot {
        runs: Vec<PathBuf>,
        /// Output path without extension: writes .png and .svg.
        #[arg(short, long, default_value = "curves")]
        out: PathBuf,
    },
    /// Seeds x scenarios x methods: here in parallel, or as a Slurm job array (--slurm).
    Sweep {
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "isr,mit,pentagon,cit,suny,cmu"
        )]
        /// Scenario ids, comma-separated.
        scenarios: Vec<String>,
        /// Methods, comma-separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "caql,no-coord,greedy,central,qmdp"
        )]
        methods: Vec<String>,
        /// Seeds, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        seeds: Vec<u64>,
        /// Runs at once on this machine (default: one per core, each on one thread).
        #[arg(long)]
        jobs: Option<usize>,
        /// Override a config key in every run (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// The folder that receives one run folder per job.
        #[arg(short, long, default_value = "runs/sweep")]
        out: PathBuf,
        /// Write `<out>/sweep.sbatch` (one array task per run) instead of running.
        #[arg(long)]
        slurm: bool,
    },
    /// Table I from run folders: mean ± std over seeds per scenario and method.
    Report {
        runs: Vec<PathBuf>,
        /// Also write the table as Markdown and JSON next to this path.
        #[arg(short, long)]
        out: Option<PathBuf>,
    },
    /// Env-steps per second per backend, scenario and number of environments.
    Bench {
        #[arg(long, value_delimiter = ',', default_value = "mit")]
        scenarios: Vec<String>,
        #[arg(long, value_delimiter = ',', default_value = "1,16,256,4096")]
        envs: Vec<usize>,
        /// Measured time per figure.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Also write the results as JSON here.
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Instead: seconds of training until CAQL's return reaches this share of QMDP's
        /// (e.g. 0.95), evaluated every --quality-every transitions.
        #[arg(long)]
        quality: Option<f64>,
        /// Transitions between the evaluations of --quality.
        #[arg(long, default_value_t = 50_000)]
        quality_every: u64,
        /// Transitions at most for --quality.
        #[arg(long, default_value_t = 2_000_000)]
        quality_budget: u64,
        /// Trials per evaluation of --quality.
        #[arg(long, default_value_t = 500)]
        quality_trials: usize,
    },
}

/// Runs the command; `Err` carries the message and the exit code.
pub fn run(cli: Cli) -> std::result::Result<(), (String, i32)> {
    if let Some(n) = cli.threads {
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        if n == 0 || n > 4 * cores {
            return Err((
                format!("--threads must be 1..={} (4 per core), not {n}", 4 * cores),
                2,
            ));
        }
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global();
    }
    dispatch(&cli).map_err(|e| {
        let code = if let Some(Error::Diverged { .. }) = e.downcast_ref::<Error>() {
            3
        } else if let Some(Error::Device(_)) = e.downcast_ref::<Error>() {
            4
        } else if e.downcast_ref::<Error>().is_some() || e.downcast_ref::<Usage>().is_some() {
            2
        } else if e.downcast_ref::<Interrupted>().is_some() {
            interrupt::exit_status()
        } else {
            1
        };
        let msg = e
            .chain()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(": ");
        (msg, code)
    })
}

/// A mistake in how the command was called (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Usage(pub(crate) String);

/// A check that ran and failed (exit status 1).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Failed(pub(crate) String);

fn dispatch(cli: &Cli) -> Result<()> {
    match &cli.cmd {
        Cmd::Scenarios => scenarios(cli),
        Cmd::Show { scenario } => {
            let map = scenario::load_map(scenario)?;
            print!("{}", show::draw(&map)?);
            Ok(())
        }
        Cmd::Simulate {
            scenario,
            steps,
            seed,
            robots,
            sensing,
        } => simulate(cli, scenario, *steps, *seed, *robots, sensing),
        Cmd::Import {
            file,
            output,
            verify,
        } => import_cmd(cli, file, output.as_deref(), *verify),
        Cmd::Train {
            config,
            resume,
            set,
            out,
            force,
        } => {
            let config = match (config, resume) {
                (Some(c), None) => c.clone(),
                (None, Some(r)) => {
                    if out.is_some() {
                        return Err(Usage(
                            "--resume continues in its own folder; drop --out".into(),
                        )
                        .into());
                    }
                    resumable_overrides(set)?;
                    let cfg = Config::load(Some(&r.join("config.toml")), set)?;
                    if !set.is_empty() {
                        checkpoint::write_atomic(&r.join("config.toml"), cfg.to_toml().as_bytes())?;
                    }
                    train_run(cli, &cfg, r, false, true)?;
                    return Ok(());
                }
                (Some(_), Some(_)) => {
                    return Err(Usage("give a config or --resume <run>, not both".into()).into());
                }
                (None, None) => {
                    return Err(Usage("give a config, or --resume <run>".into()).into());
                }
            };
            let mut cfg = Config::load(Some(&config), set)?;
            // A map given by path is stored resolved, so the run folder works from anywhere.
            let map = Path::new(&cfg.game.scenario);
            if scenario::find(&cfg.game.scenario).is_none() && map.is_file() {
                let full = map.canonicalize().map_err(|e| Error::io(map, e))?;
                cfg.game.scenario = full.display().to_string();
            }
            let dir = out.clone().unwrap_or_else(|| {
                PathBuf::from(format!(
                    "runs/{}-{}-s{}",
                    cfg.game.scenario,
                    cfg.learn.method.name(),
                    cfg.learn.seed
                ))
            });
            claim_run_folder(&dir, *force)?;
            train_run(cli, &cfg, &dir, false, false)?;
            Ok(())
        }
        Cmd::Eval { run, set, method } => eval_run(cli, run, set, method.as_deref()),
        Cmd::Reproduce {
            quick,
            out,
            scenarios,
            set,
        } => reproduce::reproduce(cli, *quick, out, scenarios, set),
        Cmd::Sweep {
            scenarios,
            methods,
            seeds,
            jobs,
            set,
            out,
            slurm,
        } => sweep::sweep(
            cli,
            &sweep::SweepArgs {
                scenarios: scenarios.clone(),
                methods: methods.clone(),
                seeds: seeds.clone(),
                jobs: *jobs,
                set: set.clone(),
                out: out.clone(),
                slurm: *slurm,
            },
        ),
        Cmd::Report { runs, out } => {
            if runs.is_empty() {
                return Err(Usage("give at least one run folder".into()).into());
            }
            sweep::report(cli, runs, out.as_deref())
        }
        Cmd::Plot { runs, out } => {
            if runs.is_empty() {
                return Err(Usage("give at least one run folder".into()).into());
            }
            plot::plot(cli, runs, out)
        }
        Cmd::Bench {
            scenarios,
            envs,
            seconds,
            out,
            quality,
            quality_every,
            quality_budget,
            quality_trials,
        } => bench::bench(
            cli,
            &bench::BenchArgs {
                scenarios: scenarios.clone(),
                envs: envs.clone(),
                seconds: *seconds,
                out: out.clone(),
                quality: quality.map(|share| quality::QualityArgs {
                    share,
                    every: *quality_every,
                    budget: *quality_budget,
                    trials: *quality_trials,
                }),
            },
        ),
    }
}

pub(crate) fn game_of(cfg: &Config) -> Result<Arc<TeamGame>> {
    let map = scenario::load_map(&cfg.game.scenario)?;
    let from_file = scenario::find(&cfg.game.scenario).is_none();
    let sensing = match cfg.game.sensing {
        SensingKind::Camera => Sensing::Camera {
            p_cell: cfg.game.p_cell,
            p_dir: cfg.game.p_dir,
        },
        SensingKind::Onboard => Sensing::Onboard,
    };
    let game = TeamGame::new(
        map,
        cfg.game.robots,
        sensing,
        cfg.game.gamma,
        cfg.memory_limit_bytes as u128,
    )
    .map_err(|e| match e {
        // Name the map file as well as the key.
        Error::Invalid { origin, msg } if from_file && origin == "game.robots" => {
            Error::invalid(format!("{}: {origin}", cfg.game.scenario), msg)
        }
        other => other,
    })?;
    Ok(Arc::new(game))
}

pub(crate) fn bar(cli: &Cli, len: u64, what: &str) -> ProgressBar {
    if cli.bars_hidden.load(std::sync::atomic::Ordering::Relaxed) {
        return ProgressBar::hidden();
    }
    bar_forced(cli, len, what)
}

/// A bar even while `hide_bars` is set (the one bar over side-by-side jobs).
pub(crate) fn bar_forced(cli: &Cli, len: u64, what: &str) -> ProgressBar {
    if cli.quiet || cli.json {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>18} [{bar:30}] {human_pos}/{human_len} {per_sec} eta {eta}",
        )
        .unwrap()
        .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

impl Cli {
    pub(crate) fn hide_bars(&self) {
        self.bars_hidden
            .store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

fn scenarios(cli: &Cli) -> Result<()> {
    let mut rows = Vec::new();
    if !cli.json {
        println!(
            "{:<9} {:<9} {:>5} {:>7} {:>12} {:>7} {:>12} {:>12}",
            "id", "name", "cells", "states", "joint states", "actions", "belief", "theta"
        );
    }
    for s in &scenario::SCENARIOS {
        let map = scenario::load_map(s.id)?;
        let game = TeamGame::new(
            map,
            2,
            Sensing::Camera {
                p_cell: 0.8,
                p_dir: 0.9,
            },
            0.95,
            u128::MAX,
        )?;
        let belief = belief_bytes(game.joint_states);
        let theta = (game.joint_states * game.joint_actions * 4) as u128;
        if cli.json {
            rows.push(serde_json::json!({"id": s.id, "label": s.label, "cells": game.map.cells, "robot_states": game.s1, "joint_states": game.valid_joint_states(), "joint_state_indices": game.joint_states, "joint_actions": game.joint_actions, "belief_bytes": belief, "theta_bytes": theta}));
        } else {
            println!(
                "{:<9} {:<9} {:>5} {:>7} {:>12} {:>7} {:>12} {:>12}",
                s.id,
                s.label,
                game.map.cells,
                game.s1,
                game.valid_joint_states(),
                game.joint_actions,
                human(belief),
                human(theta)
            );
        }
    }
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "(2 robots, camera sensing; belief: one environment's dense f32 belief; theta: the parameter table in f32)"
        );
    }
    Ok(())
}

fn human(b: u128) -> String {
    let b = b as f64;
    if b >= 1e9 {
        format!("{:.2} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.2} MB", b / 1e6)
    } else {
        format!("{:.1} kB", b / 1e3)
    }
}

fn simulate(
    cli: &Cli,
    name: &str,
    steps: usize,
    seed: u64,
    robots: usize,
    sensing: &str,
) -> Result<()> {
    let map = scenario::load_map(name)?;
    let sensing = if sensing == "onboard" {
        Sensing::Onboard
    } else {
        Sensing::Camera {
            p_cell: 0.8,
            p_dir: 0.9,
        }
    };
    let game = Arc::new(TeamGame::new(map, robots, sensing, 0.95, 8 << 30)?);
    let mut backend = caql::backend::cpu::CpuBackend::new(game.clone(), 1);
    let mut env = Stream::for_env(seed, 0);
    let mut pick = Stream::for_agent(seed, 0, 0);
    let mut x = game.start_state();
    let (mut total, mut collisions, mut right) = (0.0, 0, 0);
    if !cli.quiet && !cli.json {
        println!(
            "{:>5} {:<28} {:>7} {:>9} {:>8} {:>10}",
            "step", "joint action", "reward", "collided", "entropy", "mode=true"
        );
    }
    for step in 1..=steps {
        let u = pick.below(game.joint_actions);
        let (y, r, collided, goal) = game.step(x, u, &mut env);
        total += r;
        collisions += collided as usize;
        let t = game.decode(y);
        let obs: Vec<u32> = (0..game.robots)
            .map(|i| game.observe_robot(t[i], &mut env) as u32)
            .collect();
        if goal {
            backend.reset(&[0]);
            x = game.start_state();
        } else {
            backend.filter(&[u as u32], &obs, &[false], None);
            x = y;
        }
        let b = backend.belief(0);
        let entropy = exact::entropy(b.iter().map(|e| e.1));
        let mode = b
            .iter()
            .fold((usize::MAX, -1.0), |m, e| if e.1 > m.1 { *e } else { m })
            .0;
        right += (mode == x) as usize;
        if !cli.quiet && !cli.json {
            let names: Vec<&str> = (0..game.robots)
                .map(|i| ACTION_NAMES[game.action_of(u, i)])
                .collect();
            println!(
                "{step:>5} {:<28} {r:>7.1} {:>9} {entropy:>8.3} {:>10}",
                names.join(","),
                collided,
                if mode == x { "yes" } else { "no" }
            );
        }
    }
    if cli.json {
        println!(
            "{}",
            serde_json::json!({"steps": steps, "total_reward": total, "collisions": collisions, "mode_right": right})
        );
    } else if !cli.quiet {
        println!(
            "total reward {total}, collisions {collisions}, most likely joint state right on {right} of {steps} steps"
        );
    }
    Ok(())
}

fn import_cmd(cli: &Cli, file: &Path, output: Option<&Path>, verify: bool) -> Result<()> {
    let p = Pomdp::read(file)?;
    let mut map = import::import(&p).map_err(|m| Error::invalid(file.display().to_string(), m))?;
    map.name = file
        .file_stem()
        .map_or("imported".into(), |s| s.to_string_lossy().to_uppercase());
    if verify {
        let g = navigation::file_model(&map);
        let (dt, dobs) = navigation::max_difference(&p, &g).expect("same shape by construction");
        if cli.json {
            println!(
                "{}",
                serde_json::json!({"file": file, "cells": map.cells, "max_t_difference": dt, "max_o_difference": dobs})
            );
        } else {
            println!(
                "{}: {} cells, {} links; largest difference T {dt:.3e}, O {dobs:.3e}",
                file.display(),
                map.cells,
                map.links.len()
            );
        }
        if dt > 1e-9 || dobs > 1e-9 {
            bail!(Failed(format!(
                "{}: the regenerated model differs from the file by more than 1e-9",
                file.display()
            )));
        }
    }
    if let Some(out) = output {
        let text = map.to_text(&format!("Imported by `caql import` from {}.\nThe robots are defaults (the file's start to its goal, and back): edit them so that their shortest paths share cells.", file.display()));
        checkpoint::write_atomic(out, text.as_bytes())?;
        if !cli.quiet && !cli.json {
            println!("wrote {} ({} cells)", out.display(), map.cells);
        }
    } else if !verify {
        bail!(Usage(
            "give -o <map> to write the map, or --verify to check the file".into()
        ));
    }
    Ok(())
}

pub(crate) fn git_revision() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// What a run folder holds besides its config.
const RUN_FILES: [&str; 5] = [
    "params.bin",
    "run.json",
    "curve.csv",
    "curve.jsonl",
    "checkpoint.bin",
];

/// A new run may go into `dir` when it holds no run; with `force`, the old run's files are
/// removed first, so the folder never pairs a new config with old results.
fn claim_run_folder(dir: &Path, force: bool) -> Result<()> {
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
        bail!(Usage(format!(
            "{}: holds a run ({}); {hint}",
            dir.display(),
            held.join(", ")
        )));
    }
    for f in held.iter().chain(&["config.toml"]) {
        let p = dir.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    Ok(())
}

/// The overrides a resumed run can honour: those that change nothing its checkpoint holds.
fn resumable_overrides(set: &[String]) -> Result<()> {
    for o in set {
        let key = o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim();
        let ok = matches!(
            key,
            "learn.transitions" | "learn.checkpoint_every" | "memory_limit_bytes"
        ) || key.starts_with("eval.");
        if !ok {
            bail!(Usage(format!(
                "--set {key}: a resumed run keeps the settings its checkpoint was made with; only \
                 learn.transitions, learn.checkpoint_every, eval.* and memory_limit_bytes can change"
            )));
        }
    }
    Ok(())
}

/// Training stopped by Ctrl-C after a checkpoint (exit status 130).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Interrupted(String);

/// Trains and writes the run folder: config.toml and run.json first, checkpoint.bin every
/// `learn.checkpoint_every` transitions and on Ctrl-C, then curve.csv, curve.jsonl and
/// params.bin. With `resume`, goes on from the folder's checkpoint.bin. With `silent`, no
/// summary line (a caller reports instead).
pub(crate) fn train_run(
    cli: &Cli,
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
        write_run(cfg, &game, &trained, dir, started.elapsed().as_secs_f64())?;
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
            || header.method != cfg.learn.method.name()
        {
            return Err(Error::invalid(
                ck_path.display().to_string(),
                "was written for another game or method than the run's config",
            )
            .into());
        }
        train::Trainer::resume(cfg, &game, device, &theta, visits.as_deref(), history, snap)
            .map_err(|e| match e {
                // Keep the type (exit status 2) and name the file once.
                Error::Invalid { msg, .. } => Error::invalid(ck_path.display().to_string(), msg),
                other => other,
            })?
    } else {
        let w = |name: &str, bytes: &[u8]| checkpoint::write_atomic(&dir.join(name), bytes);
        w("config.toml", cfg.to_toml().as_bytes())?;
        train::Trainer::new(cfg, &game, device)?
    };
    let pb = bar(
        cli,
        cfg.learn.transitions,
        &format!("train {}", cfg.learn.method.name()),
    );
    let total = cfg.learn.transitions;
    let every = cfg.learn.checkpoint_every;
    let stop = interrupt::requested;
    while trainer.t() < total {
        let next = if every == 0 {
            total
        } else {
            (trainer.t() / every + 1) * every
        };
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
            let header = header_of(cfg, &game, &trainer.history, trainer.t(), Some(snap));
            checkpoint::write_atomic(
                &ck_path,
                &checkpoint::encode(&header, &theta, visits.as_deref(), &trainer.history),
            )?;
            write_curve(dir, &trainer.curve)?;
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
    write_run(cfg, &game, &trained, dir, wall)?;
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
            cfg.learn.method.name(),
            game.map.name,
            trained.transitions,
            last.map_or(0.0, |r| r.total_reward),
            last.map_or(0, |r| r.successes),
            dir.display()
        );
    }
    Ok(trained)
}

fn header_of(
    cfg: &Config,
    game: &TeamGame,
    history: &caql::abap::history::History,
    transitions: u64,
    resume: Option<caql::checkpoint::state::Snapshot>,
) -> checkpoint::Header {
    checkpoint::Header {
        scenario: cfg.game.scenario.clone(),
        method: cfg.learn.method.name().into(),
        joint_states: game.joint_states,
        joint_actions: game.joint_actions,
        transitions,
        history_capacity: history.capacity(),
        metric: history.metric(),
        plays: history.len(),
        resume,
        visits: false,
    }
}

fn write_curve(dir: &Path, curve: &[caql::checkpoint::state::CurveRow]) -> Result<()> {
    let mut csv = csv::Writer::from_writer(Vec::new());
    let mut jsonl = String::new();
    for r in curve {
        csv.serialize(r)?;
        jsonl.push_str(&serde_json::to_string(r)?);
        jsonl.push('\n');
    }
    checkpoint::write_atomic(&dir.join("curve.csv"), &csv.into_inner().context("csv")?)?;
    checkpoint::write_atomic(&dir.join("curve.jsonl"), jsonl.as_bytes())?;
    Ok(())
}

fn write_run(
    cfg: &Config,
    game: &TeamGame,
    trained: &train::Trained,
    dir: &Path,
    wall: f64,
) -> Result<()> {
    let w = |name: &str, bytes: &[u8]| checkpoint::write_atomic(&dir.join(name), bytes);
    w("config.toml", cfg.to_toml().as_bytes())?;
    let meta = serde_json::json!({
        "scenario": cfg.game.scenario, "map": game.map.name, "method": cfg.learn.method.name(), "seed": cfg.learn.seed,
        "git_revision": git_revision(), "transitions": trained.transitions, "wall_s": wall, "caql_version": env!("CARGO_PKG_VERSION"),
    });
    w("run.json", serde_json::to_string_pretty(&meta)?.as_bytes())?;
    write_curve(dir, &trained.curve)?;
    let header = header_of(cfg, game, &trained.history, trained.transitions, None);
    w(
        "params.bin",
        &checkpoint::encode(&header, &trained.theta, None, &trained.history),
    )?;
    Ok(())
}

pub(crate) fn eval_stats(
    cli: &Cli,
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

/// The backend device, opened on first use; says which one when it is not plain CPU.
pub(crate) fn device(cli: &Cli) -> Result<&Device> {
    if let Some(d) = cli.device.get() {
        return Ok(d);
    }
    let choice = BackendChoice::parse(&cli.backend).expect("clap checked it");
    let d = Device::open(choice)?;
    if !cli.quiet && !cli.json {
        eprintln!("backend: {}", d.describe());
    }
    Ok(cli.device.get_or_init(|| d))
}

fn eval_run(cli: &Cli, run: &Path, set: &[String], rule: Option<&str>) -> Result<()> {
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

/// This process's peak resident memory so far: the kernel's high-water mark of this program's
/// memory (`VmHWM`), which, unlike `getrusage`, does not carry over a parent's peak across exec.
pub(crate) fn peak_memory_bytes() -> u64 {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return 0;
    };
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// Help and version print as clap writes them; a usage mistake is one line, exit status 2.
pub fn usage_exit(e: clap::Error) -> ! {
    use clap::error::ErrorKind;
    if matches!(
        e.kind(),
        ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        e.exit();
    }
    let text = e.render().to_string();
    let first = text
        .lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("bad arguments")
        .trim_start_matches("error: ");
    // clap lists missing arguments on the lines after the first.
    let more: Vec<&str> = text
        .lines()
        .skip(1)
        .map(str::trim)
        .take_while(|l| !l.is_empty())
        .collect();
    let detail = if first.ends_with(':') && !more.is_empty() {
        format!(" {}", more.join(", "))
    } else {
        String::new()
    };
    eprintln!("caql: {first}{detail} (see --help)");
    std::process::exit(2);
}
