//! Each WGSL kernel against its CPU twin on the same buffers, then the GPU backend against the
//! CPU backend. Without an adapter these print that they were skipped, unless
//! `CAQL_REQUIRE_GPU=1` (set by `.ci/run`, which installs lavapipe) makes that a failure.
use super::*;
use bytemuck::cast_slice;
use caql::backend::gpu::{self, Gpu, KernelSpec, harness};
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
        eprintln!("skipped: no GPU adapter (Mesa's lavapipe provides one: mesa-vulkan-drivers)");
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
            let mut weight = vec![0.0f32; j * na];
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
                &theta,
                &mut add,
                &mut visits,
                &mut weight,
            );
            let bufs: [&[u8]; 9] = [
                bytemuck::bytes_of(&p),
                cast_slice(&c.actions),
                cast_slice(&c.coeff),
                cast_slice(&c.target),
                cast_slice(&c.beliefs),
                cast_slice(&c.theta),
                cast_slice(&zeros),
                cast_slice(&start),
                cast_slice(&zeros),
            ];
            let got = run(g, &gpu::THETA_UPDATE, 0, &c, &bufs);
            let what = format!("{} theta_update form {form} step {step}", c.name);
            assert_eq!(
                f32s(&got[5], j * na),
                theta,
                "{what}: accumulate leaves theta"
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
            close(
                &format!("{what} theta_weight"),
                &f32s(&got[8], j * na),
                &weight,
                1e-5,
                1e-6,
            );
            if step == 0 {
                assert_eq!(visits, start, "{what}: step 0 counts nothing");
            }
            theta_update::apply(&mut theta, &mut add, &mut weight);
            let (t1, a1, w1) = (
                f32s(&got[5], j * na),
                f32s(&got[6], j * na),
                f32s(&got[8], j * na),
            );
            let bufs: [&[u8]; 9] = [
                bytemuck::bytes_of(&p),
                cast_slice(&c.actions),
                cast_slice(&c.coeff),
                cast_slice(&c.target),
                cast_slice(&c.beliefs),
                cast_slice(&t1),
                cast_slice(&a1),
                cast_slice(&start),
                cast_slice(&w1),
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
                f32s(&got[6], j * na).iter().all(|&v| v == 0.0)
                    && f32s(&got[8], j * na).iter().all(|&v| v == 0.0),
                "{what}: apply clears theta_add and theta_weight"
            );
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
        (game(2, CAMERA), 65, StepSize::Schedule { alpha: 0.1 }),
        (game(2, CAMERA), 65, visits),
        (game(3, CAMERA), 5, visits),
    ] {
        let mut cpu = CpuBackend::new(g.clone(), e);
        let mut dev =
            caql::backend::gpu::backend::GpuBackend::new(gpu.clone(), g.clone(), e).unwrap();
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
        for step in [StepSize::Schedule { alpha: 0.1 }, visits] {
            let mut cpu = CpuBackend::new(g.clone(), 37);
            // An adapter that binds theta and 16 beliefs at most: 37 environments in 3 chunks.
            let small =
                Arc::new(gpu.with_binding_cap((g.joint_states * g.joint_actions * 4) as u64));
            let mut dev =
                caql::backend::gpu::backend::GpuBackend::new(small, g.clone(), 37).unwrap();
            assert!(dev.describe().contains("3 chunks"), "{}", dev.describe());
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
        // At once: in turn, one near-tie that f32 order flips reaches every environment that
        // shares the key in that step, so the curves part sooner. The host code that orders
        // the turns is the same for both backends; their agreement is what is tested here.
        c.abap.same_key = caql::config::SameKey::AtOnce;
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
                (r.successes as f64 - s.successes as f64).abs() <= 0.1 * r.successes as f64 + 3.0,
                "{method:?} at {}: cpu successes {} gpu {}",
                r.transitions,
                r.successes,
                s.successes
            );
        }
    }
}
