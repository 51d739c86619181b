//! Mixed teams: a rule per robot on the common belief and theta (docs/model.md, "Mixed teams").

use super::*;
use caql::config::{Method, Rule, Team};
use caql::learn::train;

fn cfg(rules: &[Rule]) -> Config {
    let mut c = Config::default();
    c.team.rules = rules.to_vec();
    c.learn.transitions = 4000;
    c.learn.envs = 4;
    c.learn.log_every = 1000;
    c.abap.history = 500;
    c.eval.trials = 40;
    c.eval.horizon = 40;
    c
}

#[test]
fn team_names_round_trip() {
    for team in [
        Team::All(Method::Central),
        Team::All(Method::Caql),
        Team::Rules(vec![Rule::Caql, Rule::NoCoord]),
        Team::Rules(vec![Rule::Fixed, Rule::Stubborn, Rule::Random]),
    ] {
        assert_eq!(
            Team::parse(&team.name()),
            Some(team.clone()),
            "{}",
            team.name()
        );
    }
    assert_eq!(Team::parse("caql+nobody"), None);
    assert_eq!(Team::All(Method::NoCoord).rule(1), Some(Rule::NoCoord));
    assert_eq!(Team::All(Method::Qmdp).rule(0), None);
}

/// Two robots on one deterministic convention pick parts of the same member of D_t, so every
/// joint action they make is in D_t; a random teammate's are not.
#[test]
fn robots_on_one_convention_always_coordinate() {
    let g = game(2, CAMERA);
    let c = cfg(&[Rule::Caql, Rule::Caql]);
    let t = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    for rules in [[Rule::Fixed, Rule::Fixed], [Rule::Stubborn, Rule::Stubborn]] {
        let s = judge(&c, &g, &Team::Rules(rules.to_vec()), &t);
        assert_eq!(s.coordination, 1.0, "{rules:?}");
    }
    let s = judge(&c, &g, &Team::Rules(vec![Rule::Random, Rule::Random]), &t);
    assert!(
        s.coordination < 0.9,
        "random teammates coordinated {}",
        s.coordination
    );
}

/// The history holds the joint plays as made, whoever made them: a random teammate's part
/// takes every own action there, and a team without a CAQL robot keeps no history.
#[test]
fn a_mixed_team_learns_and_its_history_holds_everyones_parts() {
    let g = game(2, CAMERA);
    let c = cfg(&[Rule::Caql, Rule::Random]);
    let t = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    assert!(t.theta.iter().all(|v| v.is_finite()));
    assert!(!t.history.is_empty());
    let space = JointSpace { agents: 2, own: 4 };
    let mut seen = [false; 4];
    for slot in 0..t.history.len() as u32 {
        seen[space.part(t.history.play(slot).action, 1)] = true;
    }
    assert_eq!(seen, [true; 4], "the random robot's parts in the history");
    let c2 = cfg(&[Rule::Fixed, Rule::NoCoord]);
    let t2 = train::train(&c2, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    assert_eq!(t2.history.len(), 0);
    // Same config and seed: the same theta, bit for bit.
    let again = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
    assert!(
        t.theta
            .iter()
            .zip(&again.theta)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
}

#[test]
fn team_rules_are_checked_against_the_team() {
    let e = Config::from_text(None, "x", &["team.rules=[\"caql\"]".into()]).unwrap_err();
    assert!(e.to_string().contains("--set team.rules"), "{e}");
    let e = Config::from_text(None, "x", &["team.rules=[\"caql\", \"bold\"]".into()]).unwrap_err();
    assert!(
        e.to_string().contains("team.rules") && e.to_string().contains("bold"),
        "{e}"
    );
    let e = Config::from_text(
        Some("[learn]\nmethod = \"central\"\n[team]\nrules = [\"caql\", \"fixed\"]\n"),
        "c.toml",
        &[],
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("c.toml: team.rules"), "{e}");
    let ok = Config::from_text(
        Some("[team]\nrules = [\"caql\", \"stubborn\"]\n"),
        "c.toml",
        &[],
    )
    .unwrap();
    assert_eq!(ok.team(), Team::Rules(vec![Rule::Caql, Rule::Stubborn]));
    assert_eq!(Config::default().team(), Team::All(Method::Caql));
}

/// `caql teams` keeps each seed's figures beside their mean, in seed order, and prints them.
#[test]
fn teams_report_each_seed() {
    let dir = super::cli::scratch("teams-seeds");
    let (code, out, err) = super::cli::caql(&[
        "--quiet",
        "--backend",
        "cpu",
        "teams",
        "--quick",
        "--scenarios",
        "isr",
        "--partners",
        "fixed",
        "--seeds",
        "3,1",
        "--set",
        "learn.transitions=2000",
        "--set",
        "eval.trials=20",
        "-o",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("| team | seed 3 | seed 1 |"), "{out}");
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("teams.json")).unwrap()).unwrap();
    let row = &doc["scenarios"][0]["rows"][0];
    for cell in [&row["learnt"]["caql+x"], &row["on_caql_theta"]["x+x"]] {
        let each = cell["per_seed"].as_array().unwrap();
        let seeds: Vec<u64> = each.iter().map(|c| c["seed"].as_u64().unwrap()).collect();
        assert_eq!(seeds, [3, 1]);
        let mean = each
            .iter()
            .map(|c| c["return"].as_f64().unwrap())
            .sum::<f64>()
            / 2.0;
        assert!(
            (mean - cell["return"].as_f64().unwrap()).abs() < 1e-12,
            "{cell}"
        );
    }
    // Different seeds learn differently: the per-seed figures are each seed's own.
    let learnt = row["learnt"]["caql+caql"]["per_seed"].as_array().unwrap();
    assert_ne!(learnt[0]["return"], learnt[1]["return"]);
    // And each is the one `caql eval` gives on that seed's run folder.
    for c in learnt {
        let run = dir.join(format!("runs/isr-caql+caql-s{}", c["seed"]));
        let (code, out, err) = super::cli::caql(&[
            "--quiet",
            "--backend",
            "cpu",
            "eval",
            "--json",
            run.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
        let eval: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(eval["stats"]["mean_return"], c["return"], "{c}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
