//! caql's integration tests, one binary. Tests that read the benchmark `.POMDP` files find
//! them through `CAQL_BENCHMARKS` (set by `.ci/run`); elsewhere they print that they were
//! skipped, unless `CAQL_REQUIRE_BENCHMARKS=1`, which makes a missing folder a failure.

use caql::backend::{Backend, Device, UpdateForm};
use caql::belief::{exact, sparse::CpuBackend};
use caql::config::Config;
use caql::history::{BeliefKey, History, Metric, Play};
use caql::learn::bap::{self, Decision, JointSpace};
use caql::model::map::Map;
use caql::model::navigation;
use caql::model::pomdp::Pomdp;
use caql::model::team::{Sensing, TeamGame};
use caql::rng::Stream;
use caql::scenario;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn benchmarks() -> Option<PathBuf> {
    match std::env::var("CAQL_BENCHMARKS") {
        Ok(d) if Path::new(&d).is_dir() => Some(PathBuf::from(d)),
        _ => {
            if std::env::var("CAQL_REQUIRE_BENCHMARKS").as_deref() == Ok("1") {
                panic!("CAQL_REQUIRE_BENCHMARKS=1 but CAQL_BENCHMARKS does not name a folder");
            }
            eprintln!(
                "skipped: CAQL_BENCHMARKS is not set to the folder of the benchmark .POMDP files"
            );
            None
        }
    }
}

fn parse_err(text: &str) -> String {
    Pomdp::parse(text, Path::new("t.POMDP"))
        .unwrap_err()
        .to_string()
}

const HEAD: &str = "discount: 0.9\nvalues: reward\nstates: 2\nactions: 1\nobservations: 2\n";

mod pomdp {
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
}

mod generator {
    use super::*;

    fn check(file: &str, scenario_id: &str) {
        let Some(dir) = benchmarks() else { return };
        let p = Pomdp::read(&dir.join(file)).unwrap();
        let map = scenario::load_map(scenario_id).unwrap();
        let g = navigation::file_model(&map);
        let (dt, dobs) = navigation::max_difference(&p, &g).expect("same shape");
        assert!(
            dt <= 1e-9 && dobs <= 1e-9,
            "{file}: T differs by {dt}, O by {dobs}"
        );
    }

    #[test]
    fn mit() {
        check("mit.POMDP", "mit");
    }
    #[test]
    fn pentagon() {
        check("pentagon.POMDP", "pentagon");
    }
    #[test]
    fn cit() {
        check("cit.POMDP", "cit");
    }
    #[test]
    fn suny() {
        check("sunysb.POMDP", "suny");
    }

    #[test]
    fn a_changed_map_no_longer_matches() {
        let Some(dir) = benchmarks() else { return };
        let p = Pomdp::read(&dir.join("mit.POMDP")).unwrap();
        let mut map = scenario::load_map("mit").unwrap();
        let l = map.links.pop().unwrap();
        map = Map::new(
            map.name,
            map.cells,
            map.links,
            map.robots,
            map.declare,
            map.at,
        )
        .unwrap();
        let (dt, _) = navigation::max_difference(&p, &navigation::file_model(&map)).unwrap();
        assert!(dt > 0.5, "removing link {l:?} must change T");
    }

    #[test]
    fn import_round_trips_and_refuses_other_families() {
        let Some(dir) = benchmarks() else { return };
        let p = Pomdp::read(&dir.join("pentagon.POMDP")).unwrap();
        let mut m = caql::model::import::import(&p).unwrap();
        m.name = "PENTAGON".into();
        let back = Map::parse(&m.to_text("x"), Path::new("x")).unwrap();
        assert_eq!(back.to_text("x"), m.to_text("x"));
        let hall = Pomdp::read(&dir.join("hallway.POMDP")).unwrap();
        assert!(
            caql::model::import::import(&hall)
                .unwrap_err()
                .contains("not a navigation model")
        );
    }

    #[test]
    fn stand_ins_are_of_the_family() {
        for id in ["isr", "cmu"] {
            let m = scenario::load_map(id).unwrap();
            assert!(m.name.ends_with('*'));
            let g = navigation::file_model(&m);
            for a in 0..4 {
                for s in 0..g.states() {
                    let row: f64 = (0..g.states()).map(|y| g.trans(a, s, y)).sum();
                    assert!((row - 1.0).abs() < 1e-12);
                }
            }
        }
        assert!((40..=46).contains(&scenario::load_map("isr").unwrap().cells));
        assert!((125..=140).contains(&scenario::load_map("cmu").unwrap().cells));
    }
}

mod maps {
    use super::*;

    fn err(text: &str) -> String {
        Map::parse(text, Path::new("m.map"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn every_scenario_has_sharing_paths() {
        for s in &scenario::SCENARIOS {
            let m = scenario::load_map(s.id).unwrap();
            let a = m
                .shortest_path(m.robots[0].start, m.robots[0].goal)
                .unwrap();
            let b = m
                .shortest_path(m.robots[1].start, m.robots[1].goal)
                .unwrap();
            assert!(
                a.iter().any(|c| b.contains(c)),
                "{}: paths must share cells",
                s.id
            );
        }
    }

    #[test]
    fn bad_maps_name_the_line() {
        let ok = "cells 3\nlink 0 E 1 W open\nlink 1 E 2 W door\n";
        assert!(Map::parse(&format!("{ok}robot start 0 E goal 2\n"), Path::new("m")).is_ok());
        let e = err(&format!("{ok}robot start 0 E goal 0\n"));
        assert!(e.starts_with("m.map:4:") && e.contains("same cell"), "{e}");
        let e = err(&format!("{ok}robot start 0 E goal 9\n"));
        assert!(e.starts_with("m.map:4:") && e.contains("outside"), "{e}");
        let e = err(&format!(
            "{ok}robot start 0 E goal 2\nrobot start 0 N goal 1\n"
        ));
        assert!(e.starts_with("m.map:5:") && e.contains("same cell"), "{e}");
        let e = err("cells 3\nlink 0 E 1 W open\nrobot start 0 E goal 2\n");
        assert!(e.contains("cannot reach"), "{e}");
        let e = err("cells 3\nlink 0 E 1 W opn\n");
        assert!(
            e.starts_with("m.map:2:") && e.contains("open or door"),
            "{e}"
        );
        let e = err("cells 3\nlink 0 E 1\n");
        assert!(e.starts_with("m.map:2:"), "{e}");
        let e = err("cells 2\nlink 0 E 1 W open\nlink 0 E 1 N open\n");
        assert!(e.starts_with("m.map:3:") && e.contains("already"), "{e}");
        let e = err("cells 2\nlink 0 Q 1 W open\n");
        assert!(e.contains("heading"), "{e}");
        let e = err("link 0 E 1 W open\n");
        assert!(e.contains("missing 'cells'"), "{e}");
    }

    #[test]
    fn a_joint_space_beyond_memory_is_refused_before_allocation() {
        let m = scenario::load_map("cmu").unwrap();
        let e = TeamGame::new(m, 3, Sensing::Onboard, 0.95, 8 << 30)
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs") && e.contains("limit"), "{e}");
    }
}

fn small_map() -> Map {
    // A 2x3 block of cells with one door: small enough for a dense brute-force filter.
    let text = "cells 6\nlink 0 E 1 W open\nlink 1 E 2 W open\nlink 3 E 4 W open\nlink 4 E 5 W door\nlink 0 S 3 N open\nlink 2 S 5 N open\n\
                robot start 0 E goal 2\nrobot start 3 E goal 5\nrobot start 4 N goal 1\n";
    Map::parse(text, Path::new("small")).unwrap()
}

fn game(robots: usize, sensing: Sensing) -> Arc<TeamGame> {
    Arc::new(TeamGame::new(small_map(), robots, sensing, 0.95, 1 << 30).unwrap())
}

const CAMERA: Sensing = Sensing::Camera {
    p_cell: 0.8,
    p_dir: 0.9,
};

mod team {
    use super::*;

    #[test]
    fn collision_rule_and_goal() {
        let g = game(2, CAMERA);
        // Robot 0 at cell 0 facing E, robot 1 at cell 1: forward would enter robot 1's cell.
        let x = g.encode(&[1, 4 + 3, 0, 0]);
        assert!(g.collides(&g.decode(x), 0 /* both forward */));
        let mut rng = Stream::new(1, 0);
        let (y, r, c, _) = g.step(x, 0, &mut rng);
        assert_eq!((y, r, c), (x, -10.0, true));
        assert!(
            !g.collides(&g.decode(x), 3 | (3 << 2)),
            "both staying never collides"
        );
        let goal = g.encode(&[4 * 2, 4 * 5, 0, 0]);
        assert!(g.is_goal(&g.decode(goal)));
    }

    #[test]
    fn successors_sum_to_one_and_keep_cells_distinct() {
        for robots in [2, 3] {
            let g = game(robots, CAMERA);
            for x in 0..g.joint_states {
                let t = g.decode(x);
                if !g.valid(&t) {
                    continue;
                }
                for u in 0..g.joint_actions {
                    let mut s = 0.0;
                    g.for_each_successor(x, u, |y, p| {
                        s += p;
                        assert!(g.valid(&g.decode(y)), "x {x} u {u} -> invalid {y}");
                    });
                    assert!((s - 1.0).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn camera_readings_follow_their_likelihood() {
        let g = game(2, CAMERA);
        let mut rng = Stream::new(7, 0);
        let s = 4 * 1 + 2;
        let n = 200_000;
        let mut counts = vec![0usize; g.s1];
        for _ in 0..n {
            counts[g.observe_robot(s, &mut rng)] += 1;
        }
        for z in 0..g.s1 {
            let want = g.robot_likelihood(s, z);
            let got = counts[z] as f64 / n as f64;
            assert!(
                (got - want).abs() < 0.005,
                "z {z}: frequency {got}, likelihood {want}"
            );
        }
        let total: f64 = (0..g.s1).map(|z| g.robot_likelihood(s, z)).sum();
        assert!((total - 1.0).abs() < 1e-12);
    }
}

mod belief {
    use super::*;

    /// An independent dense Bayes update: the joint kernel built as a matrix from the
    /// single-robot file model, with the collision rule written out again.
    fn brute_force(g: &TeamGame, b: &[f64], u: usize, z: &[u32]) -> Vec<f64> {
        let single = navigation::file_model(&g.map);
        let s1 = g.s1;
        let t1 = |s: usize, a: usize, y: usize| {
            if a == 3 {
                (s == y) as u8 as f64
            } else {
                single.trans(a, s, y)
            }
        };
        let n = g.joint_states;
        let mut post = vec![0.0; n];
        for (x, &bx) in b.iter().enumerate() {
            if bx == 0.0 {
                continue;
            }
            let xs: Vec<usize> = (0..g.robots).map(|i| (x / s1.pow(i as u32)) % s1).collect();
            let acts: Vec<usize> = (0..g.robots).map(|i| (u >> (2 * i)) & 3).collect();
            let cells = |i: usize| -> Vec<usize> {
                (0..s1)
                    .filter(|&y| t1(xs[i], acts[i], y) > 0.0)
                    .map(|y| y / 4)
                    .collect()
            };
            let collide = (0..g.robots)
                .any(|i| (0..i).any(|j| cells(i).iter().any(|c| cells(j).contains(c))));
            for y in 0..n {
                let ys: Vec<usize> = (0..g.robots).map(|i| (y / s1.pow(i as u32)) % s1).collect();
                let p: f64 = if collide {
                    (x == y) as u8 as f64
                } else {
                    (0..g.robots).map(|i| t1(xs[i], acts[i], ys[i])).product()
                };
                post[y] += p * bx;
            }
        }
        for (y, p) in post.iter_mut().enumerate() {
            *p *= g.likelihood(&g.decode(y), z);
        }
        let s: f64 = post.iter().sum();
        post.iter().map(|p| p / s).collect()
    }

    fn run(
        g: &Arc<TeamGame>,
        steps: usize,
        seed: u64,
        mut each: impl FnMut(usize, &[f64], usize, &[u32], &[f64], bool),
    ) {
        let mut rng = Stream::new(seed, 0);
        let mut x = g.start_state();
        let mut b = exact::initial(g);
        for step in 0..steps {
            let u = rng.below(g.joint_actions);
            let (y, _, _, goal) = g.step(x, u, &mut rng);
            if goal {
                x = g.start_state();
                b = exact::initial(g);
                continue;
            }
            let t = g.decode(y);
            let z: Vec<u32> = (0..g.robots)
                .map(|i| g.observe_robot(t[i], &mut rng) as u32)
                .collect();
            let (nb, fell) = exact::update(g, &b, u, &z);
            each(step, &b, u, &z, &nb, fell);
            b = nb;
            x = y;
        }
    }

    #[test]
    fn exact_filter_matches_brute_force() {
        for sensing in [CAMERA, Sensing::Onboard] {
            let g = game(2, sensing);
            run(&g, 40, 3, |step, b, u, z, nb, fell| {
                assert!(!fell);
                let want = brute_force(&g, b, u, z);
                for (i, (a, w)) in nb.iter().zip(&want).enumerate() {
                    assert!(
                        (a - w).abs() <= 1e-12,
                        "step {step} state {i}: filter {a}, brute force {w}, difference {}",
                        a - w
                    );
                }
                let mass: f64 = nb.iter().sum();
                assert!(
                    (mass - 1.0).abs() < 1e-12 && nb.iter().all(|p| p.is_finite() && *p >= 0.0)
                );
            });
        }
    }

    #[test]
    fn three_robots_filter_matches_brute_force() {
        let g = game(3, CAMERA);
        run(&g, 6, 5, |_, b, u, z, nb, _| {
            let want = brute_force(&g, b, u, z);
            assert!(nb.iter().zip(&want).all(|(a, w)| (a - w).abs() <= 1e-12));
        });
    }

    #[test]
    fn zero_likelihood_falls_back_to_the_prediction() {
        let g = game(2, CAMERA);
        let mut b = vec![0.0; g.joint_states];
        b[g.start_state()] = 1.0;
        // Readings of cells far from both robots have zero likelihood.
        let z = [4 * 5 + 0, 4 * 2 + 0];
        let (nb, fell) = exact::update(&g, &b, 15, &z);
        assert!(fell);
        assert!(nb.iter().all(|p| p.is_finite()));
        let pred = exact::predict(&g, &b, 15);
        assert!(nb.iter().zip(&pred).all(|(a, p)| (a - p).abs() < 1e-12));
        let mut cpu = CpuBackend::new(g.clone(), 1);
        cpu.filter(&[15], &[z[0] as u32, z[1] as u32], &[false], None);
        assert!(cpu.belief(0).iter().all(|e| e.1.is_finite()));
    }

    /// The f32 batched CPU backend against the f64 reference, several environments at once.
    #[test]
    fn f32_batch_agrees_with_f64_reference() {
        for sensing in [CAMERA, Sensing::Onboard] {
            let g = game(2, sensing);
            let e = 5;
            let mut cpu = CpuBackend::new(g.clone(), e);
            let mut refs: Vec<Vec<f64>> = vec![exact::initial(&g); e];
            let mut xs = vec![g.start_state(); e];
            let mut rngs: Vec<Stream> = (0..e).map(|i| Stream::new(11, i as u64)).collect();
            for step in 0..30 {
                let mut us = vec![0u32; e];
                let mut obs = vec![0u32; e * 2];
                let mut skip = vec![false; e];
                for i in 0..e {
                    let u = rngs[i].below(g.joint_actions);
                    let (y, _, _, goal) = g.step(xs[i], u, &mut rngs[i]);
                    us[i] = u as u32;
                    skip[i] = goal;
                    let t = g.decode(y);
                    for r in 0..2 {
                        obs[i * 2 + r] = g.observe_robot(t[r], &mut rngs[i]) as u32;
                    }
                    xs[i] = y;
                }
                cpu.filter(&us, &obs, &skip, None);
                for i in 0..e {
                    if skip[i] {
                        xs[i] = g.start_state();
                        refs[i] = exact::initial(&g);
                        cpu.reset(&[i]);
                        continue;
                    }
                    refs[i] = exact::update(&g, &refs[i], us[i] as usize, &obs[i * 2..i * 2 + 2]).0;
                    let mut got = vec![0.0; g.joint_states];
                    for (x, p) in cpu.belief(i) {
                        got[x] = p;
                    }
                    let mass: f64 = got.iter().sum();
                    assert!((mass - 1.0).abs() < 1e-5, "mass {mass}");
                    for (x, (a, w)) in got.iter().zip(&refs[i]).enumerate() {
                        let tol = 1e-5 + 1e-4 * w.abs();
                        assert!(
                            (a - w).abs() <= tol,
                            "step {step} env {i} state {x}: f32 {a}, f64 {w}, difference {}",
                            a - w
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn q_values_and_updates_use_the_belief() {
        let g = game(2, CAMERA);
        let mut cpu = CpuBackend::new(g.clone(), 2);
        let na = g.joint_actions;
        let theta: Vec<f32> = (0..g.joint_states * na).map(|k| (k % 7) as f32).collect();
        let mut q = vec![0.0; 2 * na];
        cpu.set_theta(&theta);
        cpu.observe(0.0, &mut q, &mut vec![0; 2], None);
        let b0 = exact::initial(&g);
        for u in 0..na {
            let want: f64 = (0..g.joint_states)
                .map(|x| b0[x] * theta[x * na + u] as f64)
                .sum();
            assert!(
                (q[u] as f64 - want).abs() < 1e-3,
                "u {u}: {} vs {want}",
                q[u]
            );
        }
        // One summed update over two environments in the initial belief.
        cpu.set_theta(&vec![0.0f32; g.joint_states * na]);
        cpu.filter(&[0, 0], &[0, 0, 0, 0], &[true, true], None);
        cpu.learn(UpdateForm::SemiGradient, &[5, 5], &[1.0, 2.0], &[0.0, 0.0]);
        let th = cpu.theta();
        let x = (0..g.joint_states).find(|&x| b0[x] > 0.0).unwrap();
        assert!((th[x * na + 5] as f64 - 3.0 * b0[x]).abs() < 1e-6);
    }
}

mod history {
    use super::*;

    fn random_key(rng: &mut Stream, states: u32) -> BeliefKey {
        let len = 1 + rng.below(caql::history::KEY_LEN);
        let mut pairs: Vec<(u32, f32)> = Vec::new();
        while pairs.len() < len {
            let x = rng.below(states as usize) as u32;
            if !pairs.iter().any(|p| p.0 == x) {
                // Coarse values so that equal distances (ties) really occur.
                pairs.push((x, (1 + rng.below(8)) as f32 / 8.0));
            }
        }
        BeliefKey::from_pairs(pairs)
    }

    #[test]
    fn index_answers_equal_a_full_scan() {
        for metric in [Metric::L2, Metric::L1] {
            let mut rng = Stream::new(5, 0);
            let mut h = History::new(700, metric);
            for t in 0..2000u64 {
                h.push(Play {
                    key: random_key(&mut rng, 30),
                    action: rng.below(16) as u32,
                    time: t / 3,
                });
                if t % 97 == 0 || t > 1900 {
                    let q = random_key(&mut rng, 30);
                    for m in [1, 12, 40] {
                        assert_eq!(
                            h.nearest(&q, m),
                            h.nearest_scan(&q, m),
                            "metric {metric:?} t {t} m {m}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_million_plays_stay_fast_and_exact() {
        let mut rng = Stream::new(9, 0);
        let mut h = History::new(1_000_000, Metric::L2);
        for t in 0..1_000_000u64 {
            let mut pairs = vec![(rng.below(5000) as u32, 0.5 + rng.uniform() as f32 * 0.4)];
            let other = (pairs[0].0 + 1 + rng.below(3) as u32, 0.05f32);
            pairs.push(other);
            h.push(Play {
                key: BeliefKey::from_pairs(pairs),
                action: 0,
                time: t,
            });
        }
        let started = std::time::Instant::now();
        let queries: Vec<BeliefKey> = (0..2000)
            .map(|_| {
                BeliefKey::from_pairs([(rng.below(5000) as u32, 0.5 + rng.uniform() as f32 * 0.4)])
            })
            .collect();
        let answers: Vec<_> = queries.iter().map(|q| h.nearest(q, 12)).collect();
        eprintln!("2000 queries over 10^6 plays: {:?}", started.elapsed());
        for (q, a) in queries.iter().zip(&answers).take(20) {
            assert_eq!(*a, h.nearest_scan(q, 12));
        }
    }
}

mod bap_games {
    use super::*;

    /// Payoff tables of two-agent, three-action matrix games; D is the set of optimal joint actions.
    fn optimal_set(payoff: [[f64; 3]; 3]) -> Vec<bool> {
        let max = payoff
            .iter()
            .flatten()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        (0..9).map(|u| payoff[u % 3][u / 3] == max).collect()
    }

    const PENALTY: [[f64; 3]; 3] = [[10.0, 0.0, -10.0], [0.0, 2.0, 0.0], [-10.0, 0.0, 10.0]];
    const CLIMBING: [[f64; 3]; 3] = [[11.0, -30.0, 0.0], [-30.0, 7.0, 6.0], [0.0, 0.0, 5.0]];
    /// Both (a, a) and (a, b) are optimal: not strict equilibria of the virtual game.
    const WEAK: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];

    /// Plays `steps` rounds; returns the joint actions played.
    fn play(in_d: &[bool], seed: u64, biased: bool, steps: usize) -> Vec<u32> {
        let space = JointSpace { agents: 2, own: 3 };
        let (m, k) = (12, 3);
        let mut rngs = [Stream::new(seed, 1), Stream::new(seed, 2)];
        let mut hist: Vec<(u32, u64)> = Vec::new();
        let mut out = Vec::new();
        for t in 0..steps as u64 {
            let recent: Vec<(u32, u64)> = hist.iter().rev().take(m).copied().collect();
            let mut u = 0;
            for (i, rng) in rngs.iter_mut().enumerate() {
                let d = Decision {
                    space,
                    agent: i,
                    plays: &recent,
                    m,
                    k,
                    in_d,
                };
                let a = if biased {
                    bap::bap(&d, rng)
                } else {
                    bap::adaptive_play(&d, rng)
                };
                u = space.with_part(u, i, a);
            }
            hist.push((u, t));
            out.push(u);
        }
        out
    }

    fn locks(played: &[u32], in_d: &[bool], after: usize) -> bool {
        let tail = &played[after..];
        in_d[tail[0] as usize] && tail.iter().all(|&u| u == tail[0])
    }

    #[test]
    fn bap_locks_onto_one_optimal_joint_action_in_every_seed() {
        for (name, game) in [("penalty", PENALTY), ("climbing", CLIMBING), ("weak", WEAK)] {
            let d = optimal_set(game);
            for seed in 0..100 {
                let p = play(&d, seed, true, 600);
                assert!(
                    locks(&p, &d, 300),
                    "{name} seed {seed}: BAP did not lock on ({:?})",
                    &p[300..320]
                );
            }
        }
    }

    #[test]
    fn adaptive_play_without_the_bias_does_not_always_lock() {
        let d = optimal_set(WEAK);
        let failures = (0..100)
            .filter(|&seed| !locks(&play(&d, seed, false, 600), &d, 300))
            .count();
        assert!(
            failures > 0,
            "AP locked on in all 100 seeds of a game with weak optima"
        );
    }

    #[test]
    fn k_above_m_over_n_plus_2_is_refused() {
        assert!(bap::check_k(3, 12, 2).is_ok());
        assert!(bap::check_k(4, 12, 2).unwrap_err().contains("m/(N+2)"));
        let e = Config::from_text(None, "x", &["abap.k=5".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("abap.k"), "{e}");
    }

    /// ABAP on a small continuous-state team game: beliefs drift, D has two optimal joint actions.
    #[test]
    fn abap_coordinates_on_a_continuous_state_game() {
        let space = JointSpace { agents: 2, own: 2 };
        let in_d = [true, false, false, true]; // (0,0) and (1,1)
        let mut h = History::new(5000, Metric::L2);
        let mut rngs = [Stream::new(3, 1), Stream::new(3, 2)];
        let mut env = Stream::new(3, 0);
        let mut coordinated = 0;
        for t in 0..3000u64 {
            let b = env.uniform() as f32;
            let key = BeliefKey::from_pairs([(0, b), (1, 1.0 - b)]);
            let near: Vec<(u32, u64)> = h
                .nearest(&key, 12)
                .into_iter()
                .map(|n| (h.play(n.slot).action, h.play(n.slot).time))
                .collect();
            let mut u = 0;
            for (i, rng) in rngs.iter_mut().enumerate() {
                u = space.with_part(
                    u,
                    i,
                    bap::bap(
                        &Decision {
                            space,
                            agent: i,
                            plays: &near,
                            m: 12,
                            k: 3,
                            in_d: &in_d,
                        },
                        rng,
                    ),
                );
            }
            if t >= 2000 {
                coordinated += in_d[u as usize] as usize;
            }
            h.push(Play {
                key,
                action: u,
                time: t,
            });
        }
        // Independent uniform picks from D would coordinate on about half of the steps.
        assert!(
            coordinated >= 970,
            "ABAP coordinated on only {coordinated} of the last 1000 steps"
        );
    }
}

mod config {
    use super::*;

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
            ("mit", include_str!("../configs/mit.toml")),
            ("cmu", include_str!("../configs/cmu.toml")),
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
}

mod learning {
    use super::*;
    use caql::config::Method;
    use caql::learn::train;

    fn cfg(method: Method) -> Config {
        let mut c = Config::default();
        c.learn.method = method;
        c.learn.transitions = 2000;
        c.learn.envs = 4;
        c.learn.log_every = 500;
        c.abap.history = 500;
        c.eval.trials = 20;
        c.eval.horizon = 30;
        c
    }

    #[test]
    fn same_seed_same_result_whatever_the_threads() {
        let g = game(2, CAMERA);
        let c = cfg(Method::Caql);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap());
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap());
        assert!(
            one.theta
                .iter()
                .zip(&two.theta)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert_eq!(
            one.curve
                .iter()
                .map(|r| (r.total_reward, r.successes))
                .collect::<Vec<_>>(),
            two.curve
                .iter()
                .map(|r| (r.total_reward, r.successes))
                .collect::<Vec<_>>()
        );
        let mut c3 = c.clone();
        c3.learn.seed = 2;
        let other = train::train(&c3, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
        assert!(
            other.theta != one.theta,
            "another seed must give another run"
        );
    }

    #[test]
    fn every_method_trains_and_evaluates() {
        let g = game(2, CAMERA);
        for m in Method::ALL {
            let c = cfg(m);
            let t = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
            assert!(t.theta.iter().all(|v| v.is_finite()));
            let s = train::evaluate(
                &c,
                &g,
                m,
                &t.theta,
                &t.history,
                t.transitions,
                &Device::Cpu,
                &mut |_, _| {},
            )
            .unwrap();
            assert_eq!(s.trials, 20);
            assert!(s.mean_return.is_finite() && (0.0..=1.0).contains(&s.success));
        }
    }

    #[test]
    fn qmdp_reaches_the_goal_on_a_small_map() {
        let g = game(2, CAMERA);
        let c = cfg(Method::Qmdp);
        let q = train::qmdp(&g);
        let s = train::evaluate(
            &c,
            &g,
            Method::Qmdp,
            &q,
            &History::new(1, Metric::L2),
            0,
            &Device::Cpu,
            &mut |_, _| {},
        )
        .unwrap();
        assert!(s.success >= 0.9, "QMDP success {}", s.success);
    }

    #[test]
    fn checkpoint_round_trip_and_corruption() {
        let g = game(2, CAMERA);
        let t = train::train(&cfg(Method::Caql), &g, &Device::Cpu, &mut |_, _| {}).unwrap();
        let header = caql::checkpoint::Header {
            scenario: "small".into(),
            method: "caql".into(),
            joint_states: g.joint_states,
            joint_actions: g.joint_actions,
            transitions: t.transitions,
            history_capacity: t.history.capacity(),
            metric: Metric::L2,
            plays: t.history.len(),
        };
        let bytes = caql::checkpoint::encode(&header, &t.theta, &t.history);
        let (h2, th2, hist2) = caql::checkpoint::decode(&bytes, Path::new("p.bin")).unwrap();
        assert_eq!(h2, header);
        assert_eq!(th2, t.theta);
        assert_eq!(
            hist2.in_order().collect::<Vec<_>>(),
            t.history.in_order().collect::<Vec<_>>()
        );
        for cut in [0, 10, bytes.len() / 2, bytes.len() - 1] {
            let e = caql::checkpoint::decode(&bytes[..cut], Path::new("p.bin"))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("p.bin"), "{e}");
        }
        let mut bad = bytes.clone();
        bad[bytes.len() / 2] ^= 1;
        assert!(
            caql::checkpoint::decode(&bad, Path::new("p.bin"))
                .unwrap_err()
                .to_string()
                .contains("checksum")
        );
        let mut v2 = bytes.clone();
        v2[8] = 9;
        assert!(
            caql::checkpoint::decode(&v2, Path::new("p.bin"))
                .unwrap_err()
                .to_string()
                .contains("version")
        );
    }
}

mod cli {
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
}

mod shaders {
    use caql::gpu::{ALL_KERNELS, Access};
    use caql::kernels::layout::{KeyEntry, Params, Pred};

    fn module(spec: &caql::gpu::KernelSpec) -> (naga::Module, naga::valid::ModuleInfo) {
        let src = spec.wgsl();
        let m = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| {
            panic!("{}: {}", spec.name, e.emit_to_string(&src));
        });
        let info = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&m)
        .unwrap_or_else(|e| panic!("{}: {}", spec.name, e.emit_to_string(&src)));
        (m, info)
    }

    #[test]
    fn every_kernel_validates_and_its_bindings_match_the_rust_table() {
        for spec in ALL_KERNELS {
            let (m, _) = module(spec);
            let mut seen = vec![false; spec.bindings.len()];
            for (_, g) in m.global_variables.iter() {
                let Some(rb) = &g.binding else { continue };
                assert_eq!(rb.group, 0, "{}: group", spec.name);
                let i = rb.binding as usize;
                assert!(
                    i < spec.bindings.len(),
                    "{}: binding {i} not in the table",
                    spec.name
                );
                let access = match g.space {
                    naga::AddressSpace::Uniform => Access::Uniform,
                    naga::AddressSpace::Storage { access } => {
                        if access.contains(naga::StorageAccess::STORE) {
                            Access::ReadWrite
                        } else {
                            Access::Read
                        }
                    }
                    other => panic!("{}: binding {i} in {other:?}", spec.name),
                };
                assert_eq!(
                    access, spec.bindings[i],
                    "{}: binding {i} ({:?})",
                    spec.name, g.name
                );
                seen[i] = true;
            }
            assert!(
                seen.iter().all(|&s| s),
                "{}: table has bindings the shader lacks",
                spec.name
            );
            for ep in spec.entry_points {
                assert!(
                    m.entry_points.iter().any(|e| e.name == *ep),
                    "{}: no entry point {ep}",
                    spec.name
                );
            }
        }
    }

    #[test]
    fn wgsl_structs_have_the_size_of_their_rust_mirrors() {
        let (m, _) = module(&caql::gpu::BELIEF_PREDICT);
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(m.to_ctx()).unwrap();
        let size_of = |name: &str| {
            let (h, _) = m
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no WGSL struct {name}"));
            layouter[h].size as usize
        };
        assert_eq!(size_of("Params"), std::mem::size_of::<Params>());
        assert_eq!(size_of("Pred"), std::mem::size_of::<Pred>());
        assert_eq!(size_of("KeyEntry"), std::mem::size_of::<KeyEntry>());
        // Field offsets of Params, in declaration order.
        let (h, _) = m
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("Params"))
            .unwrap();
        let naga::TypeInner::Struct { members, .. } = &m.types[h].inner else {
            panic!("Params is a struct")
        };
        assert_eq!(members.len(), std::mem::size_of::<Params>() / 4);
        for (i, mem) in members.iter().enumerate() {
            assert_eq!(mem.offset as usize, 4 * i, "Params.{:?}", mem.name);
        }
    }
}
