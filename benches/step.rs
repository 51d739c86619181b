//! The same figures as `caql bench`, as criterion benches, small by default: the CPU
//! backend's belief + Q step on MIT, the nearest-play search over a full history, and (with
//! an adapter) the GPU backend's belief + Q step.

use caql::abap::history::{History, Play};
use caql::abap::key::{BeliefKey, Metric};
use caql::backend::device::Device;
use caql::backend::{StepSize, UpdateForm, mask_words};
use caql::model::team::{Sensing, TeamGame};
use caql::rng::Stream;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::sync::Arc;

fn mit() -> Arc<TeamGame> {
    let map = caql::scenario::load_map("mit").unwrap();
    let sensing = Sensing::Camera {
        p_cell: 0.8,
        p_dir: 0.9,
    };
    Arc::new(TeamGame::new(map, 2, sensing, 0.95, 8 << 30).unwrap())
}

fn belief_q(c: &mut Criterion, device: &Device, label: &str) {
    let game = mit();
    let mut group = c.benchmark_group(format!("belief_q/{label}"));
    for e in [16usize, 256] {
        let mut backend = device.backend(&game, e).unwrap();
        let na = game.joint_actions;
        let mut rng = Stream::new(1, 0);
        let mut xs = vec![game.start_state(); e];
        let (mut q, mut qn) = (vec![0.0; e * na], vec![0.0; e * na]);
        let mut mask = vec![0u32; e * mask_words(na)];
        group.throughput(Throughput::Elements(e as u64));
        group.bench_function(BenchmarkId::from_parameter(e), |b| {
            b.iter(|| {
                let mut actions = vec![0u32; e];
                let mut obs = vec![0u32; e * 2];
                let mut skip = vec![false; e];
                for i in 0..e {
                    let u = rng.below(na);
                    let (y, _, _, goal) = game.step(xs[i], u, &mut rng);
                    actions[i] = u as u32;
                    skip[i] = goal;
                    xs[i] = if goal { game.start_state() } else { y };
                    let t = game.decode(y);
                    for r in 0..2 {
                        obs[i * 2 + r] = game.observe_robot(t[r], &mut rng) as u32;
                    }
                }
                backend.filter(&actions, &obs, &skip, Some(&mut qn));
                backend.observe(0.5, &mut q, &mut mask, None);
                backend.learn(
                    UpdateForm::SemiGradient,
                    StepSize::Schedule { alpha: 0.1 },
                    &actions,
                    &vec![0.0; e],
                    &vec![0.0; e],
                );
            })
        });
    }
    group.finish();
}

fn cpu(c: &mut Criterion) {
    belief_q(c, &Device::Cpu, "cpu");
}

fn gpu(c: &mut Criterion) {
    match caql::backend::gpu::Gpu::open(false) {
        Ok(Some(g)) => belief_q(c, &Device::Gpu(Arc::new(g)), "gpu"),
        _ => eprintln!("no GPU adapter: GPU benches skipped"),
    }
}

fn nearest(c: &mut Criterion) {
    let mut rng = Stream::new(3, 0);
    let mut h = History::new(20_000, Metric::L2);
    let key = |rng: &mut Stream| {
        let x = rng.below(39_200) as u32;
        let p = 0.5 + 0.5 * rng.uniform() as f32;
        BeliefKey::from_pairs([(x, p), (x + 1, 1.0 - p)])
    };
    for t in 0..20_000 {
        h.push(Play {
            key: key(&mut rng),
            action: 0,
            time: t,
        });
    }
    let queries: Vec<BeliefKey> = (0..256).map(|_| key(&mut rng)).collect();
    c.bench_function("nearest/20000 plays, 256 queries", |b| {
        b.iter(|| {
            queries
                .iter()
                .map(|q| h.nearest(q, 12).len())
                .sum::<usize>()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(2));
    targets = cpu, gpu, nearest
}
criterion_main!(benches);
