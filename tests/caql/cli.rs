use std::process::Command;

fn caql(args: &[&str]) -> (i32, String, String) {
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

fn scratch(name: &str) -> std::path::PathBuf {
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
