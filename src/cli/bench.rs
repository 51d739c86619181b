//! `caql bench`: env-steps per second of the full CAQL training step, of the belief + Q step,
//! and of each phase and kernel, per backend, per scenario, over a sweep of E. It also
//! prints the bytes each belief + Q step moves and what fraction of a copy loop's bandwidth,
//! measured in the same run, that is (on the GPU: a device-side buffer copy).

use super::{Session, bar, device, game_of};
use anyhow::Result;
use caql::abap::history::{BeliefKey, History};
use caql::backend::device::Device;
use caql::backend::gpu::{self, Gpu, harness};
use caql::backend::{Backend, UpdateForm, mask_words};
use caql::config::{Config, Method, Team};
use caql::error::Error;
use caql::kernels::layout::{KEY_LEN, KeyEntry, Params, Tables};
use caql::learn::run::{Envs, Phases};
use caql::model::team::TeamGame;
use caql::rng::Stream;
use rayon::prelude::*;
use serde_json::{Value, json};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// The largest E a bench measures: one step of more would outlast any `--seconds`.
pub const MAX_ENVS: usize = 65_536;

pub struct BenchArgs {
    pub scenarios: Vec<String>,
    pub envs: Vec<usize>,
    pub seconds: f64,
    pub out: Option<PathBuf>,
    pub quality: Option<super::quality::QualityArgs>,
    pub history: Option<PathBuf>,
}

/// Bytes per second of a parallel copy of 256 MiB, best of five.
fn copy_bandwidth() -> f64 {
    let n = 32 << 20;
    let src = vec![1.0f64; n];
    let mut dst = vec![0.0f64; n];
    let mut best = 0.0f64;
    for _ in 0..5 {
        let t = Instant::now();
        dst.par_chunks_mut(1 << 16)
            .zip(src.par_chunks(1 << 16))
            .for_each(|(d, s)| d.copy_from_slice(s));
        let s = t.elapsed().as_secs_f64();
        // A copy reads and writes every byte.
        best = best.max(2.0 * (n * 8) as f64 / s);
    }
    std::hint::black_box(&dst);
    best
}

/// Bytes per second of a device-side copy of 256 MiB, best of five.
fn gpu_copy_bandwidth(g: &Gpu) -> f64 {
    let bytes = 256u64 << 20;
    let mk = |usage| {
        g.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("copy"),
            size: bytes,
            usage,
            mapped_at_creation: false,
        })
    };
    let a = mk(wgpu::BufferUsages::COPY_SRC);
    let b = mk(wgpu::BufferUsages::COPY_DST);
    let mut best = 0.0f64;
    for _ in 0..5 {
        let t = Instant::now();
        let mut enc = g.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(&a, 0, &b, 0, None);
        g.queue.submit([enc.finish()]);
        let _ = g.device.poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        });
        best = best.max(2.0 * bytes as f64 / t.elapsed().as_secs_f64());
    }
    best
}

/// The true team: states, and the observations and actions each step feeds the backend.
struct Sim {
    game: Arc<TeamGame>,
    xs: Vec<usize>,
    rng: Stream,
    actions: Vec<u32>,
    obs: Vec<u32>,
    skip: Vec<bool>,
}

impl Sim {
    fn new(game: Arc<TeamGame>, e: usize) -> Sim {
        Sim {
            xs: vec![game.start_state(); e],
            rng: Stream::new(7, 0),
            actions: vec![0; e],
            obs: vec![0; e * game.robots],
            skip: vec![false; e],
            game,
        }
    }
    fn step(&mut self) -> Vec<usize> {
        let g = &*self.game;
        let mut goals = Vec::new();
        for e in 0..self.xs.len() {
            let u = self.rng.below(g.joint_actions);
            let (y, _, _, goal) = g.step(self.xs[e], u, &mut self.rng);
            self.actions[e] = u as u32;
            self.skip[e] = goal;
            self.xs[e] = if goal { g.start_state() } else { y };
            if goal {
                goals.push(e);
            } else {
                let t = g.decode(y);
                for i in 0..g.robots {
                    self.obs[e * g.robots + i] = g.observe_robot(t[i], &mut self.rng) as u32;
                }
            }
        }
        goals
    }
}

/// Seconds per step of each phase of `backend`, over at least `seconds` of measured time.
fn phases(backend: &mut dyn Backend, game: &Arc<TeamGame>, seconds: f64) -> (Value, f64, f64) {
    let e = backend.envs();
    let na = game.joint_actions;
    let mut sim = Sim::new(game.clone(), e);
    let mut q = vec![0.0f32; e * na];
    let mut q_next = vec![0.0f32; e * na];
    let mut mask = vec![0u32; e * mask_words(na)];
    let mut keys = vec![BeliefKey::default(); e];
    let coeff = vec![1e-3f32; e];
    let target = vec![0.0f32; e];
    // The default step size, which counts each entry's visits.
    let step = Config::default().step_size(0);
    let (mut filter, mut observe, mut key, mut learn, mut steps) = (0.0, 0.0, 0.0, 0.0, 0u64);
    // Warm up: beliefs leave the initial one, which is diffuse.
    let clock = Instant::now();
    for _ in 0..3 {
        sim.step();
        backend.filter(&sim.actions, &sim.obs, &sim.skip, None);
        if clock.elapsed().as_secs_f64() > seconds / 10.0 {
            break;
        }
    }
    while filter + observe < seconds || steps < 1 {
        let goals = sim.step();
        let t = Instant::now();
        backend.filter(&sim.actions, &sim.obs, &sim.skip, Some(&mut q_next));
        let t1 = Instant::now();
        backend.observe(0.5, &mut q, &mut mask, None);
        let t2 = Instant::now();
        backend.observe(0.5, &mut q, &mut mask, Some(&mut keys));
        let t3 = Instant::now();
        backend.learn(
            UpdateForm::SemiGradient,
            step,
            &sim.actions,
            &coeff,
            &target,
        );
        backend.reset(&goals);
        let _ = backend.theta().len();
        let t4 = Instant::now();
        filter += (t1 - t).as_secs_f64();
        observe += (t2 - t1).as_secs_f64();
        key += ((t3 - t2).as_secs_f64() - (t2 - t1).as_secs_f64()).max(1e-9);
        learn += (t4 - t3).as_secs_f64();
        steps += 1;
        if steps > 5000 {
            break;
        }
    }
    let nnz: f64 = (0..e.min(64))
        .map(|i| backend.belief(i).len() as f64)
        .sum::<f64>()
        / e.min(64) as f64;
    let s = steps as f64;
    let rate = |secs: f64| e as f64 * s / secs.max(1e-12);
    (
        json!({
            "filter_and_q_next": rate(filter),
            "q_and_virtual_game": rate(observe),
            "keys": rate(key),
            "learn_with_theta_readback": rate(learn),
        }),
        rate(filter + observe),
        nnz,
    )
}

/// The full training step of `method` (CAQL's ABAP over a history filled by a warm-up):
/// env-steps per second of the whole step, the env-steps measured, and the seconds it spent
/// in each phase.
fn train_step(
    device: &Device,
    game: &Arc<TeamGame>,
    e: usize,
    seconds: f64,
    method: Method,
) -> Result<(f64, f64, Phases)> {
    let mut cfg = Config::default();
    cfg.learn.method = method;
    let team = Team::All(method);
    cfg.learn.envs = e;
    let mut envs = Envs::new(game.clone(), device.backend(game, e)?, 1, 0);
    let mut history = History::new(cfg.history_capacity(), cfg.abap.metric);
    let done = vec![false; e];
    let mut rewards = vec![0.0; e];
    // Warm up until the environments have left their common start (episodes of different
    // lengths desynchronise them, as in a long run) and the history is full: 200 steps or the
    // steps that fill it, whichever is more, cut at the measured time again.
    let warm = (cfg.history_capacity().div_ceil(e) as u64).max(200);
    let warm_until = Instant::now();
    let mut t = 0u64;
    let mut step = |envs: &mut Envs| {
        envs.step(&cfg, &team, &mut history, t, true, 0.5, &done, &mut rewards)?;
        t += e as u64;
        Ok::<(), caql::error::Error>(())
    };
    for i in 0..warm {
        step(&mut envs)?;
        if i >= 2 && warm_until.elapsed().as_secs_f64() > seconds {
            break;
        }
    }
    let before = envs.phases;
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < seconds || steps < 1 {
        step(&mut envs)?;
        steps += 1;
    }
    let n = (steps * e as u64) as f64;
    let phases = envs.phases.since(&before);
    Ok((n / start.elapsed().as_secs_f64(), n, phases))
}

/// Each kernel alone on the device: env-steps per second of one dispatch over E environments.
fn kernel_rates(g: &Gpu, game: &TeamGame, e: usize) -> Value {
    let p = Params::new(game, e);
    let tb = Tables::new(game);
    let (j, na, n, w, b) = (
        p.j(),
        p.u(),
        p.n(),
        p.mask_words as usize,
        p.blocks as usize,
    );
    let beliefs: Vec<f32> = (0..e).flat_map(|_| tb.initial.iter().copied()).collect();
    let zeros_e = vec![0u32; e];
    let ones_e = vec![1u32; e];
    let obs = vec![0u32; e * n];
    let out = vec![0.0f32; e * j];
    // Positive partial sums, so that belief_normalise times its usual path, not the fallback.
    let part = vec![1.0f32; e * b];
    let theta = vec![0.0f32; j * na];
    let q = vec![0.0f32; e * na];
    let mask = vec![0u32; e * w];
    let keys = vec![KeyEntry::default(); e * KEY_LEN as usize];
    let fe = vec![0.0f32; e];
    let c = bytemuck::cast_slice::<f32, u8>;
    let u = bytemuck::cast_slice::<u32, u8>;
    let pb = bytemuck::bytes_of(&p);
    let model: [&[u8]; 5] = [
        pb,
        u(&tb.pre_start),
        bytemuck::cast_slice(&tb.pre),
        u(&tb.support),
        c(&tb.likelihood),
    ];
    let mut filter_in: Vec<&[u8]> = model.to_vec();
    filter_in.extend([
        u(&zeros_e),
        u(&obs),
        u(&zeros_e),
        c(&beliefs),
        c(&out),
        c(&part),
    ]);
    let mut normalise_in = filter_in.clone();
    normalise_in.push(u(&zeros_e));
    let runs: Vec<(&str, &gpu::KernelSpec, usize, Vec<&[u8]>)> = vec![
        ("belief_predict", &gpu::BELIEF_PREDICT, 0, filter_in),
        ("belief_normalise", &gpu::BELIEF_NORMALISE, 0, normalise_in),
        (
            "q_values",
            &gpu::Q_VALUES,
            0,
            vec![pb, c(&beliefs), c(&theta), c(&q)],
        ),
        (
            "virtual_game",
            &gpu::VIRTUAL_GAME,
            0,
            vec![pb, c(&q), u(&mask)],
        ),
        (
            "belief_key",
            &gpu::BELIEF_KEY,
            0,
            vec![pb, c(&beliefs), bytemuck::cast_slice(&keys)],
        ),
        (
            "belief_reset",
            &gpu::BELIEF_RESET,
            0,
            vec![pb, u(&ones_e), c(&tb.initial), c(&beliefs)],
        ),
        (
            "theta_update",
            &gpu::THETA_UPDATE,
            0,
            vec![
                pb,
                u(&zeros_e),
                c(&fe),
                c(&fe),
                c(&beliefs),
                c(&theta),
                c(&theta),
                c(&theta),
                c(&theta),
            ],
        ),
    ];
    let mut o = serde_json::Map::new();
    for (name, spec, entry, bufs) in runs {
        let (_, secs) = harness::run(g, spec, entry, &bufs, (spec.grid)(&p), 10);
        o.insert(name.into(), json!(e as f64 / secs.max(1e-12)));
    }
    Value::Object(o)
}

pub fn bench(cli: &Session, a: &BenchArgs) -> Result<()> {
    for &e in &a.envs {
        if e == 0 || e > MAX_ENVS {
            return Err(Error::invalid("--envs", format!("{e} is outside 1..={MAX_ENVS}")).into());
        }
    }
    if !(a.seconds > 0.0 && a.seconds <= 600.0) {
        return Err(Error::invalid("--seconds", "must be in (0, 600]").into());
    }
    for s in &a.scenarios {
        if caql::scenario::find(s).is_none() {
            return Err(Error::invalid("--scenarios", format!("unknown scenario '{s}'")).into());
        }
    }
    let mut devices = vec![];
    match cli.backend.name() {
        "cpu" => devices.push(Device::Cpu),
        "gpu" => devices.push(device(cli)?.clone()),
        _ => {
            devices.push(Device::Cpu);
            if let d @ Device::Gpu(_) = device(cli)? {
                devices.push(d.clone());
            }
        }
    }
    if let Some(run) = &a.history {
        let rows = super::search::search_rates(run, &a.envs, a.seconds)?;
        if !cli.quiet && !cli.json {
            for r in &rows {
                println!("{}", super::search::describe(r));
            }
        }
        let doc = json!({"machine": {"threads": rayon::current_num_threads()}, "search": rows});
        return finish(cli, a, doc);
    }
    if let Some(q) = &a.quality {
        if !(q.share > 0.0 && q.share <= 1.5) {
            return Err(Error::invalid("--quality", "must be a share in (0, 1.5]").into());
        }
        if q.seeds.is_empty() {
            return Err(Error::invalid("--quality-seeds", "name at least one seed").into());
        }
        if q.every == 0 || q.budget == 0 || q.trials == 0 {
            return Err(Error::invalid(
                "--quality-every",
                "--quality-every, --quality-budget and --quality-trials must be at least 1",
            )
            .into());
        }
        let mut rows = Vec::new();
        for dev in &devices {
            for s in &a.scenarios {
                for (&e, &seed) in a
                    .envs
                    .iter()
                    .flat_map(|e| q.seeds.iter().map(move |s| (e, s)))
                {
                    let row = super::quality::time_to_quality(dev, s, e, seed, q)?;
                    if !cli.quiet && !cli.json {
                        println!(
                            "{:<28} {:<9} E={:<6} seed {:<3} {} (target return {:.3} = {} x QMDP's {:.3}; {} transitions)",
                            dev.describe().chars().take(28).collect::<String>(),
                            s,
                            e,
                            seed,
                            row["seconds_to_target"]
                                .as_f64()
                                .map_or("not reached".into(), |t| format!(
                                    "{t:.1} s to the target"
                                )),
                            row["target_return"].as_f64().unwrap_or(f64::NAN),
                            q.share,
                            row["qmdp_return"].as_f64().unwrap_or(f64::NAN),
                            row["transitions"]
                        );
                    }
                    rows.push(row);
                }
            }
        }
        let doc = json!({
            "machine": {"threads": rayon::current_num_threads()},
            "git_revision": super::git_revision(),
            "time_to_quality": rows,
        });
        return finish(cli, a, doc);
    }
    let copy = copy_bandwidth();
    let pb = bar(
        cli,
        (devices.len() * a.scenarios.len() * a.envs.len()) as u64,
        "bench",
    );
    let mut rows = Vec::new();
    for dev in &devices {
        let roofline = match dev {
            Device::Cpu => copy,
            Device::Gpu(g) => gpu_copy_bandwidth(g),
        };
        for s in &a.scenarios {
            let mut cfg = Config::default();
            cfg.game.scenario = s.clone();
            let game = game_of(&cfg)?;
            let (j, na) = (game.joint_states, game.joint_actions);
            for &e in &a.envs {
                pb.inc(1);
                let dense = 2 * e as u128 * j as u128 * 4;
                if matches!(dev, Device::Gpu(_)) && dense > cfg.memory_limit_bytes as u128 {
                    rows.push(json!({"backend": dev.describe(), "scenario": s, "envs": e,
                        "skipped": format!("two dense beliefs per environment need {dense} bytes, over memory_limit_bytes")}));
                    continue;
                }
                let mut backend = dev.backend(&game, e)?;
                let (phase, belief_q, nnz) = phases(backend.as_mut(), &game, a.seconds);
                drop(backend);
                // Bytes one environment's belief + Q step must move at least.
                let bytes_per_env = match dev {
                    // Dense: predict reads and writes, normalise reads and writes, Q reads.
                    Device::Gpu(_) => 5.0 * j as f64 * 4.0 + nnz * na as f64 * 4.0,
                    // Sparse: old and new belief (index + value), theta rows of the new one.
                    Device::Cpu => nnz * 8.0 * 2.0 + nnz * (8.0 + na as f64 * 4.0),
                };
                let achieved = belief_q * bytes_per_env;
                let (train, n, steps) = train_step(dev, &game, e, a.seconds, Method::Caql)?;
                // Env-steps per second of each phase alone.
                let share = |x: f64| if x > 0.0 { n / x } else { 0.0 };
                let abap = share(steps.search);
                let train_phases = json!({
                    "observe": share(steps.observe), "search": abap, "choose": share(steps.choose),
                    "dynamics": share(steps.dynamics), "filter": share(steps.filter),
                    "learn": share(steps.learn), "resets": share(steps.resets),
                });
                let (no_coord, _, _) = train_step(dev, &game, e, a.seconds, Method::NoCoord)?;
                let kernels = match dev {
                    Device::Gpu(g) => kernel_rates(g, &game, e),
                    Device::Cpu => Value::Null,
                };
                let row = json!({
                    "backend": dev.describe(), "scenario": s, "envs": e,
                    "train_step_env_steps_per_s": train,
                    "abap_search_env_steps_per_s": abap,
                    "train_phases_env_steps_per_s": train_phases,
                    "no_coord_train_step_env_steps_per_s": no_coord,
                    "belief_q_env_steps_per_s": belief_q,
                    "phases_env_steps_per_s": phase,
                    "kernels_env_steps_per_s": kernels,
                    "belief_nonzeros": nnz,
                    "bytes_per_step": bytes_per_env * e as f64,
                    "achieved_bytes_per_s": achieved,
                    "roofline_bytes_per_s": roofline,
                    "fraction_of_roofline": achieved / roofline,
                });
                if !cli.quiet && !cli.json {
                    pb.suspend(|| {
                        println!(
                            "{:<28} {:<9} E={:<6} train {:>9.0}/s  no-coord {:>9.0}/s  abap {:>9.0}/s  belief+Q {:>9.0}/s  {:>9.0} B/step  {:>5.1}% of {:.1} GB/s",
                            dev.describe().chars().take(28).collect::<String>(),
                            s,
                            e,
                            train,
                            no_coord,
                            abap,
                            belief_q,
                            bytes_per_env * e as f64,
                            100.0 * achieved / roofline,
                            roofline / 1e9
                        )
                    });
                }
                rows.push(row);
            }
        }
    }
    pb.finish_and_clear();
    let doc = json!({
        "machine": {"threads": rayon::current_num_threads(), "cpu_copy_bytes_per_s": copy},
        "git_revision": super::git_revision(),
        "seconds_per_measurement": a.seconds,
        "rows": rows,
    });
    finish(cli, a, doc)
}

/// Writes the summary to `--out` and, with `--json`, prints it.
fn finish(cli: &Session, a: &BenchArgs, doc: Value) -> Result<()> {
    if let Some(path) = &a.out {
        caql::checkpoint::write_atomic(path, serde_json::to_string_pretty(&doc)?.as_bytes())?;
    }
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    }
    Ok(())
}
