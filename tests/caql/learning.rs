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

/// `f` run on a pool of `n` threads.
fn on_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn same_seed_same_result_whatever_the_threads() {
    for search in [
        caql::config::Search::Exact,
        caql::config::Search::Approximate,
    ] {
        same_seed_same_result_whatever_the_threads_with(search);
    }
}

fn same_seed_same_result_whatever_the_threads_with(search: caql::config::Search) {
    let g = game(2, CAMERA);
    let mut c = cfg(Method::Caql);
    c.abap.search = search;
    let one = on_threads(1, || {
        train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap()
    });
    let two = on_threads(2, || {
        train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap()
    });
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
        let (t, s) = train_and_evaluate(&cfg(m), &g);
        assert!(t.theta.iter().all(|v| v.is_finite()));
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
fn evaluate_rule(g: &Arc<TeamGame>, method: Method, theta: &[f32]) -> caql::learn::eval::EvalStats {
    let h = History::new(1, Metric::L2);
    caql::learn::eval::evaluate(
        &cfg(method),
        g,
        &method.into(),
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
    // In ISR*'s follow set robot B starts right behind A.
    let g = game_on(scenario::load_map("isr-follow").unwrap(), 2, CAMERA);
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
    let s = evaluate_rule(&g, Method::Qmdp, &caql::planning::qmdp(&g));
    assert!(
        s.stalled_failures <= 1.0 - s.success && s.stalled_failures < 0.05,
        "{s:?}"
    );
}

#[test]
fn qmdp_reaches_the_goal_on_a_small_map() {
    let g = game(2, CAMERA);
    let s = evaluate_rule(&g, Method::Qmdp, &caql::planning::qmdp(&g));
    assert!(s.success >= 0.9, "QMDP success {}", s.success);
}

#[test]
fn the_relaxed_start_bounds_the_team_optimum_from_above() {
    // Optimism is what keeps exploration going; a table below Q* anywhere would be a bug.
    for robots in [1, 2] {
        let g = game(robots, CAMERA);
        let q = caql::planning::qmdp(&g);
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
        initial_row: false,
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

/// A theta that is no longer finite stops the step with `Diverged` before any rule draws
/// from an empty D_t, under every method.
#[test]
fn a_non_finite_q_value_stops_the_step() {
    let g = game(2, CAMERA);
    for m in Method::ALL {
        let c = cfg(m);
        let mut backend: Box<dyn Backend> = Box::new(CpuBackend::new(g.clone(), 2));
        let mut theta = vec![0.0f32; g.joint_states * g.joint_actions];
        theta.iter_mut().step_by(3).for_each(|v| *v = f32::NAN);
        backend.set_theta(&theta);
        let mut envs = caql::learn::run::Envs::new(g.clone(), backend, 1, 0);
        let mut h = History::new(10, Metric::L2);
        let r = envs.step(
            &c,
            &m.into(),
            &mut h,
            40,
            true,
            0.1,
            &[false, false],
            &mut [0.0; 2],
        );
        match r {
            Err(caql::error::Error::Diverged { transitions, what }) => {
                assert_eq!(transitions, 40);
                assert!(what.contains("NaN"), "{what}");
            }
            other => panic!("{m:?}: {other:?}"),
        }
    }
}

/// Settings that made the summed update overshoot (a step size far above one) now learn a
/// finite theta: the batched update never moves an entry past its targets.
#[test]
fn a_huge_step_size_no_longer_diverges() {
    let g = game(2, CAMERA);
    for m in [Method::Caql, Method::NoCoord, Method::Central] {
        let mut c = cfg(m);
        c.learn.alpha0 = 1e30;
        c.learn.envs = 64;
        let t = train::train(&c, &g, &Device::Cpu, &mut |_, _| {}).unwrap();
        assert!(t.theta.iter().all(|v| v.is_finite()), "{m:?}");
    }
}

/// On the smallest shipped map (its follow set), learning with thousands of environments keeps
/// up with learning with a few, for the same transitions. Summing E updates from one theta
/// overshot and broke down here (return about -116 at E = 2048 against 9.7 at E = 8).
/// A run of `c`, then the protocol's evaluation of what it learnt, by its method's rule.
fn train_and_evaluate(
    c: &Config,
    g: &Arc<TeamGame>,
) -> (train::Trained, caql::learn::eval::EvalStats) {
    let t = train::train(c, g, &Device::Cpu, &mut |_, _| {}).unwrap();
    let s = caql::learn::eval::evaluate(
        c,
        g,
        &c.learn.method.into(),
        &t.theta,
        &t.history,
        t.transitions,
        &Device::Cpu,
        &mut |_, _| {},
    )
    .unwrap();
    (t, s)
}

#[test]
fn learning_at_large_e_keeps_up_with_small_e() {
    let g = game_on(scenario::load_map("isr-follow").unwrap(), 2, CAMERA);
    let run = |envs: usize, search: caql::config::Search, history: usize| {
        let mut c = Config::default();
        c.game.scenario = "isr-follow".into();
        c.abap.search = search;
        c.abap.history = history;
        c.learn.envs = envs;
        c.learn.transitions = 200_000;
        c.learn.log_every = 50_000;
        c.eval.trials = 300;
        let (_, s) = train_and_evaluate(&c, &g);
        (s.mean_return, s.success)
    };
    use caql::config::Search::{Approximate, Exact};
    // Not clearly behind: within 1.0 in return and 3 points in success.
    let keeps_up = |what: &str, got: (f64, f64), reference: (f64, f64)| {
        assert!(
            got.0 >= reference.0 - 1.0 && got.1 >= reference.1 - 0.03,
            "{what} gave return {:.3}, success {:.3}; the reference {:.3}, {:.3}",
            got.0,
            got.1,
            reference.0,
            reference.1
        );
    };
    let (small, large) = (run(8, Exact, 20_000), run(2048, Exact, 20_000));
    keeps_up("E = 2048 (against E = 8)", large, small);
    // A step of more environments than half the history: half of it enters, spread over them.
    keeps_up(
        "E = 2048, 1024 plays of each step kept",
        run(2048, Exact, 2048),
        small,
    );
    // The approximate search learns as the exact one does at the same E.
    keeps_up(
        "E = 2048, approximate search",
        run(2048, Approximate, 20_000),
        large,
    );
}

#[test]
fn in_turn_each_environment_sees_the_plays_of_those_before_it_with_its_key() {
    // At the first step every environment holds the initial belief, so with `in-turn` the
    // j-th sees the joint actions of environments j-1, j-2, ... ahead of the history's answer.
    let g = game(2, CAMERA);
    let mut c = cfg(Method::Caql);
    c.abap.same_key = caql::config::SameKey::InTurn;
    c.learn.envs = 40;
    let team = caql::config::Team::All(Method::Caql);
    let run = |c: &Config| {
        let backend = Device::Cpu.backend(&g, c.learn.envs).unwrap();
        let mut envs = caql::learn::run::Envs::new(g.clone(), backend, 1, 0);
        let mut history = caql::abap::history::History::new(500, c.abap.metric);
        let done = vec![false; c.learn.envs];
        let mut rewards = vec![0.0; c.learn.envs];
        let mut steps = Vec::new();
        for t in 0..3u64 {
            envs.step(c, &team, &mut history, t, true, 0.5, &done, &mut rewards)
                .unwrap();
            let plays: Vec<_> = (0..c.learn.envs).map(|e| envs.plays(e).to_vec()).collect();
            steps.push((envs.actions.clone(), plays));
        }
        steps
    };
    let steps = on_threads(2, || run(&c));
    let (actions, plays) = &steps[0];
    let m = c.abap.m;
    for e in 0..c.learn.envs {
        let expect: Vec<(u32, u64)> = (0..e).rev().take(m).map(|i| (actions[i], 0)).collect();
        assert_eq!(plays[e], expect, "environment {e}");
    }
    let one = on_threads(1, || run(&c));
    assert_eq!(one, steps, "1 thread vs 2");
    c.abap.same_key = caql::config::SameKey::AtOnce;
    let at_once = run(&c);
    assert!(
        at_once[0].1.iter().all(|p| p.is_empty()),
        "at once: the empty history only"
    );
}

/// Under `abap.large_steps = "sample"` a step of more environments than half the history enters
/// half of it, spread over the environments and turned from step to step; under `"grow"` the
/// history holds two steps whole.
#[test]
fn a_large_step_enters_half_the_history() {
    use caql::config::LargeSteps;
    let g = game(2, CAMERA);
    let mut c = cfg(Method::Caql);
    c.learn.envs = 40;
    c.abap.history = 50;
    assert_eq!(c.history_capacity(), 50);
    let team = caql::config::Team::All(Method::Caql);
    let backend = Device::Cpu.backend(&g, c.learn.envs).unwrap();
    let mut envs = caql::learn::run::Envs::new(g.clone(), backend, 1, 0);
    let mut history = caql::abap::history::History::new(c.history_capacity(), c.abap.metric);
    let done = vec![false; c.learn.envs];
    let mut rewards = vec![0.0; c.learn.envs];
    for step in 0..4u64 {
        let t = step * c.learn.envs as u64;
        envs.step(&c, &team, &mut history, t, true, 0.5, &done, &mut rewards)
            .unwrap();
        let of_step: Vec<_> = history.in_order().filter(|p| p.time == t).collect();
        assert_eq!(of_step.len(), 25, "step {step}: half the history");
        assert!(history.len() <= 50);
        // The plays kept are some of the step's own, each environment's at most once: no
        // joint action enters more often than the environments that played it.
        for p in &of_step {
            let kept = of_step.iter().filter(|q| q.action == p.action).count();
            let played = envs.actions.iter().filter(|&&u| u == p.action).count();
            assert!(
                kept <= played,
                "step {step}: action {} kept {kept} times",
                p.action
            );
        }
    }
    assert_eq!(history.len(), 50, "two steps' halves");
    // Which environments enter: `keep` of them, evenly spread, the spread turned by the time.
    use caql::learn::run::Admit;
    let (n, keep) = (1000, 300);
    let chosen = |t: u64| -> Vec<usize> {
        let a = Admit::new(n, 2 * keep, t);
        (0..n).filter(|&e| a.admits(e)).collect()
    };
    let mut seen = vec![0; n];
    for t in 0..20 {
        let c = chosen(t * n as u64);
        assert_eq!(c.len(), keep, "time {t}");
        // Evenly spread: no gap between two chosen beyond ceil(n / keep).
        assert!(c.windows(2).all(|w| w[1] - w[0] <= n.div_ceil(keep)));
        for e in c {
            seen[e] += 1;
        }
    }
    assert_ne!(chosen(0), chosen(n as u64), "turned from step to step");
    assert!(
        seen.iter().all(|&s| s > 0),
        "every environment enters within 20 steps"
    );
    assert!(
        (0..n).all(|e| Admit::new(n, 2 * n, 7).admits(e)),
        "all when they fit"
    );
    c.abap.large_steps = LargeSteps::Grow;
    assert_eq!(c.history_capacity(), 80, "grow: two whole steps");
    c.learn.envs = 20;
    assert_eq!(c.history_capacity(), 50, "no step beyond half the history");
}

/// The step counts the environments that start it from the initial belief (`caql bench`
/// reports them per step): every one at the first step, then those just reset.
#[test]
fn a_step_counts_the_environments_on_the_initial_belief() {
    let g = game(2, CAMERA);
    let mut c = cfg(Method::Caql);
    c.learn.envs = 12;
    let team = caql::config::Team::All(Method::Caql);
    let backend = Device::Cpu.backend(&g, c.learn.envs).unwrap();
    let mut envs = caql::learn::run::Envs::new(g.clone(), backend, 1, 0);
    let mut history = caql::abap::history::History::new(500, c.abap.metric);
    let done = vec![false; c.learn.envs];
    let mut rewards = vec![0.0; c.learn.envs];
    let mut step = |envs: &mut caql::learn::run::Envs, t: u64| {
        let before = envs.phases.initial;
        envs.step(&c, &team, &mut history, t, true, 0.5, &done, &mut rewards)
            .unwrap();
        envs.phases.initial - before
    };
    assert_eq!(step(&mut envs, 0), 12.0, "all start on the initial belief");
    // No episode ended at the first step (no goal is one move from the start, and the
    // limit is longer), so the next step starts from the initial belief only where reset.
    assert!(envs.last_goal.iter().all(|&g| !g) && c.learn.episode_limit != 1);
    envs.reset(&[0, 3, 7]);
    assert_eq!(step(&mut envs, 12), 3.0, "the step counts those just reset");
}

/// The CPU backend's summed update equals one pass over the environments, entry by entry in
/// environment order, bit for bit: with no environment on the initial belief (one pass), with
/// few (one pass under soft aggregation, the reuse pass under the semi-gradient form) and with
/// many (the initial beliefs' additions reused per count), for both forms and both step
/// sizes, over two updates so that counts differ between entries. The tasks' ranges of joint
/// states are cut by the beliefs, so some beliefs here meet many ranges.
#[test]
fn the_cpu_summed_update_is_one_pass_bit_for_bit() {
    use caql::belief::sparse::{Initial, SparseBelief};
    let g = game(2, CAMERA);
    let (na, j) = (g.joint_actions, g.joint_states);
    let init = Initial::new(&g);
    let p0 = 1.0 / init.support.len() as f32;
    let e = 300;
    let steps = [
        StepSize::Visits {
            alpha0: 0.5,
            scale: 10.0,
            power: 0.6,
        },
        StepSize::Schedule { alpha: 0.05 },
    ];
    for form in [UpdateForm::SemiGradient, UpdateForm::SoftAggregation] {
        for step in steps {
            for initial_share in [0.0, 0.01, 0.5] {
                let mut rng = Stream::new(11, 0);
                let mut cpu = CpuBackend::new(g.clone(), e);
                let theta0: Vec<f32> = (0..j * na).map(|k| (k % 13) as f32 * 0.25).collect();
                cpu.set_theta(&theta0);
                let (mut theta, mut visits) = (theta0.clone(), vec![0.0f32; j * na]);
                for round in 0..2 {
                    let beliefs: Vec<SparseBelief> = (0..e)
                        .map(|_| {
                            if rng.uniform() < initial_share {
                                return SparseBelief {
                                    initial: true,
                                    ..Default::default()
                                };
                            }
                            // A few states near a random one, so that entries are shared, or
                            // spread over the joint space, so that a belief meets every range
                            // of the update's tasks.
                            let x = rng.below(j - 8);
                            let spread = rng.uniform() < 0.25;
                            let idx: Vec<u32> = (0..4)
                                .map(|i| {
                                    if spread {
                                        x / 4 + i * (j / 4)
                                    } else {
                                        x + 2 * i
                                    }
                                })
                                .map(|x| x as u32)
                                .collect();
                            let w: Vec<f32> = (0..4).map(|_| 0.1 + rng.uniform() as f32).collect();
                            let total: f32 = w.iter().sum();
                            SparseBelief {
                                initial: false,
                                idx,
                                p: w.iter().map(|v| v / total).collect(),
                            }
                        })
                        .collect();
                    let actions: Vec<u32> = (0..e).map(|_| rng.below(na) as u32).collect();
                    let coeff: Vec<f32> = (0..e)
                        .map(|i| {
                            if i % 17 == 0 {
                                0.0
                            } else {
                                rng.uniform() as f32 - 0.5
                            }
                        })
                        .collect();
                    let target: Vec<f32> = (0..e).map(|_| rng.uniform() as f32).collect();
                    cpu.set_beliefs(beliefs.clone());
                    cpu.learn(form, step, &actions, &coeff, &target);
                    // The reference: one pass, environments in order.
                    let counted = matches!(step, StepSize::Visits { .. });
                    let (mut sum, mut weight) = (vec![0.0f32; j * na], vec![0.0f32; j * na]);
                    for (i, b) in beliefs.iter().enumerate() {
                        if coeff[i] == 0.0 {
                            continue;
                        }
                        let entries: Vec<(u32, f32)> = if b.initial {
                            init.support.iter().map(|&x| (x, p0)).collect()
                        } else {
                            b.idx.iter().copied().zip(b.p.iter().copied()).collect()
                        };
                        for (x, p) in entries {
                            let k = x as usize * na + actions[i] as usize;
                            let alpha = if counted {
                                visits[k] += p;
                                step.alpha(visits[k])
                            } else {
                                step.alpha(0.0)
                            };
                            let w = alpha * p;
                            let c = match form {
                                UpdateForm::SemiGradient => coeff[i],
                                UpdateForm::SoftAggregation => target[i] - theta[k],
                            };
                            sum[k] += w * c;
                            weight[k] += w;
                        }
                    }
                    for k in 0..j * na {
                        if weight[k] != 0.0 {
                            theta[k] += sum[k] / weight[k].max(1.0);
                        }
                    }
                    let got = cpu.theta();
                    let what = format!("{form:?} {step:?} share {initial_share} round {round}");
                    let differ = (0..j * na).find(|&k| got[k].to_bits() != theta[k].to_bits());
                    assert_eq!(differ, None, "{what}: theta differs");
                    if counted {
                        let v = cpu.visits();
                        assert!(
                            (0..j * na).all(|k| v[k].to_bits() == visits[k].to_bits()),
                            "{what}: counts differ"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn the_initial_row_keeps_the_first_move_from_colliding() {
    // ISR* follow starts B right behind A. With a wide virtual game (delta0 = 1), the initial
    // belief's Q-values, which learn at alpha |b0|^2, leave joint actions that move B into A in
    // D_t; the row learns them at the full step size and drops them.
    let g = game_on(scenario::load_map("isr-follow").unwrap(), 2, CAMERA);
    let run = |row: bool| {
        let mut c = Config::default();
        c.game.scenario = "isr-follow".into();
        c.learn.envs = 64;
        c.learn.transitions = 50_000;
        c.learn.log_every = 10_000;
        c.learn.delta0 = 1.0;
        c.learn.initial_row = row;
        c.eval.trials = 500;
        let (t, s) = train_and_evaluate(&c, &g);
        assert_eq!(
            t.theta.len(),
            (g.joint_states + row as usize) * g.joint_actions
        );
        (s.first_step_collisions, t)
    };
    let (without, _) = run(false);
    assert!(
        without > 0.1,
        "the paper's model collides first in {without} of trials"
    );
    let (with, t) = run(true);
    assert!(with < 0.02, "with the row {with} of trials collide first");
    // The row itself has learnt that moving B into A costs.
    let start = g.decode(g.start_state());
    let row = &t.theta[g.joint_states * g.joint_actions..];
    let worst_safe = (0..g.joint_actions)
        .filter(|&u| !g.collides(&start, u))
        .map(|u| row[u])
        .fold(f32::INFINITY, f32::min);
    let best_colliding = (0..g.joint_actions)
        .filter(|&u| g.collides(&start, u))
        .map(|u| row[u])
        .fold(f32::NEG_INFINITY, f32::max);
    assert!(best_colliding < worst_safe, "row {row:?}");
}
