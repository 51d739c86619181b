//! Checkpoints: an interrupted and resumed run ends bit-identical to an uninterrupted one, and
//! a process killed while writing one leaves the previous one loadable.
use super::*;
use caql::checkpoint::state::CurveRow;
use caql::config::{AlphaBy, Method};
use caql::learn::train::{self, Trainer};
use std::process::Command;

fn learning_columns(c: &[CurveRow]) -> Vec<(u64, u64, u64, u64, u64)> {
    c.iter()
        .map(|r| {
            (
                r.transitions,
                r.total_reward.to_bits(),
                r.successes,
                r.collisions,
                r.coordination.to_bits(),
            )
        })
        .collect()
}

#[test]
fn a_resumed_run_ends_bit_identical() {
    let g = game(2, CAMERA);
    // The last case resets so many environments a step that the CPU update shares the counts
    // of the entries only initial beliefs reach, and the checkpoints land while it does.
    // The initial belief's own row goes through the checkpoint with theta and the counts.
    for (method, alpha_by, envs, row) in [
        (Method::Caql, AlphaBy::Visits, 5, false),
        (Method::Caql, AlphaBy::Transitions, 5, false),
        (Method::NoCoord, AlphaBy::Visits, 5, false),
        (Method::Caql, AlphaBy::Visits, 200, false),
        (Method::Caql, AlphaBy::Visits, 200, true),
        // More environments than half the history: a spread of them enters each step.
        (Method::Caql, AlphaBy::Visits, 300, false),
    ] {
        let mut c = Config::default();
        c.learn.method = method;
        c.learn.alpha_by = alpha_by;
        c.learn.initial_row = row;
        c.learn.transitions = 3000;
        c.learn.envs = envs;
        if envs > 5 {
            c.learn.episode_limit = 2;
        }
        c.learn.log_every = 250;
        c.learn.theta0 = 1.0;
        c.abap.history = 400;
        let whole = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
        for stop_at in [5, 1205, 2995] {
            let mut first = Trainer::new(&c, &g, &Device::Cpu).unwrap();
            first.run(stop_at, &mut |_, _| {}, &|| false).unwrap();
            let (theta, visits, snap) = first.snapshot();
            assert_eq!(visits.is_some(), alpha_by == AlphaBy::Visits);
            let header = header_of(&first, &g, method.name(), snap);
            let bytes =
                caql::checkpoint::encode(&header, &theta, visits.as_deref(), &first.history);
            drop(first);
            let saved = caql::checkpoint::decode(&bytes, Path::new("checkpoint.bin")).unwrap();
            if alpha_by == AlphaBy::Visits {
                // Without the counts the run could not go on as it was: refused, not guessed.
                let e = resume(&c, &g, &saved, None)
                    .err()
                    .expect("no counts, no resume")
                    .to_string();
                assert!(e.contains("learn.alpha_by"), "{e}");
            }
            if row {
                // A run started with the row goes on with it, or not at all.
                let mut without = c.clone();
                without.learn.initial_row = false;
                let e = resume(&without, &g, &saved, saved.visits.as_deref())
                    .err()
                    .expect("a row the config does not expect")
                    .to_string();
                assert!(e.contains("learn.initial_row"), "{e}");
            }
            let mut second = resume(&c, &g, &saved, saved.visits.as_deref()).unwrap();
            second
                .run(c.learn.transitions, &mut |_, _| {}, &|| false)
                .unwrap();
            let resumed = second.finish().unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&resumed.theta),
                bits(&whole.theta),
                "{method:?} stopped at {stop_at}: theta"
            );
            assert_eq!(
                learning_columns(&resumed.curve),
                learning_columns(&whole.curve),
                "{method:?} stopped at {stop_at}: curve"
            );
            assert!(
                resumed.history.in_order().eq(whole.history.in_order()),
                "{method:?} stopped at {stop_at}: history"
            );
        }
    }
}

/// A run whose history grew to two steps (`abap.large_steps = "grow"`, the rule before
/// "sample") resumes as it began under a config of today's default: the capacity comes from the
/// checkpoint, and the capacity decides which plays enter.
#[test]
fn a_run_of_the_old_history_rule_resumes_under_it() {
    use caql::config::LargeSteps;
    let g = game(2, CAMERA);
    let mut c = Config::default();
    c.learn.transitions = 3000;
    c.learn.envs = 300;
    c.learn.episode_limit = 2;
    c.learn.log_every = 600;
    c.abap.history = 400;
    c.abap.large_steps = LargeSteps::Grow;
    let whole = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    assert_eq!(whole.history.capacity(), 600);
    let mut first = Trainer::new(&c, &g, &Device::Cpu).unwrap();
    first.run(1200, &mut |_, _| {}, &|| false).unwrap();
    let (theta, visits, snap) = first.snapshot();
    let header = header_of(&first, &g, "caql", snap);
    let bytes = caql::checkpoint::encode(&header, &theta, visits.as_deref(), &first.history);
    let saved = caql::checkpoint::decode(&bytes, Path::new("checkpoint.bin")).unwrap();
    let mut today = c.clone();
    today.abap.large_steps = LargeSteps::Sample;
    let mut second = resume(&today, &g, &saved, saved.visits.as_deref()).unwrap();
    second
        .run(c.learn.transitions, &mut |_, _| {}, &|| false)
        .unwrap();
    let resumed = second.finish().unwrap();
    assert_eq!(resumed.history.capacity(), 600);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&resumed.theta), bits(&whole.theta));
    assert!(resumed.history.in_order().eq(whole.history.in_order()));
    // Started under today's rule, the same run keeps 400 plays and learns otherwise.
    let sampled = train::train(&today, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    assert_eq!(sampled.history.capacity(), 400);
    assert_ne!(bits(&sampled.theta), bits(&whole.theta));
}

/// The header of a mid-run checkpoint of `tr` on the small map.
fn header_of(
    tr: &Trainer,
    g: &caql::model::team::TeamGame,
    method: &str,
    snap: caql::checkpoint::state::Snapshot,
) -> caql::checkpoint::Header {
    caql::checkpoint::Header {
        scenario: "small".into(),
        method: method.into(),
        joint_states: g.joint_states,
        joint_actions: g.joint_actions,
        transitions: tr.t(),
        history_capacity: tr.history.capacity(),
        metric: tr.history.metric(),
        plays: tr.history.len(),
        resume: Some(snap),
        visits: false,
        initial_row: false,
    }
}

/// `Trainer::resume` from a decoded checkpoint, with `cfg` and the counts `visits`.
fn resume<'a>(
    cfg: &'a Config,
    g: &std::sync::Arc<caql::model::team::TeamGame>,
    saved: &caql::checkpoint::Saved,
    visits: Option<&[f32]>,
) -> caql::error::Result<Trainer<'a>> {
    Trainer::resume(
        cfg,
        g,
        &Device::Cpu,
        &saved.theta,
        visits,
        saved.history.clone(),
        saved.header.resume.clone().unwrap(),
    )
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("caql-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn caql_cmd() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_caql"));
    c.args(["--quiet", "--backend", "cpu", "--threads", "2"]);
    c
}

fn wait_for(path: &Path, child: &mut std::process::Child) {
    let t = std::time::Instant::now();
    while !path.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "training ended before its first checkpoint"
        );
        assert!(t.elapsed().as_secs() < 120, "no checkpoint after 120 s");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Starts `cmd` (its error output kept), waits until every file of `ready` exists and then
/// `settle` more, sends it `signal` through the shell's own kill (no procps needed), and
/// returns its output.
fn stop_when(
    cmd: &mut Command,
    ready: &[PathBuf],
    settle: std::time::Duration,
    signal: &str,
) -> std::process::Output {
    let mut child = cmd.stderr(std::process::Stdio::piped()).spawn().unwrap();
    for f in ready {
        wait_for(f, &mut child);
    }
    std::thread::sleep(settle);
    let ok = Command::new("sh")
        .args(["-c", &format!("kill -{signal} {}", child.id())])
        .status()
        .unwrap();
    assert!(ok.success());
    child.wait_with_output().unwrap()
}

/// Table I without its timings: the figures must not depend on how the jobs were spread.
fn table_without_times(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !matches!(k.as_str(), "wall_s" | "train_s" | "threads"));
            m.values_mut().for_each(table_without_times);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(table_without_times),
        _ => {}
    }
}

#[test]
fn reproduce_side_by_side_matches_one_job_at_a_time() {
    let dir = scratch("repro");
    let mut tables = Vec::new();
    for threads in ["1", "2"] {
        let out = dir.join(threads);
        let st = Command::new(env!("CARGO_BIN_EXE_caql"))
            .args(["--quiet", "--backend", "cpu", "--threads", threads])
            .args(["reproduce", "--scenarios", "isr,mit", "--set"])
            .args(["learn.transitions=4000", "--set", "eval.trials=40"])
            .args(["--set", "eval.horizon=60", "--set", "abap.history=500"])
            .arg("-o")
            .arg(&out)
            .output()
            .unwrap();
        assert_ran(&st);
        let text = std::fs::read_to_string(out.join("table1.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["scenarios"].as_array().unwrap().len(), 2);
        assert!(out.join("fig3-mit.svg").exists());
        table_without_times(&mut v);
        tables.push(v);
    }
    assert_eq!(tables[0], tables[1], "1 thread vs 2 threads");
    let o = caql_cmd()
        .args(["reproduce", "--set", "learn.method=\"central\"", "-o"])
        .arg(dir.join("bad"))
        .output()
        .unwrap();
    let (code, err) = (o.status.code(), String::from_utf8_lossy(&o.stderr));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("learn.method"), "{err}");
    assert!(!dir.join("bad").exists(), "nothing written on bad input");
}

/// A quick reproduce without `-o` writes under results/quick, never over the full-size tables
/// in results/ (the README's first command runs it in the repository).
#[test]
fn a_quick_reproduce_leaves_the_full_tables_alone() {
    let dir = scratch("repro-quick");
    std::fs::create_dir_all(dir.join("results")).unwrap();
    std::fs::write(dir.join("results/table1.md"), "full size").unwrap();
    let st = Command::new(env!("CARGO_BIN_EXE_caql"))
        .current_dir(&dir)
        .args(["--quiet", "--backend", "cpu", "reproduce", "--quick"])
        .args(["--scenarios", "isr", "--set", "learn.transitions=2000"])
        .args(["--set", "eval.trials=8", "--set", "eval.horizon=40"])
        .output()
        .unwrap();
    assert_ran(&st);
    assert_eq!(
        std::fs::read_to_string(dir.join("results/table1.md")).unwrap(),
        "full size"
    );
    assert!(dir.join("results/quick/table1.json").exists());
}

#[test]
fn sweep_runs_every_seed_and_reports_them() {
    let dir = scratch("sweep");
    let o = caql_cmd()
        .args(["sweep", "--scenarios", "isr", "--methods", "caql,no-coord"])
        .args([
            "--seeds",
            "1,2,3",
            "--jobs",
            "2",
            "--set",
            "learn.transitions=2000",
        ])
        .args([
            "--set",
            "eval.trials=10",
            "--set",
            "eval.horizon=30",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for m in ["caql", "no-coord"] {
        for seed in 1..=3 {
            let run = dir.join(format!("isr-{m}-s{seed}"));
            assert!(run.join("eval.json").exists(), "{}", run.display());
            // The paper's comparison: the other rules on CAQL's own theta.
            let same_theta = run.join("eval-no-coord.json").exists();
            assert_eq!(same_theta, m == "caql", "{}", run.display());
        }
    }
    let table = std::fs::read_to_string(dir.join("table1.md")).unwrap();
    assert!(table.contains("ISR*"), "{table}");
    assert!(table.contains("central's rule on caql's theta"), "{table}");
    let json = |p: std::path::PathBuf| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let doc = json(dir.join("table1.json"));
    let gaps = &doc["rows"][0]["methods"]["caql - no-coord's rule on caql's theta, per seed"];
    assert_eq!(gaps.as_array().map(|g| g.len()), Some(3), "{doc}");
    for g in gaps.as_array().unwrap() {
        let run = dir.join(format!("isr-caql-s{}", g["seed"]));
        let ret = |f: &str| json(run.join(f))["stats"]["mean_return"].as_f64().unwrap();
        let want = ret("eval.json") - ret("eval-no-coord.json");
        assert!(
            (g["gap"].as_f64().unwrap() - want).abs() < 1e-12,
            "{g} vs {want}"
        );
    }
    let bad = caql_cmd()
        .args(["sweep", "--jobs", "0", "--out"])
        .arg(dir.join("bad"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

#[test]
fn ctrl_c_then_resume_matches_an_uninterrupted_run() {
    let dir = scratch("sigint");
    let set = [
        "--set",
        "learn.method=\"caql\"",
        "--set",
        "learn.transitions=40000",
        "--set",
        "learn.checkpoint_every=4000",
        "--set",
        "abap.history=2000",
    ];
    let whole = dir.join("whole");
    let st = caql_cmd()
        .args(["train", "configs/isr.toml"])
        .args(set)
        .arg("-o")
        .arg(&whole)
        .status()
        .unwrap();
    assert!(st.success());
    let cut = dir.join("cut");
    let out = stop_when(
        caql_cmd()
            .args(["train", "configs/isr.toml"])
            .args(set)
            .arg("-o")
            .arg(&cut),
        &[cut.join("checkpoint.bin")],
        std::time::Duration::ZERO,
        "INT",
    );
    let msg = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(130) {
        assert!(msg.contains("--resume"), "{msg}");
        let st = caql_cmd()
            .args(["train", "--resume"])
            .arg(&cut)
            .output()
            .unwrap();
        assert_ran(&st);
    } else {
        // The signal came after the last step: the run finished normally.
        assert!(out.status.success(), "{msg}");
    }
    let a = std::fs::read(whole.join("params.bin")).unwrap();
    let b = std::fs::read(cut.join("params.bin")).unwrap();
    assert!(a == b, "params.bin differs after resuming");
    let cols = |p: &Path| -> Vec<String> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                format!("{} {} {} {} {}", f[0], f[1], f[2], f[3], f[8])
            })
            .collect()
    };
    assert_eq!(cols(&whole.join("curve.csv")), cols(&cut.join("curve.csv")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_kill_during_a_checkpoint_write_leaves_the_previous_one() {
    let dir = scratch("kill");
    let run = dir.join("run");
    // A checkpoint of about 2 MB after every step: most kills land in or near a write.
    let mut loaded = 0;
    for delay_ms in [150u64, 230, 310, 470, 610] {
        let _ = std::fs::remove_dir_all(&run);
        let mut child = caql_cmd()
            .args([
                "train",
                "configs/isr.toml",
                "--set",
                "learn.method=\"no-coord\"",
                "--set",
                "learn.transitions=100000000",
                "--set",
                "learn.checkpoint_every=8",
            ])
            .arg("-o")
            .arg(&run)
            .spawn()
            .unwrap();
        wait_for(&run.join("checkpoint.bin"), &mut child);
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        child.kill().unwrap();
        child.wait().unwrap();
        let saved = caql::checkpoint::read(&run.join("checkpoint.bin"))
            .unwrap_or_else(|e| panic!("after a kill at {delay_ms} ms: {e}"));
        let h = &saved.header;
        assert_eq!(saved.theta.len(), h.joint_states * h.joint_actions);
        assert!(h.resume.is_some());
        assert!(
            h.visits,
            "the default step size counts visits, so the checkpoint holds them"
        );
        loaded += 1;
    }
    assert_eq!(loaded, 5);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Checkpoints whose checksum is valid but whose contents are not: each is refused with a
/// one-line message, not accepted and not a panic later.
#[test]
fn crafted_checkpoints_with_valid_checksums_are_refused() {
    let g = game(2, CAMERA);
    let mut c = Config::default();
    c.learn.transitions = 200;
    c.learn.envs = 3;
    c.abap.history = 100;
    let mut tr = Trainer::new(&c, &g, &Device::Cpu).unwrap();
    tr.run(120, &mut |_, _| {}, &|| false).unwrap();
    let (theta, visits, snap) = tr.snapshot();
    let header = header_of(&tr, &g, "caql", snap.clone());
    let decode =
        |h: &caql::checkpoint::Header, theta: &[f32], v: Option<&[f32]>, hist: &History| {
            let bytes = caql::checkpoint::encode(h, theta, v, hist);
            caql::checkpoint::decode(&bytes, Path::new("ck.bin")).map(|_| ())
        };
    decode(&header, &theta, visits.as_deref(), &tr.history).expect("the genuine one reads");
    // The filter keeps an entry whose weight underflowed to zero; such a belief is genuine.
    let mut zero_entry = header.clone();
    zero_entry.resume.as_mut().unwrap().beliefs[0] = caql::belief::sparse::SparseBelief {
        initial: false,
        idx: vec![2, 5],
        p: vec![1.0, 0.0],
    };
    decode(&zero_entry, &theta, visits.as_deref(), &tr.history)
        .expect("a belief with an underflowed entry reads");
    let mut negative = header.clone();
    negative.resume.as_mut().unwrap().beliefs[0] = caql::belief::sparse::SparseBelief {
        initial: false,
        idx: vec![2, 5],
        p: vec![1.5, -0.5],
    };
    assert!(
        decode(&negative, &theta, visits.as_deref(), &tr.history).is_err(),
        "a negative entry is refused"
    );
    let mut nan = theta.clone();
    nan[7] = f32::NAN;
    let mut neg = visits.clone().unwrap();
    neg[3] = -1.0;
    let mut empty = header.clone();
    empty.resume.as_mut().unwrap().beliefs[1] = caql::belief::sparse::SparseBelief {
        initial: false,
        idx: vec![],
        p: vec![],
    };
    let mut unsorted = header.clone();
    unsorted.resume.as_mut().unwrap().beliefs[0] = caql::belief::sparse::SparseBelief {
        initial: false,
        idx: vec![5, 2],
        p: vec![0.5, 0.5],
    };
    let mut absurd_t = header.clone();
    absurd_t.transitions = u64::MAX;
    // Over the most a history can index (`MAX_CAPACITY`): refused before any play is read.
    let mut huge_history = header.clone();
    huge_history.history_capacity = caql::abap::history::MAX_CAPACITY + 1;
    let mut far_state = header.clone();
    far_state.resume.as_mut().unwrap().states[0] = g.joint_states;
    let mut bad_key = tr.history.clone();
    let mut k = BeliefKey::from_pairs([(1, 0.5), (2, 0.5)]);
    k.idx[1] = 1;
    bad_key.push(Play {
        key: k,
        action: 0,
        time: 1,
    });
    let cases: Vec<(&str, caql::error::Result<()>)> = vec![
        (
            "NaN theta",
            decode(&header, &nan, visits.as_deref(), &tr.history),
        ),
        (
            "negative count",
            decode(&header, &theta, Some(&neg), &tr.history),
        ),
        (
            "empty belief",
            decode(&empty, &theta, visits.as_deref(), &tr.history),
        ),
        (
            "unsorted belief",
            decode(&unsorted, &theta, visits.as_deref(), &tr.history),
        ),
        (
            "absurd t",
            decode(&absurd_t, &theta, visits.as_deref(), &tr.history),
        ),
        (
            "history over the most",
            decode(&huge_history, &theta, visits.as_deref(), &tr.history),
        ),
        (
            "state out of range",
            decode(&far_state, &theta, visits.as_deref(), &tr.history),
        ),
        (
            "repeated key index",
            decode(
                &caql::checkpoint::Header {
                    plays: bad_key.len(),
                    ..header.clone()
                },
                &theta,
                visits.as_deref(),
                &bad_key,
            ),
        ),
    ];
    for (what, r) in cases {
        let msg = r.expect_err(what).to_string();
        assert!(
            msg.starts_with("ck.bin: ") && !msg.contains('\n'),
            "{what}: {msg}"
        );
    }
}

/// Ctrl-C in the first second, while the relaxed start is still being computed, still ends
/// in a checkpoint that `--resume` goes on from; so does a QMDP run, which learns nothing.
#[test]
fn an_early_ctrl_c_still_writes_a_checkpoint() {
    let dir = scratch("early");
    let cut = dir.join("cut");
    let out = stop_when(
        caql_cmd()
            .args(["train", "configs/cmu.toml", "-o"])
            .arg(&cut),
        &[],
        std::time::Duration::from_millis(300),
        "INT",
    );
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(cut.join("checkpoint.bin").exists() && cut.join("config.toml").exists());
    // The folder has no params.bin yet: eval says where the checkpoint is.
    let ev = caql_cmd().arg("eval").arg(&cut).output().unwrap();
    let err = String::from_utf8_lossy(&ev.stderr);
    assert_eq!(ev.status.code(), Some(2), "{err}");
    assert!(
        err.contains("interrupted") && err.contains("checkpoint.bin") && err.lines().count() == 1,
        "{err}"
    );
    let st = caql_cmd()
        .args(["train", "--resume"])
        .arg(&cut)
        .args(["--set", "learn.transitions=64"])
        .output()
        .unwrap();
    assert_ran(&st);
    assert!(cut.join("params.bin").exists() && !cut.join("checkpoint.bin").exists());
}

/// The processes whose command line names `dir`.
fn processes_naming(dir: &Path) -> Vec<u32> {
    let needle = dir.display().to_string();
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let pid: u32 = e.file_name().to_str()?.parse().ok()?;
            let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
            String::from_utf8_lossy(&cmd)
                .contains(&needle)
                .then_some(pid)
        })
        .collect()
}

/// A local sweep stopped by a signal passes it on once: each trainer writes its checkpoint
/// and stops, and the sweep says so in one line with 128 + the signal. Killed outright, its
/// trainers still stop with a checkpoint; none outlives it.
#[test]
fn a_stopped_sweep_leaves_checkpoints_and_no_trainer() {
    for (signal, code) in [("TERM", Some(143)), ("KILL", None)] {
        // A trainer watches for signals before it writes its config. The stopped run of the
        // TERM case must have logged a row (one step), which a resumed run keeps as it was: a
        // machine slow enough to stop it before its first step is given longer.
        for settle in [500, 2000, 8000] {
            let dir = scratch(&format!("sweep-{signal}"));
            let runs = [dir.join("isr-caql-s1"), dir.join("isr-no-coord-s1")];
            stop_the_sweep(&dir, &runs, settle, signal, code);
            let stopped_at = caql::checkpoint::read(&runs[0].join("checkpoint.bin"))
                .unwrap()
                .header
                .transitions;
            if code.is_some() && stopped_at == 0 && settle < 8000 {
                continue;
            }
            if code.is_some() {
                assert!(stopped_at > 0, "no step in 8 s");
                go_on_with_the_sweep(&dir, &runs);
            }
            let _ = std::fs::remove_dir_all(&dir);
            break;
        }
    }
}

/// Stops the sweep of `SWEEP` into `dir` with `signal`, `settle` ms after its trainers start,
/// and checks what it leaves: the exit status `code`, one line, no trainer, checkpoints.
fn stop_the_sweep(dir: &Path, runs: &[PathBuf], settle: u64, signal: &str, code: Option<i32>) {
    let out = stop_when(
        caql_cmd()
            .args(SWEEP)
            // No periodic checkpoint: one there comes from the stop.
            .args(["--set", "learn.transitions=100000000", "--out"])
            .arg(dir),
        &runs
            .iter()
            .map(|r| r.join("config.toml"))
            .collect::<Vec<_>>(),
        std::time::Duration::from_millis(settle),
        signal,
    );
    let msg = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), code, "{signal}: {msg}");
    if code.is_some() {
        assert_eq!(msg.trim().lines().count(), 1, "{msg}");
        assert!(
            msg.contains("interrupted: 0 of 2 runs finished, 2 stopped part-way, 0 failed"),
            "{msg}"
        );
    }
    let t = std::time::Instant::now();
    while !processes_naming(dir).is_empty() {
        assert!(
            t.elapsed().as_secs() < 60,
            "{signal}: trainers outlived the sweep"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    for r in runs {
        assert!(
            r.join("checkpoint.bin").exists(),
            "{signal}: {} has no checkpoint",
            r.display()
        );
        let st = caql_cmd()
            .args(["eval", "--set", "eval.trials=2"])
            .arg(r.join("checkpoint.bin"))
            .output()
            .unwrap();
        assert_ran(&st);
    }
}

/// The sweep of `a_stopped_sweep_leaves_checkpoints_and_no_trainer`, less its length.
const SWEEP: &[&str] = &[
    "sweep",
    "--scenarios",
    "isr",
    "--methods",
    "caql,no-coord",
    "--seeds",
    "1",
    "--jobs",
    "2",
    "--set",
    "learn.envs=64",
    "--set",
    "learn.checkpoint_every=50000000",
    "--set",
    "eval.trials=20",
    "--set",
    "learn.log_every=64",
];

/// `caql sweep --resume` on the stopped sweep in `dir`: the stopped runs go on from their
/// checkpoints to the new length and end as a run of that length from the start would; then
/// nothing is left to run; a sweep of another config is refused, naming the key.
fn go_on_with_the_sweep(dir: &Path, runs: &[PathBuf]) {
    let sweep = |extra: &[&str]| {
        caql_cmd()
            .args(SWEEP)
            .args(extra)
            .arg("--out")
            .arg(dir)
            .arg("--resume")
            .output()
            .unwrap()
    };
    // The rows logged before the stop, timings included, which a fresh start would not repeat.
    let curve = |d: &Path| std::fs::read_to_string(d.join("curve.csv")).unwrap();
    let before = curve(&runs[0]);
    assert!(
        before.lines().count() >= 2,
        "no rows before the stop: {before}"
    );
    assert_ran(&sweep(&["--set", "learn.transitions=100000"]));
    assert!(dir.join("table1.md").exists());
    assert!(
        curve(&runs[0]).starts_with(&before),
        "the stopped run was not resumed"
    );
    let whole = dir.join("whole");
    assert_ran(
        &caql_cmd()
            .args(["train", "configs/isr.toml"])
            .args(["--set", "learn.method=\"caql\"", "--set", "learn.seed=1"])
            .args(["--set", "learn.envs=64", "--set", "eval.trials=20"])
            .args(["--set", "learn.log_every=64"])
            .args(["--set", "learn.transitions=100000"])
            .arg("-o")
            .arg(&whole)
            .output()
            .unwrap(),
    );
    let params = |d: &Path| std::fs::read(d.join("params.bin")).unwrap();
    assert!(
        params(&runs[0]) == params(&whole),
        "the resumed run differs from a whole one"
    );
    for r in runs {
        for f in ["eval.json", "params.bin"] {
            assert!(r.join(f).exists(), "{}: no {f}", r.display());
        }
        assert!(!r.join("checkpoint.bin").exists());
    }
    let stamp = std::fs::metadata(runs[0].join("params.bin"))
        .unwrap()
        .modified()
        .unwrap();
    // Nothing left to run: the table again, the runs untouched (checked below).
    assert_ran(&sweep(&["--set", "learn.transitions=100000"]));
    let other = sweep(&["--set", "learn.transitions=100000", "--set", "abap.m=16"]);
    assert_eq!(other.status.code(), Some(2));
    let msg = String::from_utf8_lossy(&other.stderr);
    assert!(msg.contains("abap.m differs"), "{msg}");
    let longer = sweep(&["--set", "learn.transitions=200000"]);
    assert_eq!(longer.status.code(), Some(2));
    let modified = std::fs::metadata(runs[0].join("params.bin"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(stamp, modified, "a finished run was redone");
}

/// `caql reproduce` and `caql teams` stopped by a signal say so for the whole experiment, not
/// as one run's resume hint, and exit 130; `--resume` then goes on and gives the table of an
/// experiment never stopped, figure for figure (only the training seconds differ).
#[test]
fn a_stopped_experiment_goes_on_with_resume() {
    let dir = scratch("experiment-stop");
    let reproduce: &[&str] = &["reproduce", "--quick", "--scenarios", "isr", "-o"];
    let teams: &[&str] = &["teams", "--quick", "--scenarios", "isr", "-o"];
    stopped_then_resumed(&dir.join("r"), reproduce, "isr-caql", "table1.json");
    stopped_then_resumed(&dir.join("t"), teams, "isr-caql+caql-s1", "teams.json");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The experiment `args` (its out folder last) into `dir`, stopped once the run `first`
/// starts, then resumed, against one never stopped; `table` is its JSON table.
fn stopped_then_resumed(dir: &Path, args: &[&str], first: &str, table: &str) {
    let run = |out: &Path| {
        let mut c = caql_cmd();
        c.args(args).arg(out);
        c
    };
    let (cut, whole) = (dir.join("cut"), dir.join("whole"));
    let done = stop_when(
        &mut run(&cut),
        &[cut.join("runs").join(first).join("config.toml")],
        std::time::Duration::ZERO,
        "INT",
    );
    let msg = String::from_utf8_lossy(&done.stderr);
    if done.status.code() == Some(130) {
        assert_eq!(msg.trim().lines().count(), 1, "{msg}");
        assert!(msg.contains("with --resume goes on"), "{msg}");
        assert!(!msg.contains("go on with:"), "{msg}");
    } else {
        // Every run had ended before the signal.
        assert!(done.status.success(), "{msg}");
    }
    assert_ran(&run(&cut).arg("--resume").output().unwrap());
    assert_ran(&run(&whole).output().unwrap());
    // The table's figures, less the seconds.
    let figures = |d: &Path| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(table)).unwrap()).unwrap();
        strip_seconds(&mut v);
        v
    };
    assert_eq!(figures(&cut), figures(&whole), "{args:?}");
    // Nothing left to do: every run is read back, none trained again.
    let stamp = |d: &Path| {
        std::fs::metadata(d.join("runs").join(first).join("params.bin"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let before = stamp(&cut);
    assert_ran(&run(&cut).arg("--resume").output().unwrap());
    assert_eq!(
        stamp(&cut),
        before,
        "{args:?}: a finished run was trained again"
    );
    assert_eq!(figures(&cut), figures(&whole), "{args:?}");
}

/// Drops every key that holds seconds or a time from a table's JSON.
fn strip_seconds(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !(k.ends_with("_s") || k.contains("wall") || k.contains("seconds")));
            m.values_mut().for_each(strip_seconds);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_seconds),
        _ => {}
    }
}

/// A resume that cannot go on leaves the run folder as it was: a finished run and a run whose
/// checkpoint does not read are refused in one line, and their config.toml keeps the length
/// they were made with, though `--set learn.transitions` asked for another.
#[test]
fn a_refused_resume_leaves_the_folder_alone() {
    let dir = scratch("refused-resume");
    let run = dir.join("run");
    let out = caql_cmd()
        .args([
            "train",
            "configs/isr.toml",
            "--set",
            "learn.transitions=600",
        ])
        .args(["--set", "eval.trials=2", "-o", run.to_str().unwrap()])
        .output()
        .unwrap();
    assert_ran(&out);
    let broken = dir.join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    for f in ["config.toml", "run.json", "curve.csv"] {
        std::fs::copy(run.join(f), broken.join(f)).unwrap();
    }
    std::fs::write(broken.join("checkpoint.bin"), b"not a checkpoint").unwrap();
    for (folder, want) in [(&run, "the run is finished"), (&broken, "checkpoint.bin")] {
        let before = std::fs::read(folder.join("config.toml")).unwrap();
        let out = caql_cmd()
            .args(["train", "--resume", folder.to_str().unwrap()])
            .args(["--set", "learn.transitions=1200"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{folder:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{folder:?}: {err}");
        assert!(err.contains(want), "{folder:?}: wants {want}: {err}");
        let after = std::fs::read(folder.join("config.toml")).unwrap();
        assert_eq!(
            before, after,
            "{folder:?}: config.toml rewritten by a refused resume"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
