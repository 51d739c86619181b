use super::*;

#[test]
fn errors_name_the_file_or_the_override_that_gave_the_value() {
    let file = "[learn]\nalpha0 = -1\n";
    let e = Config::from_text(Some(file), "c.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("c.toml: learn.alpha0:"), "{e}");
    let e = Config::from_text(Some(file), "c.toml", &["learn.alpha0=0.4".into()]);
    assert_eq!(e.unwrap().learn.alpha0, 0.4);
    for (set, key) in [
        ("learn.alpha0=-3", "--set learn.alpha0:"),
        ("learn.envs=-3", "--set learn.envs:"),
        ("game.robots=9", "--set game.robots:"),
        // At 1/2 or above, delta_t would shrink too fast for the condition of docs/model.md.
        ("learn.delta_power=0.5", "--set learn.delta_power:"),
        // Finite as f64, infinite as the f32 that theta is kept in.
        ("learn.theta0=1e39", "--set learn.theta0:"),
        ("learn.alpha0=1e39", "--set learn.alpha0:"),
        ("learn.transitions=0", "--set learn.transitions:"),
        // A rule over several keys names the one that was overridden.
        ("abap.m=0", "--set abap.m:"),
        ("abap.m=5", "--set abap.m:"),
        ("game.robots=3", "--set game.robots:"),
    ] {
        let e = Config::from_text(None, "c.toml", &[set.into()])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(key), "{set}: {e}");
    }
    // The initial row is a semi-gradient feature: under soft aggregation it is refused, with
    // the key that asked for it.
    let e = Config::from_text(
        Some("[learn]\nform = \"soft-aggregation\"\n"),
        "c.toml",
        &["learn.initial_row=true".into()],
    )
    .unwrap_err()
    .to_string();
    assert!(e.starts_with("--set learn.initial_row:"), "{e}");
    let e = Config::from_text(Some("[game]\nrobots = 0\n"), "c.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("c.toml: game.robots:"), "{e}");
    // A scenario that is neither an id nor a map path is named with its key, before any map
    // is read; a path to a missing map is left to the map's own error.
    let e = Config::from_text(Some("[game]\nscenario = \"mitt\"\n"), "c.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("c.toml: game.scenario: unknown scenario 'mitt'"),
        "{e}"
    );
    let e = Config::from_text(None, "c.toml", &["game.scenario=mitt".into()])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("--set game.scenario: unknown"), "{e}");
    assert!(Config::from_text(None, "c.toml", &["game.scenario=no/such.map".into()]).is_ok());
}

#[test]
fn unknown_keys_and_wrong_types_are_named() {
    let e = Config::from_text(Some("[learn]\nsede = 3\n"), "c.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("c.toml") && e.contains("learn.sede"), "{e}");
    let e = Config::from_text(Some("[learn]\nseed = \"x\"\n"), "c.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("learn.seed"), "{e}");
    let e = Config::from_text(None, "c.toml", &["game.gamma=1.0".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("game.gamma"), "{e}");
    let e = Config::from_text(None, "c.toml", &["learn.envs=0".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("learn.envs"), "{e}");
    let c = Config::from_text(
        Some("[learn]\nseed = 4\n"),
        "c.toml",
        &["learn.alpha0=1".into()],
    )
    .unwrap();
    assert_eq!((c.learn.seed, c.learn.alpha0), (4, 1.0));
    for (id, text) in [
        ("mit", include_str!("../../configs/mit.toml")),
        ("cmu", include_str!("../../configs/cmu.toml")),
    ] {
        assert_eq!(
            Config::from_text(Some(text), id, &[])
                .unwrap()
                .game
                .scenario,
            id
        );
    }
}
