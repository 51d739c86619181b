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
        let collide =
            (0..g.robots).any(|i| (0..i).any(|j| cells(i).iter().any(|c| cells(j).contains(c))));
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
            assert!((mass - 1.0).abs() < 1e-12 && nb.iter().all(|p| p.is_finite() && *p >= 0.0));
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
    let z = [4 * 5, 4 * 2];
    let (nb, fell) = exact::update(&g, &b, 15, &z);
    assert!(fell);
    assert!(nb.iter().all(|p| p.is_finite()));
    let pred = exact::predict(&g, &b, 15);
    assert!(nb.iter().zip(&pred).all(|(a, p)| (a - p).abs() < 1e-12));
    let mut cpu = CpuBackend::new(g.clone(), 1);
    cpu.filter(&[15], &[z[0], z[1]], &[false], None);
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
    cpu.observe(0.0, &mut q, &mut [0; 2], None);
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
        StepSize::Schedule { alpha: 0.25 },
        &[5, 5],
        &[1.0, 2.0],
        &[0.0, 0.0],
    );
    let th = cpu.theta();
    let x = (0..g.joint_states).find(|&x| b0[x] > 0.0).unwrap();
    assert!((th[x * na + 5] as f64 - 0.75 * b0[x]).abs() < 1e-6);
    assert!(
        cpu.visits().iter().all(|&n| n == 0.0),
        "a schedule counts nothing"
    );
}

/// Many environments on one entry: the batched update moves it at most all the way to
/// the weighted mean of their targets, never past it, however many there are.
#[test]
fn batched_update_never_passes_the_targets() {
    let g = game(2, CAMERA);
    let na = g.joint_actions;
    let b0 = exact::initial(&g);
    let x = (0..g.joint_states)
        .max_by(|&a, &b| b0[a].total_cmp(&b0[b]))
        .unwrap();
    for form in [UpdateForm::SemiGradient, UpdateForm::SoftAggregation] {
        for envs in [1usize, 8, 512, 4096] {
            let mut cpu = CpuBackend::new(g.clone(), envs);
            cpu.set_theta(&vec![0.0f32; g.joint_states * na]);
            cpu.filter(&vec![0; envs], &vec![0; envs * 2], &vec![true; envs], None);
            let (coeff, target) = match form {
                UpdateForm::SemiGradient => (vec![1.0f32; envs], vec![0.0f32; envs]),
                UpdateForm::SoftAggregation => (vec![1.0f32; envs], vec![1.0f32; envs]),
            };
            let step = StepSize::Schedule { alpha: 0.5 };
            cpu.learn(form, step, &vec![5; envs], &coeff, &target);
            let got = cpu.theta()[x * na + 5] as f64;
            let w = 0.5 * b0[x] * envs as f64;
            let want = w / w.max(1.0);
            assert!(
                (got - want).abs() < 1e-4 && got <= 1.0 + 1e-6,
                "{form:?} E = {envs}: theta {got}, want {want}"
            );
        }
    }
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
            let (mut add, mut weight) = ([0.0f64; 2], [0.0f64; 2]);
            for e in 0..2 {
                let k = acts[e] as usize - 5;
                let count = if k == 0 {
                    n += b0[x];
                    n
                } else {
                    b0[x]
                };
                let before = if k == 0 { want5 } else { want6 };
                let w = alpha(count) * b0[x];
                add[k] += w * match form {
                    UpdateForm::SemiGradient => coeff[e] as f64,
                    UpdateForm::SoftAggregation => target[e] as f64 - before,
                };
                weight[k] += w;
            }
            want5 += add[0] / weight[0].max(1.0);
            want6 += add[1] / weight[1].max(1.0);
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
