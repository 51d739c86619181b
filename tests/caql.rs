//! caql's integration tests, one binary. Tests that read the benchmark `.POMDP` files find
//! them through `CAQL_BENCHMARKS` (set by `.ci/run`); elsewhere they print that they were
//! skipped, unless `CAQL_REQUIRE_BENCHMARKS=1`, which makes a missing folder a failure.

use caql::backend::{Backend, Device, StepSize, UpdateForm};
use caql::belief::{exact, sparse::CpuBackend};
use caql::config::Config;
use caql::history::{BeliefKey, History, Metric, Play};
use caql::learn::bap::{self, Decision, JointSpace, Uninformed};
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
    fn no_scenario_parks_a_robot_in_the_other_ones_way() {
        // The leader (A) resting on its goal cell must not lie on the follower's path, nor within
        // reach (two cells ahead) of any of its forward moves: the collision rule would then
        // block the follower for good, and only A leaving its goal again could free it.
        for s in &scenario::SCENARIOS {
            let m = scenario::load_map(s.id).unwrap();
            let (home, mover) = (0, 1);
            let parked = m.robots[home].goal;
            let path = m
                .shortest_path(m.robots[mover].start, m.robots[mover].goal)
                .unwrap();
            for w in path.windows(2) {
                let d = (0..4).find(|&d| m.next(w[0], d) == Some(w[1])).unwrap();
                assert!(
                    w[1] != parked && m.next(w[1], d) != Some(parked),
                    "{}: robot {mover}'s move {} -> {} can reach robot {home}'s goal {parked}",
                    s.id,
                    w[0],
                    w[1]
                );
            }
        }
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
    game_on(small_map(), robots, sensing)
}

fn game_on(map: Map, robots: usize, sensing: Sensing) -> Arc<TeamGame> {
    Arc::new(TeamGame::new(map, robots, sensing, 0.95, 1 << 30).unwrap())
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
        cpu.learn(
            UpdateForm::SemiGradient,
            StepSize::InCoeff,
            &[5, 5],
            &[1.0, 2.0],
            &[0.0, 0.0],
        );
        let th = cpu.theta();
        let x = (0..g.joint_states).find(|&x| b0[x] > 0.0).unwrap();
        assert!((th[x * na + 5] as f64 - 3.0 * b0[x]).abs() < 1e-6);
        assert!(
            cpu.visits().iter().all(|&n| n == 0.0),
            "InCoeff counts nothing"
        );
    }

    /// Per-entry step sizes: each entry counts the belief mass it is updated with, and its step
    /// is `alpha0 (1 + n / scale)^(-power)` with its own n, this update's share included, in
    /// environment order; an entry seldom updated keeps a larger step than a common one.
    #[test]
    fn visit_counted_step_sizes_follow_each_entry() {
        let g = game(2, CAMERA);
        let na = g.joint_actions;
        let step = StepSize::Visits {
            alpha0: 0.5,
            scale: 4.0,
            power: 0.6,
        };
        let alpha = |n: f64| 0.5 * (1.0 + n / 4.0).powf(-0.6);
        let b0 = exact::initial(&g);
        let x = (0..g.joint_states).find(|&x| b0[x] > 0.0).unwrap();
        for form in [UpdateForm::SemiGradient, UpdateForm::SoftAggregation] {
            let mut cpu = CpuBackend::new(g.clone(), 2);
            cpu.set_theta(&vec![1.0f32; g.joint_states * na]);
            cpu.filter(&[0, 0], &[0, 0, 0, 0], &[true, true], None);
            // Two environments in the initial belief: joint action 5 twice, then 5 and 6.
            let (mut want5, mut want6, mut n) = (1.0f64, 1.0f64, 0.0f64);
            for (round, acts) in [[5u32, 5], [5, 6]].iter().enumerate() {
                let (coeff, target) = match form {
                    UpdateForm::SemiGradient => ([2.0f32, -1.0], [0.0f32, 0.0]),
                    UpdateForm::SoftAggregation => ([1.0, 1.0], [3.0, 7.0]),
                };
                cpu.learn(form, step, acts, &coeff, &target);
                let mut add = [0.0f64; 2];
                for e in 0..2 {
                    let k = acts[e] as usize - 5;
                    let count = if k == 0 {
                        n += b0[x];
                        n
                    } else {
                        b0[x]
                    };
                    let before = if k == 0 { want5 } else { want6 };
                    add[k] += alpha(count)
                        * b0[x]
                        * match form {
                            UpdateForm::SemiGradient => coeff[e] as f64,
                            UpdateForm::SoftAggregation => target[e] as f64 - before,
                        };
                    if form == UpdateForm::SemiGradient {
                        // Each environment's update lands before the next one's.
                        if k == 0 {
                            want5 += std::mem::take(&mut add[0]);
                        } else {
                            want6 += std::mem::take(&mut add[1]);
                        }
                    }
                }
                want5 += add[0];
                want6 += add[1];
                let th = cpu.theta();
                let v = cpu.visits();
                let what = format!("{form:?} round {round}");
                assert!((v[x * na + 5] as f64 - n).abs() < 1e-7, "{what}: count");
                assert!(
                    (th[x * na + 5] as f64 - want5).abs() < 1e-6,
                    "{what}: theta 5"
                );
                assert!(
                    (th[x * na + 6] as f64 - want6).abs() < 1e-6,
                    "{what}: theta 6"
                );
                assert_eq!(v[x * na + 7], 0.0, "{what}: an action not played counts 0");
            }
            // Three updates on entry 5 against one on entry 6: 5's step is now the smaller.
            let v = cpu.visits();
            assert!(step.alpha(v[x * na + 5]) < step.alpha(v[x * na + 6]));
        }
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
    fn play(
        in_d: &[bool],
        seed: u64,
        biased: bool,
        uninformed: Uninformed,
        steps: usize,
    ) -> Vec<u32> {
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
                    uninformed,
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
            for uninformed in [Uninformed::Any, Uninformed::OwnPartOfD] {
                for seed in 0..100 {
                    let p = play(&d, seed, true, uninformed, 600);
                    assert!(
                        locks(&p, &d, 300),
                        "{name} {uninformed:?} seed {seed}: BAP did not lock on ({:?})",
                        &p[300..320]
                    );
                }
            }
        }
    }

    #[test]
    fn adaptive_play_without_the_bias_does_not_always_lock() {
        let d = optimal_set(WEAK);
        let failures = (0..100)
            .filter(|&seed| !locks(&play(&d, seed, false, Uninformed::Any, 600), &d, 300))
            .count();
        assert!(
            failures > 0,
            "AP locked on in all 100 seeds of a game with weak optima"
        );
    }

    /// Samples that no member of D completes leave every action at payoff 0: `any` then draws
    /// from all own actions, `own-part-of-d` only from the parts that members of D use.
    #[test]
    fn uninformed_samples_fall_back_as_configured() {
        let space = JointSpace { agents: 2, own: 3 };
        let mut in_d = vec![false; 9];
        in_d[space.with_part(space.with_part(0, 0, 2), 1, 1) as usize] = true; // (2, 1)
        let plays: Vec<(u32, u64)> = (0..12).map(|t| (0u32, t)).collect(); // others always 0
        let mut seen = [[0usize; 3]; 2];
        for (n, uninformed) in [Uninformed::Any, Uninformed::OwnPartOfD]
            .into_iter()
            .enumerate()
        {
            let mut rng = Stream::new(9, n as u64);
            for _ in 0..300 {
                let d = Decision {
                    space,
                    agent: 0,
                    plays: &plays,
                    m: 12,
                    k: 3,
                    in_d: &in_d,
                    uninformed,
                };
                seen[n][bap::bap(&d, &mut rng)] += 1;
            }
        }
        assert!(seen[0].iter().all(|&c| c > 50), "any: {:?}", seen[0]);
        assert_eq!(seen[1], [0, 0, 300], "own-part-of-d");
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
        for uninformed in [Uninformed::Any, Uninformed::OwnPartOfD] {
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
                                uninformed,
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
                "ABAP ({uninformed:?}) coordinated on only {coordinated} of the last 1000 steps"
            );
        }
    }
}

mod config {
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
            // At 1/2 or above, delta_t would shrink too fast for SPEC's condition.
            ("learn.delta_power=0.5", "--set learn.delta_power:"),
        ] {
            let e = Config::from_text(None, "c.toml", &[set.into()])
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(key), "{set}: {e}");
        }
        let e = Config::from_text(Some("[game]\nrobots = 0\n"), "c.toml", &[])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml: game.robots:"), "{e}");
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
    fn the_episode_limit_restarts_learning_without_counting_a_goal() {
        let g = game(2, CAMERA);
        let mut c = cfg(Method::Caql);
        c.learn.init = caql::config::Init::Constant;
        c.learn.theta0 = 0.0;
        let last = |c: &Config| {
            let t = train::train(c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
            *t.curve.last().unwrap()
        };
        c.learn.episode_limit = 0;
        let free = last(&c);
        assert_eq!(
            free.episodes, free.successes,
            "with no limit only a goal ends an episode"
        );
        c.learn.episode_limit = 1;
        let every = last(&c);
        assert_eq!(
            every.episodes, every.transitions,
            "a limit of 1 ends every episode"
        );
        assert!(
            every.successes < every.episodes,
            "a restart at the limit is not a goal: {every:?}"
        );
        c.learn.episode_limit = 7;
        let seven = last(&c);
        let steps = seven.transitions / c.learn.envs as u64;
        // At least one end per 7 steps in each environment, and goals still counted as goals.
        assert!(
            seven.episodes >= (steps / 7) * c.learn.envs as u64,
            "{seven:?}"
        );
        assert!(seven.successes <= seven.episodes);
    }

    /// A theta whose argmax is `u` at every belief.
    fn argmax_everywhere(g: &TeamGame, u: usize) -> Vec<f32> {
        let na = g.joint_actions;
        (0..g.joint_states * na)
            .map(|i| if i % na == u { 10.0 } else { 0.0 })
            .collect()
    }

    /// The protocol's evaluation of `theta` under `method`'s rule, with an empty history.
    fn evaluate_rule(g: &Arc<TeamGame>, method: Method, theta: &[f32]) -> train::EvalStats {
        let h = History::new(1, Metric::L2);
        train::evaluate(
            &cfg(method),
            g,
            method,
            theta,
            &h,
            0,
            &Device::Cpu,
            &mut |_, _| {},
        )
        .unwrap()
    }

    #[test]
    fn evaluation_counts_the_trials_whose_first_move_collides() {
        // ISR*'s robot B starts right behind A, as on every shipped map.
        let g = game_on(scenario::load_map("isr").unwrap(), 2, CAMERA);
        let start = g.decode(g.start_state());
        let na = g.joint_actions;
        let colliding = (0..na)
            .find(|&u| g.collides(&start, u))
            .expect("B starts one move behind A");
        let safe = (0..na).find(|&u| !g.collides(&start, u)).unwrap();
        // Central plays the everywhere-argmax on every first step.
        let first = |u: usize| evaluate_rule(&g, Method::Central, &argmax_everywhere(&g, u));
        let bad = first(colliding);
        assert_eq!(bad.first_step_collisions, 1.0, "{bad:?}");
        assert!(bad.collisions_per_trial >= 1.0, "{bad:?}");
        let good = first(safe);
        assert_eq!(good.first_step_collisions, 0.0, "{good:?}");
    }

    #[test]
    fn evaluation_counts_the_failed_trials_that_stall() {
        let g = game(2, CAMERA);
        let na = g.joint_actions;
        let start = g.decode(g.start_state());
        let stays = |u: usize| {
            !g.collides(&start, u)
                && (0..2).all(|r| {
                    let m = g.robot_moves(start[r], g.action_of(u, r));
                    m.len == 1 && m.to[0] as usize == start[r]
                })
        };
        let wait = (0..na)
            .find(|&u| stays(u))
            .expect("a joint action that waits");
        // Waiting is the argmax at every belief: every trial sits at the start to the end.
        let stuck = evaluate_rule(&g, Method::Central, &argmax_everywhere(&g, wait));
        assert_eq!(
            (stuck.success, stuck.stalled_failures),
            (0.0, 1.0),
            "{stuck:?}"
        );
        let s = evaluate_rule(&g, Method::Qmdp, &train::qmdp(&g));
        assert!(
            s.stalled_failures <= 1.0 - s.success && s.stalled_failures < 0.05,
            "{s:?}"
        );
    }

    #[test]
    fn qmdp_reaches_the_goal_on_a_small_map() {
        let g = game(2, CAMERA);
        let s = evaluate_rule(&g, Method::Qmdp, &train::qmdp(&g));
        assert!(s.success >= 0.9, "QMDP success {}", s.success);
    }

    #[test]
    fn the_relaxed_start_bounds_the_team_optimum_from_above() {
        // Optimism is what keeps exploration going; a table below Q* anywhere would be a bug.
        for robots in [1, 2] {
            let g = game(robots, CAMERA);
            let q = train::qmdp(&g);
            let na = g.joint_actions;
            let tables = [
                ("relaxed", caql::learn::init::relaxed_theta(&g)),
                ("solo", caql::learn::init::solo_theta(&g)),
            ];
            for (name, h) in &tables {
                let mut tight = 0;
                for x in (0..g.joint_states).filter(|&x| g.valid(&g.decode(x))) {
                    for u in 0..na {
                        let (hv, qv) = (h[x * na + u] as f64, q[x * na + u] as f64);
                        assert!(
                            hv >= qv - 1e-3,
                            "{robots} robots, {name}, x {x} u {u}: {hv} < Q* {qv} (diff {})",
                            qv - hv
                        );
                        tight += ((hv - qv).abs() < 1e-3) as usize;
                    }
                }
                // One robot alone is no relaxation at all: the table is Q* itself.
                if robots == 1 {
                    assert_eq!(tight, g.valid_joint_states() * na, "{name}");
                }
            }
            // Each robot alone knows less than the team without collisions.
            let (relaxed, solo) = (&tables[0].1, &tables[1].1);
            assert!(relaxed.iter().zip(solo).all(|(r, s)| *r <= *s + 1e-3));
        }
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
            resume: None,
            visits: false,
        };
        let counts: Vec<f32> = (0..t.theta.len()).map(|k| k as f32 * 0.5).collect();
        for visits in [None, Some(&counts[..])] {
            let bytes = caql::checkpoint::encode(&header, &t.theta, visits, &t.history);
            let back = caql::checkpoint::decode(&bytes, Path::new("p.bin")).unwrap();
            assert_eq!(back.header.visits, visits.is_some());
            assert_eq!(
                back.header,
                caql::checkpoint::Header {
                    visits: visits.is_some(),
                    ..header.clone()
                }
            );
            assert_eq!(back.theta, t.theta);
            assert_eq!(back.visits.as_deref(), visits);
            assert_eq!(
                back.history.in_order().collect::<Vec<_>>(),
                t.history.in_order().collect::<Vec<_>>()
            );
        }
        let bytes = caql::checkpoint::encode(&header, &t.theta, Some(&counts), &t.history);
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

/// Each WGSL kernel against its CPU twin on the same buffers, then the GPU backend against the
/// CPU backend. Without an adapter these print that they were skipped, unless
/// `CAQL_REQUIRE_GPU=1` (set by `.ci/run`, which installs lavapipe) makes that a failure.
mod gpu_kernels {
    use super::*;
    use bytemuck::cast_slice;
    use caql::gpu::{self, Gpu, KernelSpec, harness};
    use caql::kernels::layout::{KEY_LEN, KeyEntry, Params, Tables};
    use caql::kernels::{
        belief_key, belief_normalise, belief_predict, belief_reset, q_values, theta_update,
        virtual_game,
    };
    use std::sync::OnceLock;

    const SENTINEL: f32 = -7777.0;
    const SENTINEL_U: u32 = 0xDEAD_BEEF;

    fn device() -> Option<Arc<Gpu>> {
        static G: OnceLock<Option<Arc<Gpu>>> = OnceLock::new();
        let g = G.get_or_init(|| Gpu::open(false).expect("opening the adapter").map(Arc::new));
        if g.is_none() {
            if std::env::var("CAQL_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("CAQL_REQUIRE_GPU=1 but no GPU adapter was found");
            }
            eprintln!(
                "skipped: no GPU adapter (Mesa's lavapipe provides one: mesa-vulkan-drivers)"
            );
        }
        g.clone()
    }

    /// |actual - expected| <= abs + rel * |expected| everywhere, or the first offender.
    fn close(what: &str, got: &[f32], want: &[f32], rel: f32, abs: f32) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            let d = (g - w).abs();
            assert!(
                g.is_finite() == w.is_finite() && (d <= abs + rel * w.abs() || g == w),
                "{what}: index {i}: actual {g}, expected {w}, difference {d}"
            );
        }
    }

    struct Case {
        name: String,
        p: Params,
        tb: Tables,
        beliefs: Vec<f32>,
        actions: Vec<u32>,
        obs: Vec<u32>,
        skip: Vec<u32>,
        reset: Vec<u32>,
        theta: Vec<f32>,
        coeff: Vec<f32>,
        target: Vec<f32>,
    }

    fn case(name: &str, game: Arc<TeamGame>, e: usize, seed: u64) -> Case {
        let mut rng = Stream::new(seed, 0);
        let p = Params::new(&game, e);
        let tb = Tables::new(&game);
        let (j, na, n) = (p.j(), p.u(), p.n());
        let valid: Vec<usize> = (0..j).filter(|&x| game.valid(&game.decode(x))).collect();
        let mut beliefs = vec![0.0f32; e * j];
        let mut obs = vec![0u32; e * n];
        for env in 0..e {
            let b = &mut beliefs[env * j..(env + 1) * j];
            let truth = valid[rng.below(valid.len())];
            if env % 4 == 0 {
                b.copy_from_slice(&tb.initial);
            } else {
                let k = 1 + rng.below(40);
                let mut mass = 0.0;
                for _ in 0..k {
                    let x = if rng.uniform() < 0.5 {
                        truth
                    } else {
                        valid[rng.below(valid.len())]
                    };
                    let w = rng.uniform() as f32 + 0.01;
                    b[x] += w;
                    mass += w;
                }
                b.iter_mut().for_each(|v| *v /= mass);
            }
            let t = game.decode(truth);
            for i in 0..n {
                obs[env * n + i] = game.observe_robot(t[i], &mut rng) as u32;
            }
        }
        Case {
            name: format!("{name} E={e}"),
            actions: (0..e).map(|_| rng.below(na) as u32).collect(),
            skip: (0..e).map(|i| (i % 7 == 3) as u32).collect(),
            reset: (0..e).map(|i| (i % 5 == 1) as u32).collect(),
            theta: (0..j * na)
                .map(|_| (rng.uniform() as f32 - 0.5) * 10.0)
                .collect(),
            coeff: (0..e)
                .map(|i| {
                    if i % 3 == 0 {
                        0.0
                    } else {
                        rng.uniform() as f32 - 0.5
                    }
                })
                .collect(),
            target: (0..e).map(|_| rng.uniform() as f32 * 20.0 - 10.0).collect(),
            obs,
            beliefs,
            p,
            tb,
        }
    }

    fn cases() -> Vec<Case> {
        let mut v: Vec<Case> = [1, 63, 64, 65, 4097]
            .iter()
            .map(|&e| case("small", game(2, CAMERA), e, e as u64))
            .collect();
        v.push(case("small, 3 robots", game(3, CAMERA), 65, 3));
        v.push(case("small, onboard", game(2, Sensing::Onboard), 64, 4));
        let mit = game_on(scenario::load_map("mit").unwrap(), 2, CAMERA);
        v.push(case("MIT", mit, 256, 5));
        v
    }

    fn run(g: &Gpu, spec: &KernelSpec, entry: usize, c: &Case, bufs: &[&[u8]]) -> Vec<Vec<u8>> {
        harness::run(g, spec, entry, bufs, (spec.grid)(&c.p), 0).0
    }

    fn f32s(b: &[u8], n: usize) -> Vec<f32> {
        cast_slice::<u8, f32>(b)[..n].to_vec()
    }
    fn u32s(b: &[u8], n: usize) -> Vec<u32> {
        cast_slice::<u8, u32>(b)[..n].to_vec()
    }

    #[test]
    fn belief_predict_and_normalise_match_their_twins() {
        let Some(g) = device() else { return };
        let g = &*g;
        for c in cases() {
            let (e, j, b) = (c.p.e(), c.p.j(), c.p.blocks as usize);
            let mut want = vec![0.0f32; e * j];
            let mut part = vec![0.0f32; e * b];
            belief_predict::belief_predict(
                &c.p, &c.tb, &c.actions, &c.obs, &c.skip, &c.beliefs, &mut want, &mut part,
            );
            let out0 = vec![SENTINEL; e * j];
            let part0 = vec![SENTINEL; e * b];
            let model: [&[u8]; 5] = [
                bytemuck::bytes_of(&c.p),
                cast_slice(&c.tb.pre_start),
                cast_slice(&c.tb.pre),
                cast_slice(&c.tb.support),
                cast_slice(&c.tb.likelihood),
            ];
            let mut bufs: Vec<&[u8]> = model.to_vec();
            bufs.extend([
                cast_slice(&c.actions),
                cast_slice(&c.obs),
                cast_slice(&c.skip),
                cast_slice(&c.beliefs),
                cast_slice(&out0),
                cast_slice(&part0),
            ]);
            let got = run(g, &gpu::BELIEF_PREDICT, 0, &c, &bufs);
            close(
                &format!("{} belief_predict", c.name),
                &f32s(&got[9], e * j),
                &want,
                1e-5,
                1e-9,
            );
            close(
                &format!("{} partial", c.name),
                &f32s(&got[10], e * b),
                &part,
                1e-4,
                1e-9,
            );

            let mut normal = want.clone();
            let mut fell = vec![0u32; e];
            belief_normalise::belief_normalise(
                &c.p,
                &c.tb,
                &c.actions,
                &c.skip,
                &c.beliefs,
                &mut normal,
                &part,
                &mut fell,
            );
            let fell0 = vec![SENTINEL_U; e];
            let mut bufs: Vec<&[u8]> = model.to_vec();
            bufs.extend([
                cast_slice(&c.actions),
                cast_slice(&c.obs),
                cast_slice(&c.skip),
                cast_slice(&c.beliefs),
                cast_slice(&want),
                cast_slice(&part),
                cast_slice(&fell0),
            ]);
            let got = run(g, &gpu::BELIEF_NORMALISE, 0, &c, &bufs);
            assert_eq!(u32s(&got[11], e), fell, "{} fallback flags", c.name);
            close(
                &format!("{} belief_normalise", c.name),
                &f32s(&got[9], e * j),
                &normal,
                1e-4,
                1e-7,
            );
        }
    }

    #[test]
    fn q_values_virtual_game_and_keys_match_their_twins() {
        let Some(g) = device() else { return };
        let g = &*g;
        for c in cases() {
            let (e, j, na) = (c.p.e(), c.p.j(), c.p.u());
            let mut p = c.p;
            p.delta = 0.75;
            let mut want = vec![0.0f32; e * na];
            q_values::q_values(&p, &c.beliefs, &c.theta, &mut want);
            let q0 = vec![SENTINEL; e * na];
            let got = run(
                g,
                &gpu::Q_VALUES,
                0,
                &c,
                &[
                    bytemuck::bytes_of(&p),
                    cast_slice(&c.beliefs),
                    cast_slice(&c.theta),
                    cast_slice(&q0),
                ],
            );
            close(
                &format!("{} q_values", c.name),
                &f32s(&got[3], e * na),
                &want,
                1e-4,
                1e-4,
            );

            let w = p.mask_words as usize;
            let mut mask = vec![0u32; e * w];
            virtual_game::virtual_game(&p, &want, &mut mask);
            let m0 = vec![SENTINEL_U; e * w];
            let got = run(
                g,
                &gpu::VIRTUAL_GAME,
                0,
                &c,
                &[bytemuck::bytes_of(&p), cast_slice(&want), cast_slice(&m0)],
            );
            assert_eq!(u32s(&got[2], e * w), mask, "{} virtual_game masks", c.name);

            let k = KEY_LEN as usize;
            let mut keys = vec![KeyEntry::default(); e * k];
            belief_key::belief_key(&p, &c.beliefs, &mut keys);
            let k0 = vec![
                KeyEntry {
                    idx: SENTINEL_U,
                    p: SENTINEL
                };
                e * k
            ];
            let got = run(
                g,
                &gpu::BELIEF_KEY,
                0,
                &c,
                &[
                    bytemuck::bytes_of(&p),
                    cast_slice(&c.beliefs),
                    cast_slice(&k0),
                ],
            );
            let got: Vec<KeyEntry> = cast_slice::<u8, KeyEntry>(&got[2])[..e * k].to_vec();
            for (i, (a, b)) in got.iter().zip(&keys).enumerate() {
                assert_eq!(a, b, "{} belief_key: env {} slot {}", c.name, i / k, i % k);
            }
            let _ = j;
        }
    }

    #[test]
    fn reset_and_theta_update_match_their_twins() {
        let Some(g) = device() else { return };
        let g = &*g;
        for c in cases() {
            let (e, j, na) = (c.p.e(), c.p.j(), c.p.u());
            let mut want = vec![SENTINEL; e * j];
            belief_reset::belief_reset(&c.p, &c.reset, &c.tb.initial, &mut want);
            let start = vec![SENTINEL; e * j];
            let got = run(
                g,
                &gpu::BELIEF_RESET,
                0,
                &c,
                &[
                    bytemuck::bytes_of(&c.p),
                    cast_slice(&c.reset),
                    cast_slice(&c.tb.initial),
                    cast_slice(&start),
                ],
            );
            assert_eq!(f32s(&got[3], e * j), want, "{} belief_reset", c.name);

            for (form, step) in [(0u32, 0u32), (1, 0), (0, 1), (1, 1)] {
                let mut p = c.p;
                p.form = form;
                (p.step, p.alpha0, p.alpha_scale, p.alpha_power) = (step, 0.5, 3.0, 0.6);
                let mut theta = c.theta.clone();
                let mut add = vec![0.0f32; j * na];
                let zeros = vec![0.0f32; j * na];
                // Counts already under way, so that each entry's step differs.
                let start: Vec<f32> = (0..j * na).map(|k| (k % 5) as f32 * 0.75).collect();
                let mut visits = start.clone();
                theta_update::accumulate(
                    &p,
                    &c.actions,
                    &c.coeff,
                    &c.target,
                    &c.beliefs,
                    &mut theta,
                    &mut add,
                    &mut visits,
                );
                let bufs: [&[u8]; 8] = [
                    bytemuck::bytes_of(&p),
                    cast_slice(&c.actions),
                    cast_slice(&c.coeff),
                    cast_slice(&c.target),
                    cast_slice(&c.beliefs),
                    cast_slice(&c.theta),
                    cast_slice(&zeros),
                    cast_slice(&start),
                ];
                let got = run(g, &gpu::THETA_UPDATE, 0, &c, &bufs);
                let what = format!("{} theta_update form {form} step {step}", c.name);
                close(
                    &format!("{what} theta"),
                    &f32s(&got[5], j * na),
                    &theta,
                    1e-5,
                    1e-5,
                );
                close(
                    &format!("{what} theta_add"),
                    &f32s(&got[6], j * na),
                    &add,
                    1e-4,
                    1e-5,
                );
                close(
                    &format!("{what} visits"),
                    &f32s(&got[7], j * na),
                    &visits,
                    1e-6,
                    1e-6,
                );
                if step == 0 {
                    assert_eq!(visits, start, "{what}: step 0 counts nothing");
                }
                if form == 1 {
                    theta_update::apply(&mut theta, &mut add);
                    let (t1, a1) = (f32s(&got[5], j * na), f32s(&got[6], j * na));
                    let bufs: [&[u8]; 8] = [
                        bytemuck::bytes_of(&p),
                        cast_slice(&c.actions),
                        cast_slice(&c.coeff),
                        cast_slice(&c.target),
                        cast_slice(&c.beliefs),
                        cast_slice(&t1),
                        cast_slice(&a1),
                        cast_slice(&start),
                    ];
                    let got = run(g, &gpu::THETA_UPDATE, 1, &c, &bufs);
                    close(
                        &format!("{what} apply"),
                        &f32s(&got[5], j * na),
                        &theta,
                        1e-4,
                        1e-4,
                    );
                    assert!(
                        f32s(&got[6], j * na).iter().all(|&v| v == 0.0),
                        "{what}: apply clears theta_add"
                    );
                }
            }
        }
    }

    /// The twins chained into a filter agree with the sparse CPU backend, which the f64
    /// reference checks elsewhere: the chain is right, not only each GPU kernel's copy of it.
    #[test]
    fn twins_chained_agree_with_the_sparse_backend() {
        let g = game(2, CAMERA);
        let e = 9;
        let c = case("small", g.clone(), e, 77);
        let mut cpu = CpuBackend::new(g.clone(), e);
        let (j, b) = (c.p.j(), c.p.blocks as usize);
        let mut beliefs: Vec<f32> = (0..e).flat_map(|_| c.tb.initial.clone()).collect();
        let mut rng = Stream::new(3, 3);
        let mut xs = vec![g.start_state(); e];
        for step in 0..12 {
            let mut us = vec![0u32; e];
            let mut obs = vec![0u32; e * 2];
            for i in 0..e {
                us[i] = rng.below(g.joint_actions) as u32;
                let (y, _, _, _) = g.step(xs[i], us[i] as usize, &mut rng);
                xs[i] = y;
                let t = g.decode(y);
                for r in 0..2 {
                    obs[i * 2 + r] = g.observe_robot(t[r], &mut rng) as u32;
                }
            }
            let skip = vec![0u32; e];
            let mut out = vec![0.0f32; e * j];
            let mut part = vec![0.0f32; e * b];
            belief_predict::belief_predict(
                &c.p, &c.tb, &us, &obs, &skip, &beliefs, &mut out, &mut part,
            );
            let mut fell = vec![0u32; e];
            belief_normalise::belief_normalise(
                &c.p, &c.tb, &us, &skip, &beliefs, &mut out, &part, &mut fell,
            );
            cpu.filter(&us, &obs, &vec![false; e], None);
            for i in 0..e {
                let mut want = vec![0.0f32; j];
                for (x, p) in cpu.belief(i) {
                    want[x] = p as f32;
                }
                close(
                    &format!("step {step} env {i}"),
                    &out[i * j..(i + 1) * j],
                    &want,
                    1e-4,
                    1e-6,
                );
            }
            beliefs = out;
        }
    }

    fn drive(
        backend: &mut dyn Backend,
        g: &TeamGame,
        steps: usize,
        seed: u64,
        form: UpdateForm,
        step: StepSize,
    ) -> (Vec<f32>, Vec<BeliefKey>) {
        let e = backend.envs();
        let na = g.joint_actions;
        let mut rng = Stream::new(seed, 1);
        let mut xs = vec![g.start_state(); e];
        let mut trace = Vec::new();
        let mut key_trace = Vec::new();
        let mut q = vec![0.0f32; e * na];
        let mut qn = vec![0.0f32; e * na];
        let mut mask = vec![0u32; e * caql::backend::mask_words(na)];
        let mut keys = vec![BeliefKey::default(); e];
        for _ in 0..steps {
            backend.observe(0.5, &mut q, &mut mask, Some(&mut keys));
            trace.extend(&q);
            trace.extend(mask.iter().map(|&m| m as f32));
            key_trace.extend(&keys);
            let mut us = vec![0u32; e];
            let mut obs = vec![0u32; e * g.robots];
            let mut skip = vec![false; e];
            for i in 0..e {
                us[i] = rng.below(na) as u32;
                let (y, _, _, goal) = g.step(xs[i], us[i] as usize, &mut rng);
                skip[i] = goal;
                xs[i] = y;
                let t = g.decode(y);
                for r in 0..g.robots {
                    obs[i * g.robots + r] = g.observe_robot(t[r], &mut rng) as u32;
                }
            }
            let rep = backend.filter(&us, &obs, &skip, Some(&mut qn));
            trace.push(rep.fallbacks as f32);
            trace.extend(&qn);
            let coeff: Vec<f32> = (0..e).map(|i| 0.1 * (i % 3) as f32).collect();
            let target: Vec<f32> = (0..e).map(|i| i as f32).collect();
            backend.learn(form, step, &us, &coeff, &target);
            let done: Vec<usize> = (0..e).filter(|&i| skip[i] || i % 11 == 0).collect();
            for &i in &done {
                xs[i] = g.start_state();
            }
            backend.reset(&done);
        }
        trace.extend(backend.theta());
        trace.extend(backend.visits());
        (trace, key_trace)
    }

    #[test]
    fn gpu_backend_steps_like_the_cpu_backend() {
        let Some(gpu) = device() else { return };
        let visits = StepSize::Visits {
            alpha0: 0.5,
            scale: 2.0,
            power: 0.6,
        };
        for (g, e, step) in [
            (game(2, CAMERA), 65, StepSize::InCoeff),
            (game(2, CAMERA), 65, visits),
            (game(3, CAMERA), 5, visits),
        ] {
            let mut cpu = CpuBackend::new(g.clone(), e);
            let mut dev = caql::gpu::backend::GpuBackend::new(gpu.clone(), g.clone(), e).unwrap();
            let (want, want_keys) = drive(&mut cpu, &g, 15, 9, UpdateForm::SemiGradient, step);
            let (got, got_keys) = drive(&mut dev, &g, 15, 9, UpdateForm::SemiGradient, step);
            close(
                &format!("{} robots, E={e}, {step:?}: trace", g.robots),
                &got,
                &want,
                1e-3,
                1e-4,
            );
            // Near-equal entries may swap places at the key's edge: compare keys as vectors,
            // allowing what swapping edge entries costs (twice the square of the smallest).
            for (i, (a, b)) in got_keys.iter().zip(&want_keys).enumerate() {
                let d = Metric::L2.distance(a, b);
                let edge = a
                    .entries()
                    .chain(b.entries())
                    .map(|e| e.1)
                    .fold(1.0f32, f32::min) as f64;
                let allowed = 4.0 * edge * edge + 1e-8;
                assert!(
                    d <= allowed,
                    "{} robots: key {i} differs by {d} (allowed {allowed}): {a:?} vs {b:?}",
                    g.robots
                );
            }
        }
    }

    /// Environments split over several chunks (as when beliefs pass a binding limit): the same
    /// answers, for both update forms (soft aggregation reads theta before any chunk's update).
    #[test]
    fn a_gpu_backend_split_into_chunks_steps_like_the_cpu_backend() {
        let Some(gpu) = device() else { return };
        let g = game(2, CAMERA);
        let visits = StepSize::Visits {
            alpha0: 0.5,
            scale: 2.0,
            power: 0.6,
        };
        for form in [UpdateForm::SemiGradient, UpdateForm::SoftAggregation] {
            for step in [StepSize::InCoeff, visits] {
                let mut cpu = CpuBackend::new(g.clone(), 37);
                let mut dev =
                    caql::gpu::backend::GpuBackend::with_chunk_limit(gpu.clone(), g.clone(), 37, 8)
                        .unwrap();
                assert!(dev.describe().contains("5 chunks"), "{}", dev.describe());
                let (want, _) = drive(&mut cpu, &g, 12, 4, form, step);
                let (got, _) = drive(&mut dev, &g, 12, 4, form, step);
                close(
                    &format!("chunks, {form:?}, {step:?}"),
                    &got,
                    &want,
                    1e-3,
                    1e-4,
                );
            }
        }
    }

    #[test]
    fn training_on_the_gpu_follows_the_cpu_learning_curve() {
        let Some(gpu) = device() else { return };
        let gpu = Device::Gpu(gpu);
        let g = game(2, CAMERA);
        for method in [caql::config::Method::NoCoord, caql::config::Method::Caql] {
            let mut c = Config::default();
            c.learn.method = method;
            c.learn.transitions = 1200;
            c.learn.envs = 6;
            c.learn.log_every = 300;
            c.abap.history = 500;
            let a = caql::learn::train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
            let b = caql::learn::train::train(&c, &g, &gpu, &mut |_, _| {}).unwrap();
            assert_eq!(a.curve.len(), b.curve.len());
            // Stated tolerance: f32 sums in another order may flip a near-tie in D_t, so the
            // curves may part late; cumulative reward within 10% + 30 and successes within
            // 10% + 3 at every row.
            for (r, s) in a.curve.iter().zip(&b.curve) {
                assert!(
                    (r.total_reward - s.total_reward).abs() <= 0.1 * r.total_reward.abs() + 30.0,
                    "{method:?} at {}: cpu reward {} gpu {}",
                    r.transitions,
                    r.total_reward,
                    s.total_reward
                );
                assert!(
                    (r.successes as f64 - s.successes as f64).abs()
                        <= 0.1 * r.successes as f64 + 3.0,
                    "{method:?} at {}: cpu successes {} gpu {}",
                    r.transitions,
                    r.successes,
                    s.successes
                );
            }
        }
    }
}

/// Checkpoints: an interrupted and resumed run ends bit-identical to an uninterrupted one, and
/// a process killed while writing one leaves the previous one loadable.
mod resume {
    use super::*;
    use caql::config::{AlphaBy, Method};
    use caql::learn::train::{self, CurveRow, Trainer};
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
        for (method, alpha_by) in [
            (Method::Caql, AlphaBy::Visits),
            (Method::Caql, AlphaBy::Transitions),
            (Method::NoCoord, AlphaBy::Visits),
        ] {
            let mut c = Config::default();
            c.learn.method = method;
            c.learn.alpha_by = alpha_by;
            c.learn.transitions = 3000;
            c.learn.envs = 5;
            c.learn.log_every = 250;
            c.learn.theta0 = 1.0;
            c.abap.history = 400;
            let whole = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
            for stop_at in [5, 1205, 2995] {
                let mut first = Trainer::new(&c, &g, &Device::Cpu).unwrap();
                first.run(stop_at, &mut |_, _| {}, &|| false);
                let (theta, visits, snap) = first.snapshot();
                assert_eq!(visits.is_some(), alpha_by == AlphaBy::Visits);
                let header = caql::checkpoint::Header {
                    scenario: "small".into(),
                    method: method.name().into(),
                    joint_states: g.joint_states,
                    joint_actions: g.joint_actions,
                    transitions: first.t(),
                    history_capacity: first.history.capacity(),
                    metric: first.history.metric(),
                    plays: first.history.len(),
                    resume: Some(snap),
                    visits: false,
                };
                let bytes =
                    caql::checkpoint::encode(&header, &theta, visits.as_deref(), &first.history);
                drop(first);
                let saved = caql::checkpoint::decode(&bytes, Path::new("checkpoint.bin")).unwrap();
                if alpha_by == AlphaBy::Visits {
                    // Without the counts the run could not go on as it was: refused, not guessed.
                    let e = Trainer::resume(
                        &c,
                        &g,
                        &Device::Cpu,
                        &saved.theta,
                        None,
                        saved.history.clone(),
                        saved.header.resume.clone().unwrap(),
                    )
                    .err()
                    .expect("no counts, no resume")
                    .to_string();
                    assert!(e.contains("learn.alpha_by"), "{e}");
                }
                let mut second = Trainer::resume(
                    &c,
                    &g,
                    &Device::Cpu,
                    &saved.theta,
                    saved.visits.as_deref(),
                    saved.history,
                    saved.header.resume.unwrap(),
                )
                .unwrap();
                second.run(c.learn.transitions, &mut |_, _| {}, &|| false);
                let resumed = second.finish();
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
            assert!(
                st.status.success(),
                "{}",
                String::from_utf8_lossy(&st.stderr)
            );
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
        let mut child = caql_cmd()
            .args(["train", "configs/isr.toml"])
            .args(set)
            .arg("-o")
            .arg(&cut)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        wait_for(&cut.join("checkpoint.bin"), &mut child);
        // The shell's own kill: no procps needed.
        let ok = Command::new("sh")
            .args(["-c", &format!("kill -INT {}", child.id())])
            .status()
            .unwrap();
        assert!(ok.success());
        let out = child.wait_with_output().unwrap();
        let msg = String::from_utf8_lossy(&out.stderr);
        if out.status.code() == Some(130) {
            assert!(msg.contains("--resume"), "{msg}");
            let st = caql_cmd()
                .args(["train", "--resume"])
                .arg(&cut)
                .status()
                .unwrap();
            assert!(st.success());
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
}

/// The readers of every input a person gives, on the corpus in `tests/corpus/` (files named
/// `bad-*` must be refused, the others read) and on mutations of it: never a panic.
mod fuzz {
    use super::*;

    fn corpus(kind: &str) -> Vec<(String, Vec<u8>)> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/corpus")
            .join(kind);
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| {
                let p = e.unwrap().path();
                (
                    p.file_name().unwrap().to_string_lossy().into_owned(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect();
        v.sort();
        assert!(!v.is_empty(), "empty corpus {kind}");
        v
    }

    /// Ok(()) when the reader accepted the input, Err(message) when it refused it.
    fn read(kind: &str, bytes: &[u8]) -> Result<(), String> {
        let text = || String::from_utf8_lossy(bytes).into_owned();
        match kind {
            "map" => Map::parse(&text(), Path::new("f.map"))
                .map(|_| ())
                .map_err(|e| e.to_string()),
            "pomdp" => Pomdp::parse(&text(), Path::new("f.POMDP"))
                .map(|_| ())
                .map_err(|e| e.to_string()),
            "config" => Config::from_text(Some(&text()), "f.toml", &[])
                .map(|_| ())
                .map_err(|e| e.to_string()),
            "checkpoint" => caql::checkpoint::decode(bytes, Path::new("f.bin"))
                .map(|_| ())
                .map_err(|e| e.to_string()),
            _ => unreachable!(),
        }
    }

    const KINDS: [&str; 4] = ["map", "pomdp", "config", "checkpoint"];

    #[test]
    fn the_corpus_is_read_or_refused_as_named() {
        for kind in KINDS {
            for (name, bytes) in corpus(kind) {
                let r = read(kind, &bytes);
                if name.starts_with("bad-") {
                    let msg = r.expect_err(&format!("{kind}/{name} was accepted"));
                    assert!(
                        !msg.contains('\n'),
                        "{kind}/{name}: a one-line message: {msg}"
                    );
                } else {
                    r.unwrap_or_else(|e| panic!("{kind}/{name} refused: {e}"));
                }
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]
        #[test]
        fn mutations_of_the_corpus_never_panic(
            kind in 0usize..4,
            pick in 0usize..64,
            edits in proptest::collection::vec((0usize..1 << 20, proptest::num::u8::ANY, 0u8..4), 1..8),
        ) {
            let files = corpus(KINDS[kind]);
            let mut b = files[pick % files.len()].1.clone();
            for (pos, byte, op) in edits {
                let at = if b.is_empty() { 0 } else { pos % b.len() };
                match op {
                    0 if !b.is_empty() => b[at] = byte,
                    1 => b.insert(at, byte),
                    2 if !b.is_empty() => { b.remove(at); }
                    _ => b.truncate(at),
                }
            }
            // Half the time, re-seal a checkpoint so the reader gets past its checksum.
            if KINDS[kind] == "checkpoint" && pick % 2 == 0 && b.len() > 8 {
                let n = b.len() - 8;
                let sum = b[..n].iter().fold(0xcbf29ce484222325u64, |h, &x| (h ^ x as u64).wrapping_mul(0x100000001b3));
                b[n..].copy_from_slice(&sum.to_le_bytes());
            }
            let _ = read(KINDS[kind], &b);
        }
    }
}
