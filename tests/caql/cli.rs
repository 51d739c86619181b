use super::assert_ran;
use std::process::Command;

pub(super) fn caql(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_caql"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `caql bench` on the CPU backend and ISR\*, quiet, with `extra` after the sizes.
fn cpu_bench_isr(envs: &str, seconds: &str, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec![
        "--quiet",
        "--backend",
        "cpu",
        "bench",
        "--scenarios",
        "isr",
        "--envs",
        envs,
        "--seconds",
        seconds,
    ];
    args.extend_from_slice(extra);
    caql(&args)
}

#[test]
fn bad_input_exits_2_with_one_line() {
    let dir = std::env::temp_dir().join(format!("caql-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad_map = dir.join("bad.map");
    std::fs::write(
        &bad_map,
        "cells 2\nlink 0 E 1 W open\nrobot start 0 E goal 0\n",
    )
    .unwrap();
    let bad_cfg = dir.join("bad.toml");
    std::fs::write(&bad_cfg, "[learn]\nsed = 1\n").unwrap();
    let bad_pomdp = dir.join("bad.POMDP");
    std::fs::write(
        &bad_pomdp,
        "states: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 7 1\n",
    )
    .unwrap();
    let out = dir.join("never.map");
    for args in [
        vec!["show", "nowhere"],
        vec!["show", bad_map.to_str().unwrap()],
        vec!["train", bad_cfg.to_str().unwrap()],
        vec!["train", "configs/mit.toml", "--set", "learn.envs=0"],
        vec!["train", "configs/mit.toml", "--set", "abap.k=9"],
        vec![
            "import",
            bad_pomdp.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        vec!["eval", dir.to_str().unwrap()],
        vec!["simulate", "mit", "--robots", "9"],
        vec!["simulate", "cmu", "--robots", "4"],
    ] {
        let (code, _, err) = caql(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!out.exists(), "nothing half-written");
}

#[test]
fn scenarios_show_and_simulate() {
    let (code, out, _) = caql(&["scenarios"]);
    assert_eq!(code, 0);
    for label in ["ISR*", "MIT", "PENTAGON", "CIT", "SUNY", "CMU*"] {
        assert!(out.contains(label), "{out}");
    }
    let (code, out, _) = caql(&["show", "mit"]);
    assert_eq!(code, 0);
    assert!(out.contains("A>") && out.contains("b*"), "{out}");
    let (code, out, _) = caql(&["simulate", "isr", "--steps", "5", "--seed", "2"]);
    assert_eq!(code, 0);
    assert_eq!(out.lines().count(), 7, "{out}");
}

pub(super) fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("caql-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A chain of `n` cells with two robots at one end.
fn chain_map(dir: &std::path::Path, n: usize) -> std::path::PathBuf {
    let mut s = format!("cells {n}\n");
    for i in 0..n - 1 {
        s.push_str(&format!("link {i} E {} W open\n", i + 1));
    }
    s.push_str("robot start 0 E goal 9\nrobot start 9 W goal 0\n");
    let p = dir.join(format!("chain{n}.map"));
    std::fs::write(&p, s).unwrap();
    p
}

/// The memory estimate covers what training uses, and is at most three times as much, on
/// runs whose memory goes to different parts (tables, environments, a spread belief, a big map).
#[test]
fn the_memory_estimate_covers_the_measured_peak() {
    let dir = scratch("memory");
    let chain = chain_map(&dir, 1 << 18);
    let scenario = format!("game.scenario=\"{}\"", chain.display());
    let cases: Vec<Vec<&str>> = vec![
        vec!["configs/mit.toml", "--set", "learn.transitions=4000"],
        vec![
            "configs/mit.toml",
            "--set",
            "learn.transitions=20000",
            "--set",
            "learn.envs=4096",
        ],
        vec![
            "configs/mit.toml",
            "--set",
            "learn.transitions=4000",
            "--set",
            "learn.envs=256",
            "--set",
            "game.sensing=\"onboard\"",
        ],
        vec![
            "configs/cmu.toml",
            "--set",
            "learn.transitions=4000",
            "--set",
            "learn.envs=64",
        ],
        vec![
            "configs/isr.toml",
            "--set",
            "learn.transitions=1000",
            "--set",
            "game.robots=1",
            "--set",
            &scenario,
            "--set",
            "learn.init=\"solo\"",
        ],
    ];
    for (i, case) in cases.iter().enumerate() {
        let out = dir.join(format!("run{i}"));
        let mut args = vec!["--json", "--quiet", "--backend", "cpu", "train"];
        args.extend(case.iter().copied());
        args.extend(["-o", out.to_str().unwrap()]);
        let (code, stdout, err) = caql(&args);
        assert_eq!(code, 0, "{case:?}: {err}");
        let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let peak = v["peak_memory_bytes"].as_f64().unwrap();
        let est = v["estimated_memory_bytes"].as_f64().unwrap();
        assert!(
            est >= peak && est <= 3.0 * peak,
            "{case:?}: estimated {est} bytes, measured peak {peak}"
        );
    }
}

/// Inputs that would need far more memory than there is are refused before allocating: under
/// a 1 GiB address-space cap the process exits 2, not 134, and writes nothing.
#[test]
fn oversize_inputs_exit_2_under_a_memory_cap() {
    use std::os::unix::process::CommandExt;
    let dir = scratch("oversize");
    let huge = dir.join("huge.POMDP");
    std::fs::write(
        &huge,
        "states: 10000000\nactions: 10000000\nobservations: 10000000\n",
    )
    .unwrap();
    let far = dir.join("far.map");
    std::fs::write(
        &far,
        "cells 2\nlink 0 E 1 W open\nrobot start 0 E goal 1\nrobot start 1 W goal 0\nat 0 400000000 0\n",
    )
    .unwrap();
    let run = dir.join("run");
    let (code, _, err) = caql(&[
        "--quiet",
        "--backend",
        "cpu",
        "train",
        "configs/isr.toml",
        "--set",
        "learn.transitions=2000",
        "-o",
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let cases: Vec<Vec<String>> = [
        vec![
            "train",
            "configs/isr.toml",
            "--set",
            "learn.envs=1000000000",
        ],
        vec![
            "train",
            "configs/isr.toml",
            "--set",
            "abap.history=100000000000",
        ],
        vec!["train", "configs/isr.toml", "--set", "game.robots=3"],
        vec![
            "eval",
            run.to_str().unwrap(),
            "--set",
            "eval.trials=100000000000",
        ],
        vec!["import", huge.to_str().unwrap(), "--verify"],
        vec!["show", far.to_str().unwrap()],
        vec!["bench", "--envs", "100000000", "--seconds", "0.1"],
    ]
    .iter()
    .map(|v| v.iter().map(|s| s.to_string()).collect())
    .collect();
    for args in cases {
        let fresh = dir.join("fresh");
        let mut full = vec!["--quiet".to_string(), "--backend".into(), "cpu".into()];
        full.extend(args.iter().cloned());
        if args[0] == "train" {
            full.extend(["-o".into(), fresh.display().to_string()]);
        }
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_caql"));
        cmd.args(&full);
        // SAFETY: setrlimit is async-signal-safe and touches only the child.
        unsafe {
            cmd.pre_exec(|| {
                let cap = libc::rlimit {
                    rlim_cur: 1 << 30,
                    rlim_max: 1 << 30,
                };
                libc::setrlimit(libc::RLIMIT_AS, &cap);
                Ok(())
            });
        }
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(
            !fresh.join("config.toml").exists(),
            "{args:?} left a run behind"
        );
    }
}

/// Every file in `dir` and below, for the leftover checks.
fn files_in(dir: &std::path::Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files_in(&p));
        } else {
            out.push(p.display().to_string());
        }
    }
    out.sort();
    out
}

/// Messages for the input classes of the second pass: each one line, exit 2, the key or
/// file named, and no panic.
#[test]
fn bad_input_second_pass_messages() {
    let dir = scratch("messages");
    let w = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let selfl = w(
        "self.map",
        "cells 2\nlink 0 E 0 E open\nrobot start 0 E goal 1\n",
    );
    let long = w(
        "long.map",
        &format!(
            "cells 2\nlink 0 E 1 W open\nrobot start 0 E goal 1{}\n",
            "9".repeat(100_000)
        ),
    );
    let one = w(
        "one.map",
        "cells 2\nlink 0 E 1 W open\nrobot start 0 E goal 1\n",
    );
    let one_cfg = w("one.toml", &format!("[game]\nscenario = \"{one}\"\n"));
    let empty_run = dir.join("emptyrun");
    std::fs::create_dir_all(&empty_run).unwrap();
    std::fs::write(empty_run.join("curve.csv"), "transitions,total_reward,successes,collisions,env_steps_per_s,delta,epsilon,tau,coordination,episodes\n").unwrap();
    std::fs::write(
        empty_run.join("run.json"),
        "{\"scenario\":\"isr\",\"method\":\"caql\"}",
    )
    .unwrap();
    let missing = dir.join("nowhere.map").display().to_string();
    let loose = w("loose.bin", "not a checkpoint");
    let nowhere = dir.join("never-made").display().to_string();
    // A run folder whose parameter file is a device: refused before anything is read from it.
    let device_run = dir.join("devicerun");
    std::fs::create_dir_all(&device_run).unwrap();
    std::fs::copy("configs/isr.toml", device_run.join("config.toml")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", device_run.join("params.bin")).unwrap();
    let device_run = device_run.display().to_string();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["eval", &missing], "no such file or folder"),
        (vec!["eval", &loose], "no config.toml beside it"),
        (
            vec!["train", "configs/isr.toml", "--set", "eval.horizon=0"],
            "--set eval.horizon: must be at least 1",
        ),
        (vec!["show", &selfl], "to itself"),
        (vec!["show", &long], "characters)"),
        (vec!["show", &missing], "nowhere.map"),
        (vec!["train", &one_cfg], "game.robots"),
        (vec!["train", "--bogus"], "--bogus"),
        (vec!["eval"], "<RUN>"),
        (vec!["--threads", "100000", "show", "isr"], "--threads"),
        (
            vec!["simulate", "isr", "--steps", "100000000000"],
            "--steps",
        ),
        (vec!["simulate", "isr", "--robots", "0"], "--robots"),
        (
            vec!["sweep", "--jobs", "100000", "--scenarios", "isr"],
            "--jobs",
        ),
        (
            vec!["bench", "--envs", "1048576", "--seconds", "0.1"],
            "--envs",
        ),
        (
            vec!["train", "configs/isr.toml", "--set", "learn.transitions=0"],
            "learn.transitions",
        ),
        (
            vec!["train", "configs/isr.toml", "--set", "abap.m=0"],
            "--set abap.m",
        ),
        (
            vec!["plot", empty_run.to_str().unwrap(), "-o", "x.png"],
            "no rows",
        ),
        // Inputs too large for what they claim to be are refused before they are held.
        (
            vec!["train", "/dev/zero"],
            "is larger than a config may be (16 MiB)",
        ),
        (vec!["show", "/dev/zero"], "is larger than a map may be"),
        (
            vec!["show", dir.to_str().unwrap()],
            "is a folder, not a map",
        ),
        (vec!["eval", &device_run], "not a regular file"),
        // A list that names a value twice: two runs would share one folder.
        (
            vec![
                "sweep",
                "--scenarios",
                "isr",
                "--seeds",
                "1,2,1",
                "--out",
                &nowhere,
            ],
            "--seeds: names 1 twice",
        ),
        (
            vec!["reproduce", "--scenarios", "isr,cit,isr", "-o", &nowhere],
            "--scenarios: names isr twice",
        ),
        (
            vec!["teams", "--partners", "fixed,fixed", "--out", &nowhere],
            "--partners",
        ),
        (vec!["bench", "--envs", "8,8", "--seconds", "0.1"], "--envs"),
        // A path that is not a finished run is named as such, not by a file inside it.
        (
            vec!["plot", &missing, "-o", "x.png"],
            "no such file or folder",
        ),
        (vec!["report", &loose], "not a run folder"),
        (
            vec!["report", dir.to_str().unwrap()],
            "not a finished run (no run.json)",
        ),
        // Checked before a device is opened, so the error is the only line.
        (
            vec!["bench", "--quality", "0.9", "--quality-trials", "0"],
            "--quality-trials",
        ),
        (
            vec!["bench", "--quality", "0.9", "--quality-budget", "0"],
            "--quality-budget",
        ),
    ];
    for (args, want) in cases {
        let (code, _, err) = caql(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.len() < 400, "{args:?}: a short line: {}", err.len());
        assert!(err.contains(want), "{args:?}: wants {want}: {err}");
    }
    assert!(!std::path::Path::new("x.png").exists());
    assert!(
        !std::path::Path::new(&nowhere).exists(),
        "a refused experiment made its folder"
    );
}

/// Run folders stay consistent: a finished run is not overwritten without --force, overrides
/// a resume cannot honour are refused with the key named, temporary files never stay, and a
/// map given by path still works from another folder.
#[test]
fn run_folders_stay_consistent() {
    let dir = scratch("folders");
    let run = dir.join("run");
    let r = run.to_str().unwrap();
    let base = [
        "--quiet",
        "--backend",
        "cpu",
        "train",
        "configs/isr.toml",
        "--set",
        "learn.transitions=2000",
    ];
    let (code, _, err) = caql(&[&base[..], &["-o", r]].concat());
    assert_eq!(code, 0, "{err}");
    let before = std::fs::read(run.join("params.bin")).unwrap();
    let (code, _, err) = caql(&[&base[..], &["--set", "learn.seed=5", "-o", r]].concat());
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(run.join("params.bin")).unwrap(), before);
    let (code, _, err) =
        caql(&[&base[..], &["--set", "learn.seed=5", "-o", r, "--force"]].concat());
    assert_eq!(code, 0, "{err}");
    assert_ne!(std::fs::read(run.join("params.bin")).unwrap(), before);
    // An interrupted run: only overrides that change nothing saved are taken.
    let cut = dir.join("cut");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_caql"))
        .args(["--quiet", "--backend", "cpu", "train", "configs/isr.toml"])
        .args([
            "--set",
            "learn.transitions=100000000",
            "--set",
            "learn.checkpoint_every=2000",
        ])
        .arg("-o")
        .arg(&cut)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    while !cut.join("checkpoint.bin").exists() {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // SIGTERM ends with a checkpoint and the conventional 143.
    std::process::Command::new("sh")
        .args(["-c", &format!("kill -TERM {}", child.id())])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(143),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = cut.to_str().unwrap();
    for (set, key) in [
        ("game.sensing=\"onboard\"", "--set game.sensing"),
        ("abap.history=10", "--set abap.history"),
        ("learn.envs=4", "--set learn.envs"),
    ] {
        let (code, _, err) = caql(&[
            "--quiet",
            "--backend",
            "cpu",
            "train",
            "--resume",
            c,
            "--set",
            set,
        ]);
        assert_eq!(code, 2, "{set}: {err}");
        assert!(
            err.contains(key) && err.trim().lines().count() == 1,
            "{set}: {err}"
        );
    }
    let config = std::fs::read_to_string(cut.join("config.toml")).unwrap();
    assert!(
        !config.contains("onboard") && config.contains("history = 20000"),
        "{config}"
    );
    let leftovers: Vec<String> = files_in(&dir)
        .into_iter()
        .filter(|f| f.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // A map by path, evaluated from another folder.
    let map = dir.join("isr-copy.map");
    std::fs::copy("configs/maps/isr.map", &map).unwrap();
    let cfg = dir.join("copy.toml");
    std::fs::write(
        &cfg,
        "[game]\nscenario = \"isr-copy.map\"\n[learn]\ntransitions = 2000\n",
    )
    .unwrap();
    let by_path = dir.join("bypath");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_caql"))
        .current_dir(&dir)
        .args([
            "--quiet",
            "--backend",
            "cpu",
            "train",
            "copy.toml",
            "-o",
            "bypath",
        ])
        .output()
        .unwrap();
    assert_ran(&st);
    let (code, _, err) = caql(&[
        "--quiet",
        "--backend",
        "cpu",
        "eval",
        by_path.to_str().unwrap(),
        "--set",
        "eval.trials=5",
    ]);
    assert_eq!(code, 0, "{err}");
}

/// The atomic writer touches nothing but its target: no `.tmp` sibling is renamed over it,
/// none is left when the target is a folder, and the error names the user's path.
#[test]
fn writes_touch_only_their_target() {
    let dir = scratch("writes");
    let target = dir.join("user");
    std::fs::write(dir.join("user.tmp"), "mine").unwrap();
    let folder = dir.join("afolder");
    std::fs::create_dir_all(&folder).unwrap();
    let sweep_out = dir.join("sweepout");
    let (code, _, err) = caql(&[
        "--quiet",
        "sweep",
        "--scenarios",
        "isr",
        "--set",
        "foo=1",
        "-o",
        sweep_out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        !sweep_out.exists(),
        "sweep with a bad --set wrote {}",
        sweep_out.display()
    );
    let bench = |out: &std::path::Path, extra: &[&str]| {
        let mut args = extra.to_vec();
        args.extend(["-o", out.to_str().unwrap()]);
        cpu_bench_isr("1", "0.01", &args)
    };
    let (code, _, err) = bench(&target, &["--at", "64"]);
    assert_eq!(code, 0, "{err}");
    // The steps are measured where --at puts them, however short --seconds is.
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&target).unwrap()).unwrap();
    let row = &doc["rows"][0];
    assert_eq!(row["learnt_transitions"], 64, "{row}");
    assert!(row["delta"].as_f64().is_some_and(|d| d > 0.0), "{row}");
    // A bad override of the measured runs' config is refused before anything is measured.
    let refused = dir.join("refused.json");
    for (set, key) in [("abap.m=0", "abap.m"), ("learn.nope=1", "learn.nope")] {
        let (code, _, err) = bench(&refused, &["--set", set]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(key) && err.lines().count() == 1, "{err}");
        assert!(!refused.exists());
    }
    // The point of learning is checked against the run the config describes.
    let (code, _, err) = bench(&refused, &["--at", "100", "--set", "learn.transitions=50"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--at") && err.contains("learn.transitions"),
        "{err}"
    );
    assert!(!refused.exists());
    // --history searches with the saved run's config, so an override there would be ignored.
    let (code, _, err) = bench(
        &refused,
        &["--history", dir.to_str().unwrap(), "--set", "abap.m=24"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--set") && err.contains("--history"), "{err}");
    assert!(!refused.exists());
    let (code, _, err) = bench(&folder, &["--at", "64"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("afolder") && !err.contains(".tmp"), "{err}");
    assert_eq!(
        std::fs::read_to_string(dir.join("user.tmp")).unwrap(),
        "mine"
    );
    assert!(
        files_in(&dir).iter().all(|f| !f.contains("afolder.")),
        "{:?}",
        files_in(&dir)
    );
}

/// `--rules` and `team.rules` name themselves when a rule is unknown or the list does not fit
/// the team, before any run folder is made.
#[test]
fn bad_team_rules_are_refused_with_the_key() {
    let dir = scratch("rules");
    let run = dir.join("run");
    let run_s = run.to_str().unwrap();
    for (args, key) in [
        (
            vec![
                "train",
                "configs/isr.toml",
                "--rules",
                "caql,bold",
                "-o",
                run_s,
            ],
            "--rules",
        ),
        (
            vec!["train", "configs/isr.toml", "--rules", "caql", "-o", run_s],
            "--rules",
        ),
        (
            vec![
                "train",
                "configs/isr.toml",
                "--rules",
                "caql,fixed,random",
                "-o",
                run_s,
            ],
            "--rules",
        ),
        (
            vec![
                "train",
                "configs/isr.toml",
                "--set",
                "team.rules=[\"caql\",\"x\"]",
                "-o",
                run_s,
            ],
            "--set team.rules",
        ),
        (
            vec![
                "train",
                "configs/isr.toml",
                "--rules",
                "caql,fixed",
                "--set",
                "learn.method=\"central\"",
                "-o",
                run_s,
            ],
            "--rules",
        ),
    ] {
        let (code, _, err) = caql(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(&format!("caql: {key}:")), "{args:?}: {err}");
        assert!(!run.exists(), "{args:?} left a run folder");
    }
    // A short mixed run, then an evaluation refused for a list of the wrong length.
    let (code, _, err) = caql(&[
        "train",
        "configs/isr.toml",
        "--rules",
        "caql,fixed",
        "-o",
        run_s,
        "--quiet",
        "--set",
        "learn.transitions=2000",
        "--set",
        "learn.envs=4",
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = caql(&["eval", run_s, "--rules", "fixed"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--rules") && err.contains("robots"), "{err}");
    let (code, out, err) = caql(&[
        "eval",
        run_s,
        "--json",
        "--rules",
        "fixed,caql",
        "--set",
        "eval.trials=10",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\"method\":\"fixed+caql\""), "{out}");
}

/// The bench's phases add up to its step and say how many cores each kept busy: a phase
/// figure lost, or a CPU clock that reads nothing, fails here.
#[test]
fn bench_reports_each_phase_and_its_busy_cores() {
    let (code, out, err) = cpu_bench_isr("64", "0.2", &["--at", "256", "--json"]);
    assert_eq!(code, 0, "{err}");
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    let threads = doc["machine"]["threads"].as_f64().unwrap();
    let row = &doc["rows"][0];
    let rates = &row["train_phases_env_steps_per_s"];
    let busy = &row["train_phases_cores_busy"];
    let phases = [
        "observe", "search", "choose", "dynamics", "filter", "learn", "resets",
    ];
    // Each phase alone is faster than the whole step, and together they are the step.
    let step = row["train_step_env_steps_per_s"].as_f64().unwrap();
    let per_env_step: f64 = phases
        .iter()
        .map(|p| 1.0 / rates[p].as_f64().unwrap())
        .sum();
    assert!(
        (per_env_step * step - 1.0).abs() < 0.2,
        "phases {per_env_step} s per env-step against a step of {step} env-steps/s"
    );
    // No-Coord's phases add up to its own step.
    let nc = &row["no_coord_train_phases_env_steps_per_s"];
    // A phase it skips (the search) may read no time at all: 0 env-steps/s, no seconds.
    let seconds = |r: f64| if r > 0.0 { 1.0 / r } else { 0.0 };
    let nc_per_env_step: f64 = phases
        .iter()
        .map(|p| seconds(nc[p].as_f64().unwrap()))
        .sum();
    let nc_step = row["no_coord_train_step_env_steps_per_s"].as_f64().unwrap();
    assert!(
        (nc_per_env_step * nc_step - 1.0).abs() < 0.2,
        "No-Coord's phases {nc_per_env_step} s per env-step against a step of {nc_step}"
    );
    // The targets' ratios are those of the rates in the same row.
    let rate = |k: &str| row[k].as_f64().unwrap();
    for (ratio, a, b) in [
        (
            "caql_over_no_coord",
            step,
            rate("no_coord_train_step_env_steps_per_s"),
        ),
        ("caql_over_belief_q", step, rate("belief_q_env_steps_per_s")),
        (
            "no_coord_over_belief_q",
            rate("no_coord_train_step_env_steps_per_s"),
            rate("belief_q_env_steps_per_s"),
        ),
    ] {
        assert!(
            b > 0.0 && (rate(ratio) - a / b).abs() < 1e-9 * a / b,
            "{ratio}: {row}"
        );
    }
    // The update's load: environments on the initial belief per step, at most E, and the
    // states of that belief's support.
    let initial = rate("initial_belief_envs_per_step");
    assert!(
        (0.0..=64.0).contains(&initial),
        "{initial} of 64 on the initial belief"
    );
    assert!(rate("initial_support_states") > 0.0, "{row}");
    for p in ["search", "filter", "learn"] {
        let b = busy[p].as_f64().unwrap();
        assert!(
            b > 0.05 && b < threads + 0.5,
            "{p} kept {b} cores busy on {threads} threads"
        );
    }
}
