//! `caql sweep`: seeds x scenarios x methods as separate run folders, run here in parallel
//! or written as a Slurm job array, then tabled by `caql report` (`super::report`).

use super::resume::Stand;
use super::{Session, Usage, bar, interrupt};
use anyhow::Result;
use caql::config::Method;
use caql::error::Error;
use caql::scenario;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

pub struct SweepArgs {
    pub scenarios: Vec<String>,
    pub methods: Vec<String>,
    pub seeds: Vec<u64>,
    pub jobs: Option<usize>,
    pub set: Vec<String>,
    pub out: PathBuf,
    pub slurm: bool,
    pub resume: bool,
}

/// One run: its folder and the command lines that make it: train, then eval (for a CAQL run
/// also No-Coord's and Central's rules on its theta, the paper's comparison).
struct Job {
    dir: PathBuf,
    commands: Vec<Vec<String>>,
}

fn shell_quote(s: &str) -> String {
    if s.chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_./=,:".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

pub fn sweep(cli: &Session, a: &SweepArgs) -> Result<()> {
    for s in &a.scenarios {
        if scenario::find(s).is_none() {
            return Err(Error::invalid("--scenarios", format!("unknown scenario '{s}'")).into());
        }
    }
    for m in &a.methods {
        if Method::parse(m).is_none() {
            return Err(Error::invalid("--methods", format!("unknown method '{m}'")).into());
        }
    }
    if a.seeds.is_empty() || a.scenarios.is_empty() || a.methods.is_empty() {
        return Err(Usage("give at least one scenario, method and seed".into()).into());
    }
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    if let Some(j) = a.jobs
        && (j == 0 || j > 4 * cores)
    {
        return Err(Error::invalid(
            "--jobs",
            format!("must be 1..={} (4 per core), not {j}", 4 * cores),
        )
        .into());
    }
    // Every run's config must parse before anything starts.
    let methods: Vec<Method> = a.methods.iter().filter_map(|m| Method::parse(m)).collect();
    let plan = caql::experiment::plan(&a.scenarios, &methods, Some(&a.seeds), &a.set)?;
    let configs = a.out.join("configs");
    std::fs::create_dir_all(&configs).map_err(|e| Error::io(&configs, e))?;
    let exe = std::env::current_exe()?.display().to_string();
    let mut jobs = Vec::new();
    let mut written: Vec<&str> = Vec::new();
    for job in &plan {
        let sc = job.scenario;
        if !written.contains(&sc.id) {
            caql::checkpoint::write_atomic(
                &configs.join(format!("{}.toml", sc.id)),
                sc.config.as_bytes(),
            )?;
            written.push(sc.id);
        }
    }
    for job in &plan {
        let path = configs.join(format!("{}.toml", job.scenario.id));
        let dir = a.out.join(job.name());
        let state = if a.resume {
            super::resume::state_of(&dir, &job.cfg)?
        } else {
            Stand::Fresh
        };
        let mut train = vec![
            exe.clone(),
            "--quiet".into(),
            "--backend".into(),
            cli.backend.name().into(),
        ];
        let mut eval = train.clone();
        eval.extend(["eval".into(), dir.display().to_string()]);
        let mut commands = Vec::new();
        match &state {
            Stand::Fresh => {
                train.extend(["train".into(), path.display().to_string()]);
                for kv in &job.overrides {
                    train.extend(["--set".into(), kv.clone()]);
                }
                // The sweep owns its folder: a fresh run replaces what was there.
                train.extend(["-o".into(), dir.display().to_string(), "--force".into()]);
                commands.push(train);
            }
            Stand::Stopped(set) => {
                train.extend(["train".into(), "--resume".into(), dir.display().to_string()]);
                for kv in set {
                    train.extend(["--set".into(), kv.clone()]);
                }
                commands.push(train);
            }
            Stand::Finished => {}
        }
        let mut evals = vec![(eval.clone(), "eval.json".to_string())];
        if job.method == Method::Caql {
            for rule in caql::learn::eval::SAME_THETA_RULES {
                let mut e = eval.clone();
                e.extend(["--method".into(), rule.name().into()]);
                evals.push((e, format!("eval-{}.json", rule.name())));
            }
        }
        for (e, written) in evals {
            // A finished run keeps the evaluations it has: they were made on its own config.
            if !(matches!(state, Stand::Finished) && dir.join(&written).exists()) {
                commands.push(e);
            }
        }
        jobs.push(Job { dir, commands });
    }
    let total = jobs.len();
    let finished = jobs.iter().filter(|j| j.commands.is_empty()).count();
    jobs.retain(|j| !j.commands.is_empty());
    let dirs: Vec<PathBuf> = plan.iter().map(|j| a.out.join(j.name())).collect();
    if jobs.is_empty() {
        if !cli.quiet {
            println!("all {total} runs in {} are finished", a.out.display());
        }
        return super::report::report(cli, &dirs, Some(&a.out.join("table1")));
    }
    if a.resume && finished > 0 && !cli.quiet {
        println!("{finished} of {total} runs are finished and kept");
    }
    if a.slurm {
        let line = |v: &[String]| {
            v.iter()
                .map(|s| shell_quote(s))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let mut s = String::new();
        let _ = writeln!(s, "#!/usr/bin/env bash");
        let _ = writeln!(s, "#SBATCH --job-name=caql-sweep");
        let _ = writeln!(s, "#SBATCH --array=0-{}", jobs.len() - 1);
        let _ = writeln!(s, "#SBATCH --cpus-per-task=2");
        let _ = writeln!(s, "#SBATCH --output={}/slurm-%A_%a.out", a.out.display());
        let _ = writeln!(s, "set -euo pipefail\nRUNS=(");
        for j in &jobs {
            let _ = writeln!(
                s,
                "  {}",
                shell_quote(
                    &j.commands
                        .iter()
                        .map(|c| line(c))
                        .collect::<Vec<_>>()
                        .join(" && ")
                )
            );
        }
        let _ = writeln!(s, ")\neval \"${{RUNS[$SLURM_ARRAY_TASK_ID]}}\"");
        let path = a.out.join("sweep.sbatch");
        caql::checkpoint::write_atomic(&path, s.as_bytes())?;
        println!(
            "wrote {} ({} array tasks); submit with: sbatch {}",
            path.display(),
            jobs.len(),
            path.display()
        );
        return Ok(());
    }
    // One single-threaded run per core: a run's own parallel loops are too fine-grained to
    // keep two cores busy, and results do not depend on the number of threads.
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let parallel = a.jobs.unwrap_or(cores).min(jobs.len());
    let threads = (cores / parallel).max(1).to_string();
    // A signal stops the sweep: no new run starts, and the running ones hear it once.
    interrupt::watch();
    let pb = bar(cli, jobs.len() as u64, "sweep");
    let next = std::sync::atomic::AtomicUsize::new(0);
    let ended = std::sync::Mutex::new(Vec::new());
    let one = |j: &Job| -> Ended {
        for cmd in &j.commands {
            match run_child(cmd, &threads, &j.dir) {
                Ended::Done => {}
                other => return other,
            }
        }
        Ended::Done
    };
    std::thread::scope(|scope| {
        for _ in 0..parallel {
            scope.spawn(|| {
                while !interrupt::requested()
                    && let Some(j) =
                        jobs.get(next.fetch_add(1, std::sync::atomic::Ordering::SeqCst))
                {
                    let e = one(j);
                    ended.lock().expect("sweep worker").push(e);
                    pb.inc(1);
                }
            });
        }
    });
    let ended = ended.into_inner().expect("sweep worker");
    pb.finish_and_clear();
    let count = |f: fn(&Ended) -> bool| ended.iter().filter(|e| f(e)).count();
    if interrupt::requested() {
        return Err(super::Interrupted(format!(
            "interrupted: {} of {} runs finished, {} stopped part-way, {} failed, {} not started; no report written; go on with the same sweep and --resume",
            count(|e| matches!(e, Ended::Done)),
            jobs.len(),
            count(|e| matches!(e, Ended::Stopped)),
            count(|e| matches!(e, Ended::Failed(_))),
            jobs.len() - ended.len()
        ))
        .into());
    }
    let failed: Vec<&str> = ended
        .iter()
        .filter_map(|e| match e {
            Ended::Failed(msg) => Some(msg.as_str()),
            _ => None,
        })
        .collect();
    if !failed.is_empty() {
        return Err(super::Failed(format!(
            "{} of {} runs failed: {}",
            failed.len(),
            jobs.len(),
            failed.join("; ")
        ))
        .into());
    }
    if !cli.quiet {
        println!(
            "{} runs in {}; table: caql report {}/*-s*",
            total,
            a.out.display(),
            a.out.display()
        );
    }
    super::report::report(cli, &dirs, Some(&a.out.join("table1")))
}

/// How a run's command ended.
enum Ended {
    Done,
    /// Its error output, after the run's folder.
    Failed(String),
    /// Stopped by the signal the sweep passed on.
    Stopped,
}

/// Runs one of a job's commands as a child process in its own process group, so that a
/// Ctrl-C at the terminal reaches the sweep alone, which passes the first signal on once:
/// the trainer then writes its checkpoint and stops (a second signal would end it at once,
/// with none). A child whose sweep dies, even by SIGKILL, is sent SIGTERM, so no trainer
/// outlives its sweep.
fn run_child(cmd: &[String], threads: &str, dir: &Path) -> Ended {
    use std::io::Read;
    use std::os::unix::process::CommandExt;
    let mut c = Command::new(&cmd[0]);
    c.args(["--threads", threads])
        .args(&cmd[1..])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .env(interrupt::SWEEP_PARENT, std::process::id().to_string())
        .process_group(0);
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: between fork and exec the closure calls only async-signal-safe functions.
    unsafe {
        c.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The sweep may have died before the request took hold.
            if libc::getppid() != parent {
                libc::_exit(143);
            }
            Ok(())
        });
    }
    let mut child = match c.spawn() {
        Ok(child) => child,
        Err(e) => return Ended::Failed(format!("{}: {e}", dir.display())),
    };
    let stderr = child.stderr.take();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(mut s) = stderr {
            let _ = s.read_to_string(&mut text);
        }
        text
    });
    let mut passed_on = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break Ok(status),
            Ok(None) => {}
            Err(e) => break Err(e),
        }
        if !passed_on && let Some(sig) = interrupt::received() {
            // SAFETY: a plain kill(2) of our own child, which has not been reaped.
            unsafe { libc::kill(child.id() as libc::pid_t, sig) };
            passed_on = true;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let text = reader.join().unwrap_or_default();
    match status {
        Ok(s) if s.success() => Ended::Done,
        _ if passed_on => Ended::Stopped,
        Ok(_) => Ended::Failed(format!("{}: {}", dir.display(), text.trim())),
        Err(e) => Ended::Failed(format!("{}: {e}", dir.display())),
    }
}
