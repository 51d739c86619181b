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
