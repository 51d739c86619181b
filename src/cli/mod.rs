//! The `caql` command line. Flags become validated settings before any work; errors from a
//! person's input come back as `caql::error::Error` and leave with exit status 2.

mod args;
mod bench;
mod eval;
mod import;
mod interrupt;
mod output;
mod plot;
mod quality;
mod render;
mod report;
mod reproduce;
mod resume;
mod scenarios;
mod search;
mod session;
mod show;
mod simulate;
mod step_rates;
mod sweep;
mod teams;
mod trace;
mod train;

use anyhow::Result;
use caql::backend::device::Device;
use caql::config::{Config, Method, Rule};
use caql::error::Error;
use caql::model::team::{Sensing, SensingKind, TeamGame};
use caql::scenario;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use args::Cli;
use args::Cmd;
use eval::eval_run;
pub(crate) use eval::eval_stats;
use import::import_cmd;
use scenarios::scenarios;
use session::Session;
use simulate::simulate;
pub(crate) use train::{
    Interrupted, experiment_stopped, resumable, resumable_overrides, train_run,
};

/// Runs the command; `Err` carries the message and the exit code.
pub fn run(args: Cli) -> std::result::Result<(), (String, i32)> {
    interrupt::end_on_signals();
    let cli = Session::new(args);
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

fn dispatch(cli: &Session) -> Result<()> {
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
            rules,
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
                    if rules.is_some() {
                        return Err(Usage(
                            "--resume keeps the run's own team; drop --rules".into(),
                        )
                        .into());
                    }
                    caql::runs::stopped_run(r)?;
                    let cfg = Config::load(Some(&r.join("config.toml")), set)?;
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
            let mut cfg = load_with_rules(&config, set, rules.as_deref())?;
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
                    cfg.team().name(),
                    cfg.learn.seed
                ))
            });
            caql::runs::claim_run_folder(&dir, *force)?;
            train_run(cli, &cfg, &dir, false, false)?;
            Ok(())
        }
        Cmd::Eval {
            run,
            set,
            method,
            rules,
        } => eval_run(
            cli,
            run,
            set,
            method.map(|m| Method::parse(m.name()).expect("every method argument is a method")),
            rules.as_deref(),
        ),
        Cmd::Reproduce {
            quick,
            out,
            scenarios,
            set,
            resume,
        } => {
            let default = if *quick { "results/quick" } else { "results" };
            let out = out.clone().unwrap_or_else(|| default.into());
            reproduce::reproduce(cli, *quick, &out, scenarios, set, *resume)
        }
        Cmd::Teams {
            scenarios,
            partners,
            seeds,
            quick,
            set,
            out,
            resume,
        } => teams::teams(
            cli,
            &teams::TeamsArgs {
                scenarios: scenarios.clone(),
                partners: partners.clone(),
                seeds: seeds.clone(),
                quick: *quick,
                set: set.clone(),
                out: out.clone(),
                resume: *resume,
            },
        ),
        Cmd::Sweep {
            scenarios,
            methods,
            seeds,
            jobs,
            set,
            out,
            slurm,
            resume,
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
                resume: *resume,
            },
        ),
        Cmd::Report { runs, out } => {
            if runs.is_empty() {
                return Err(Usage("give at least one run folder".into()).into());
            }
            report::report(cli, runs, out.as_deref())
        }
        Cmd::Trace {
            run,
            trials,
            from,
            failed,
            succeeded,
            stalled,
            method,
            rules,
            set,
            out,
        } => trace::trace(
            cli,
            &trace::TraceArgs {
                run,
                trials: *trials,
                from: *from,
                keep: match (failed, succeeded, stalled) {
                    (true, _, _) => caql::trace::Keep::Failed,
                    (_, true, _) => caql::trace::Keep::Succeeded,
                    (_, _, true) => caql::trace::Keep::Stalled,
                    _ => caql::trace::Keep::All,
                },
                method: method.map(|m| Method::parse(m.name()).expect("a method")),
                rules: rules.as_deref(),
                set,
                out,
            },
        ),
        Cmd::Render {
            trace,
            trial,
            steps,
            out,
        } => render::render(cli, trace, *trial, steps.as_deref(), out),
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
            at,
            out,
            quality,
            quality_every,
            quality_budget,
            quality_trials,
            quality_seeds,
            history,
            set,
        } => bench::bench(
            cli,
            &bench::BenchArgs {
                scenarios: scenarios.clone(),
                envs: envs.clone(),
                seconds: *seconds,
                at: *at,
                out: out.clone(),
                quality: quality.map(|share| quality::QualityArgs {
                    share,
                    every: *quality_every,
                    budget: *quality_budget,
                    trials: *quality_trials,
                    seeds: quality_seeds.clone(),
                }),
                history: history.clone(),
                sets: set.clone(),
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

pub(crate) fn bar(cli: &Session, len: u64, what: &str) -> ProgressBar {
    if cli.bars_hidden() {
        return ProgressBar::hidden();
    }
    bar_forced(cli, len, what)
}

/// A bar even while `hide_bars` is set (the one bar over side-by-side jobs).
pub(crate) fn bar_forced(cli: &Session, len: u64, what: &str) -> ProgressBar {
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

/// The commit this binary was built from (`-dirty` with uncommitted changes; `unknown`
/// without git), as `build.rs` found it.
pub(crate) fn git_revision() -> String {
    env!("CAQL_GIT_REVISION").to_string()
}

/// The backend device, opened on first use; says which one when it is not plain CPU.
pub(crate) fn device(cli: &Session) -> Result<&Device> {
    if let Some(d) = cli.device.get() {
        return Ok(d);
    }
    let d = Device::open(cli.backend.choice())?;
    if !cli.quiet && !cli.json {
        eprintln!("backend: {}", d.describe());
    }
    Ok(cli.device.get_or_init(|| d))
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

/// Loads a config with `--rules a,b` as `team.rules`; a bad rule or a list of the wrong length
/// is named as `--rules`.
pub(crate) fn load_with_rules(path: &Path, set: &[String], rules: Option<&str>) -> Result<Config> {
    let Some(list) = rules else {
        return Ok(Config::load(Some(path), set)?);
    };
    let mut names = Vec::new();
    for r in list.split(',').map(str::trim) {
        if Rule::parse(r).is_none() {
            return Err(Error::invalid(
                "--rules",
                format!(
                    "unknown rule '{}' (known: {})",
                    caql::error::clip_quoted(r),
                    Rule::known()
                ),
            )
            .into());
        }
        names.push(format!("\"{r}\""));
    }
    let mut all = set.to_vec();
    all.push(format!("team.rules=[{}]", names.join(", ")));
    Config::load(Some(path), &all).map_err(|e| match e {
        Error::Invalid { origin, msg } if origin == "--set team.rules" => {
            Error::invalid("--rules", msg).into()
        }
        other => other.into(),
    })
}
