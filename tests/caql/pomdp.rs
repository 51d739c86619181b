use super::*;

#[test]
fn known_entries_of_the_benchmark_files() {
    let Some(dir) = benchmarks() else { return };
    let mit = Pomdp::read(&dir.join("mit.POMDP")).unwrap();
    approx::assert_abs_diff_eq!(mit.trans(0, 51, 91), 0.01, epsilon = 1e-12);
    approx::assert_abs_diff_eq!(mit.trans(1, 54, 53), 0.9, epsilon = 1e-12);
    approx::assert_abs_diff_eq!(mit.obs(0, 6, 4), 0.1215, epsilon = 1e-12);
    assert_eq!(mit.start.iter().position(|&p| p == 1.0), Some(111));
    let hall = Pomdp::read(&dir.join("hallway.POMDP")).unwrap();
    approx::assert_abs_diff_eq!(hall.trans(2, 0, 1), 0.7, epsilon = 1e-12);
    approx::assert_abs_diff_eq!(hall.obs(2, 0, 3), 0.076949, epsilon = 1e-12);
    approx::assert_abs_diff_eq!(hall.obs(3, 56, 20), 1.0, epsilon = 1e-12);
    for f in ["pentagon", "cit", "sunysb", "hallway2", "tiger-grid"] {
        let p = Pomdp::read(&dir.join(format!("{f}.POMDP"))).unwrap();
        assert!(p.states() > 0, "{f}");
    }
}

#[test]
fn all_forms_wildcards_and_overrides() {
    let text = "# comment\nobservations: left right\nstates: a b\nactions: go stay\ndiscount: 0.5\nvalues: cost\nstart include: b\n\
        T: go\nidentity\nT: go : a\n0.25 0.75\nT: stay : * : * 0.5\nT: stay : b : b 0.5\nT: stay : b : a 0.5\n\
        O: * : * : left 0.5\nO: * : * : right 0.5\nO: go : b\n1 0\nR: go : * : * : * 2\nR: go : a : b : right -3\n";
    let p = Pomdp::parse(text, Path::new("x")).unwrap();
    assert_eq!(p.start, vec![0.0, 1.0]);
    assert_eq!(p.trans(0, 0, 1), 0.75);
    assert_eq!(p.trans(0, 1, 1), 1.0);
    assert_eq!(p.trans(1, 1, 0), 0.5);
    assert_eq!(p.obs(0, 1, 0), 1.0);
    assert_eq!(p.obs(1, 1, 0), 0.5);
    assert_eq!(
        p.reward(0, 0, 1, 1),
        3.0,
        "cost is negated, the later rule wins"
    );
    assert_eq!(p.reward(0, 1, 1, 0), -2.0);
    let q = Pomdp::parse(
        &format!("{HEAD}start: uniform\nT: 0 : 0 reset\nT: 0 : 1 uniform\nO: 0 uniform\n"),
        Path::new("x"),
    )
    .unwrap();
    assert_eq!(q.trans(0, 0, 1), 0.5);
    let e = Pomdp::parse(
        &format!("{HEAD}start exclude: 0\nT: 0 identity\nO: 0 uniform\n"),
        Path::new("x"),
    )
    .unwrap();
    assert_eq!(e.start, vec![0.0, 1.0]);
    let m = Pomdp::parse(
        &format!("{HEAD}start: 1\nT: 0\n1 0\n0 1\nO: 0\n0.5 0.5 0.5 0.5\n"),
        Path::new("x"),
    )
    .unwrap();
    assert_eq!(m.start, vec![0.0, 1.0]);
}

#[test]
fn errors_name_line_and_column() {
    let e = parse_err(&format!("{HEAD}T: 0 : 0 : 5 1.0\n"));
    assert!(e.starts_with("t.POMDP:6:12:"), "{e}");
    assert!(e.contains("out of range"), "{e}");
    let e = parse_err(&format!(
        "{HEAD}T: 0 : 0\n0.5 0.4\nT: 0 : 1 uniform\nO: 0 uniform\n"
    ));
    assert!(e.contains("t.POMDP:6:") && e.contains("sums to"), "{e}");
    let e = parse_err(&format!("{HEAD}T: 0 : 0\n0.5"));
    assert!(e.contains("end of file"), "{e}");
    let e = parse_err("states: 2\nT: 0 : 0 : 0 1\n");
    assert!(e.contains("t.POMDP:2:1:") && e.contains("before"), "{e}");
    let e = parse_err("bogus: 3\n");
    assert!(e.contains("t.POMDP:1:1:"), "{e}");
    let e = parse_err(&format!("{HEAD}T: 0 : 0 : 0 1.5\n"));
    assert!(e.contains("outside [0, 1]"), "{e}");
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
    #[test]
    fn never_panics(s in "[ -~\n]{0,200}") {
        let _ = Pomdp::parse(&s, Path::new("f"));
        let _ = Map::parse(&s, Path::new("f"));
        let _ = Config::from_text(Some(&s), "f", &[]);
    }
    #[test]
    fn truncations_never_panic(cut in 0usize..400) {
        let text = format!("{HEAD}start: 0.5 0.5\nT: 0\n0.5 0.5 0.5 0.5\nO: 0 : * : 0 0.3\nO: 0 : * : 1 0.7\nR: 0 : * : * : * 1\n");
        let _ = Pomdp::parse(&text[..cut.min(text.len())], Path::new("f"));
    }
}
