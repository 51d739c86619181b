//! One conformance suite, run on each backend: what the `Backend` trait promises, checked
//! against the f64 reference filter and hand-computed updates, whatever the implementation.
use super::*;
use caql::backend::gpu::Gpu;
use caql::backend::mask_words;

/// Every backend the suite runs on, with its name; the GPU one where an adapter exists (CI
/// requires one: `CAQL_REQUIRE_GPU=1`).
fn backends(g: &Arc<TeamGame>, envs: usize) -> Vec<(&'static str, Box<dyn Backend>)> {
    let mut v: Vec<(&'static str, Box<dyn Backend>)> =
        vec![("cpu", Box::new(CpuBackend::new(g.clone(), envs)))];
    match Gpu::open(false).expect("opening the adapter") {
        Some(gpu) => v.push((
            "gpu",
            Box::new(
                caql::backend::gpu::backend::GpuBackend::new(Arc::new(gpu), g.clone(), envs)
                    .unwrap(),
            ),
        )),
        None => {
            assert!(
                std::env::var("CAQL_REQUIRE_GPU").as_deref() != Ok("1"),
                "CAQL_REQUIRE_GPU=1 but no GPU adapter was found"
            );
            eprintln!("conformance: no GPU adapter, the suite runs on the CPU backend only");
        }
    }
    v
}

fn close(what: &str, got: f64, want: f64) {
    assert!(
        (got - want).abs() <= 1e-4 + 1e-3 * want.abs(),
        "{what}: {got} vs {want}"
    );
}

/// Beliefs follow the exact filter; Q-values are theta^T b; D_t holds what is within delta of
/// the best; reset returns to the initial belief; save and load round-trip.
#[test]
fn every_backend_filters_observes_and_resets_as_promised() {
    let g = game(2, CAMERA);
    let (na, e) = (g.joint_actions, 3);
    let theta: Vec<f32> = (0..g.joint_states * na)
        .map(|k| ((k * 7919) % 101) as f32 / 10.0)
        .collect();
    for (name, mut b) in backends(&g, e) {
        b.set_theta(&theta);
        let mut exact = vec![exact::initial(&g); e];
        let mut rng = Stream::new(5, 0);
        let mut xs = vec![g.start_state(); e];
        for step in 0..6 {
            let mut q = vec![0.0f32; e * na];
            let mut mask = vec![0u32; e * mask_words(na)];
            b.observe(0.3, &mut q, &mut mask, None);
            for env in 0..e {
                let row = &q[env * na..(env + 1) * na];
                for u in 0..na {
                    let want: f64 = (0..g.joint_states)
                        .map(|x| exact[env][x] * theta[x * na + u] as f64)
                        .sum();
                    close(
                        &format!("{name} step {step} env {env} Q[{u}]"),
                        row[u] as f64,
                        want,
                    );
                }
                let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                for u in 0..na {
                    let inside = caql::backend::in_mask(&mask[env * mask_words(na)..], u);
                    if (row[u] as f64 - (max as f64 - 0.3)).abs() > 1e-3 {
                        assert_eq!(inside, row[u] as f64 >= max as f64 - 0.3, "{name} D_t");
                    }
                }
            }
            let mut us = vec![0u32; e];
            let mut obs = vec![0u32; e * g.robots];
            for env in 0..e {
                us[env] = rng.below(na) as u32;
                let (y, _, _, _) = g.step(xs[env], us[env] as usize, &mut rng);
                xs[env] = y;
                let t = g.decode(y);
                for r in 0..g.robots {
                    obs[env * g.robots + r] = g.observe_robot(t[r], &mut rng) as u32;
                }
                exact[env] = exact::update(
                    &g,
                    &exact[env],
                    us[env] as usize,
                    &obs[env * 2..env * 2 + 2],
                )
                .0;
            }
            b.filter(&us, &obs, &vec![false; e], None);
            for env in 0..e {
                let got: std::collections::HashMap<usize, f64> =
                    b.belief(env).into_iter().collect();
                for (x, &p) in exact[env].iter().enumerate() {
                    close(
                        &format!("{name} step {step} env {env} b({x})"),
                        *got.get(&x).unwrap_or(&0.0),
                        p,
                    );
                }
            }
        }
        let saved = b.save_beliefs();
        b.reset(&[1]);
        let b0 = exact::initial(&g);
        let got: std::collections::HashMap<usize, f64> = b.belief(1).into_iter().collect();
        for (x, &p) in b0.iter().enumerate() {
            close(
                &format!("{name} reset b({x})"),
                *got.get(&x).unwrap_or(&0.0),
                p,
            );
        }
        b.load_beliefs(&saved);
        let again: std::collections::HashMap<usize, f64> = b.belief(1).into_iter().collect();
        for (x, &p) in exact[1].iter().enumerate() {
            close(
                &format!("{name} load b({x})"),
                *again.get(&x).unwrap_or(&0.0),
                p,
            );
        }
        assert!(b.fault().is_none(), "{name}: {:?}", b.fault());
    }
}

/// The batched update: each entry moves by `sum(w c) / max(1, sum(w))`, visits count the
/// belief mass, and an environment with `coeff == 0` changes nothing.
#[test]
fn every_backend_batches_the_update_as_promised() {
    let g = game(2, CAMERA);
    let na = g.joint_actions;
    let b0 = exact::initial(&g);
    let x = (0..g.joint_states)
        .max_by(|&a, &b| b0[a].total_cmp(&b0[b]))
        .unwrap();
    let e = 600;
    let step = StepSize::Visits {
        alpha0: 0.5,
        scale: 10.0,
        power: 0.6,
    };
    for (name, mut b) in backends(&g, e) {
        b.set_theta(&vec![0.0; g.joint_states * na]);
        b.filter(&vec![0; e], &vec![0; e * 2], &vec![true; e], None);
        let mut coeff = vec![2.0f32; e];
        coeff[0] = 0.0;
        b.learn(
            UpdateForm::SemiGradient,
            step,
            &vec![3; e],
            &coeff,
            &vec![0.0; e],
        );
        let (theta, visits) = (b.theta(), b.visits());
        let (mut n, mut w) = (0.0f64, 0.0f64);
        for _ in 1..e {
            n += b0[x];
            w += 0.5 * (1.0 + n / 10.0).powf(-0.6) * b0[x];
        }
        close(&format!("{name} visits"), visits[x * na + 3] as f64, n);
        close(
            &format!("{name} theta"),
            theta[x * na + 3] as f64,
            2.0 * w / w.max(1.0),
        );
        assert_eq!(theta[x * na + 4], 0.0, "{name}: an action not played");
    }
}
