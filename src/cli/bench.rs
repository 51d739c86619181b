//! `caql bench`: env-steps per second of the full CAQL training step, of the belief + Q step,
//! and of each phase and kernel, per backend, per scenario, over a sweep of E. It also
//! prints the bytes each belief + Q step moves and what fraction of a copy loop's bandwidth,
//! measured in the same run, that is (on the GPU: a device-side buffer copy).

use super::step_rates::{BeliefQ, TrainStep};
use super::{Session, bar, device, game_of};
use anyhow::Result;
use caql::backend::device::Device;
use caql::backend::gpu::{self, Gpu, harness};
use caql::config::{Config, Method};
use caql::error::Error;
use caql::kernels::layout::{KEY_LEN, KeyEntry, Params, Tables};
use caql::learn::train::in_line;
use caql::model::team::TeamGame;
use rayon::prelude::*;
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::Instant;

/// Rounds of the alternating step measurements, each a third of `--seconds`.
const ROUNDS: usize = 3;

/// The largest E a bench measures: one step of more would outlast any `--seconds`.
pub const MAX_ENVS: usize = 65_536;

pub struct BenchArgs {
    pub scenarios: Vec<String>,
    pub envs: Vec<usize>,
    pub seconds: f64,
    /// Transitions the training steps learn for before they are measured.
    pub at: Option<u64>,
    pub out: Option<PathBuf>,
    pub quality: Option<super::quality::QualityArgs>,
    pub history: Option<PathBuf>,
    /// `--set` overrides of the config every measured run starts from.
    pub sets: Vec<String>,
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
    caql::experiment::once("--envs", &a.envs)?;
    caql::experiment::once("--scenarios", &a.scenarios)?;
    let base = Config::load(None, &a.sets)?;
    if a.at.is_some() && (a.history.is_some() || a.quality.is_some()) {
        return Err(Error::invalid(
            "--at",
            "applies to the step measurements only, not to --history or --quality",
        )
        .into());
    }
    let at = a.at.unwrap_or(base.learn.transitions / 2);
    if at > base.learn.transitions {
        return Err(Error::invalid(
            "--at",
            format!(
                "{at} is past the run the config describes (learn.transitions = {})",
                base.learn.transitions
            ),
        )
        .into());
    }
    if a.history.is_some() && !a.sets.is_empty() {
        return Err(Error::invalid(
            "--set",
            "does not apply to --history, which searches with the saved run's own config",
        )
        .into());
    }
    // Checked before a device is opened: a bad flag should cost nothing.
    if let Some(q) = &a.quality {
        if !(q.share > 0.0 && q.share <= 1.5) {
            return Err(Error::invalid("--quality", "must be a share in (0, 1.5]").into());
        }
        if q.seeds.is_empty() {
            return Err(Error::invalid("--quality-seeds", "name at least one seed").into());
        }
        caql::experiment::once("--quality-seeds", &q.seeds)?;
        for (flag, v) in [
            ("--quality-every", q.every),
            ("--quality-budget", q.budget),
            ("--quality-trials", q.trials as u64),
        ] {
            if v == 0 {
                return Err(Error::invalid(flag, "must be at least 1").into());
            }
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
        let mut rows = Vec::new();
        for dev in &devices {
            for s in &a.scenarios {
                for (&e, &seed) in a
                    .envs
                    .iter()
                    .flat_map(|e| q.seeds.iter().map(move |s| (e, s)))
                {
                    let row = super::quality::time_to_quality(&base, dev, s, e, seed, q)?;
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
    // Counted in the transitions the training steps learn before they are measured, which
    // take most of a bench's time at small E.
    let learnt: u64 = a
        .envs
        .iter()
        .map(|&e| 2 * super::step_rates::warm_steps(at, e) * e as u64)
        .sum();
    let pb = bar(
        cli,
        devices.len() as u64 * a.scenarios.len() as u64 * learnt,
        "bench",
    );
    let mut rows = Vec::new();
    for dev in &devices {
        let roofline = match dev {
            Device::Cpu => copy,
            Device::Gpu(g) => gpu_copy_bandwidth(g),
        };
        for s in &a.scenarios {
            let mut cfg = base.clone();
            cfg.game.scenario = s.clone();
            let game = game_of(&cfg)?;
            let (j, na) = (game.joint_states, game.joint_actions);
            let initial_support = caql::belief::sparse::Initial::new(&game).support.len();
            for &e in &a.envs {
                pb.set_prefix(format!("{s} E={e}"));
                let dense = 2 * e as u128 * j as u128 * 4;
                if matches!(dev, Device::Gpu(_)) && dense > cfg.memory_limit_bytes as u128 {
                    rows.push(json!({"backend": dev.describe(), "scenario": s, "envs": e,
                        "skipped": format!("two dense beliefs per environment need {dense} bytes, over memory_limit_bytes")}));
                    continue;
                }
                // In alternating rounds where the three fit in memory at once, so that the
                // machine's drift between minutes reaches the three alike.
                let together = match dev {
                    Device::Gpu(_) => 3 * dense <= cfg.memory_limit_bytes as u128,
                    Device::Cpu => true,
                };
                // A run of few environments steps on a thread of its own, as `caql train`
                // steps it (`in_line`), so the bench measures that step.
                let measure = || -> Result<_> {
                    Ok(if together {
                        let mut b = BeliefQ::new(dev.backend(&game, e)?, &game, &cfg, a.seconds);
                        let mut c = TrainStep::new(dev, &game, &cfg, e, at, Method::Caql, &pb)?;
                        let mut nc = TrainStep::new(dev, &game, &cfg, e, at, Method::NoCoord, &pb)?;
                        let share = a.seconds / ROUNDS as f64;
                        for _ in 0..ROUNDS {
                            b.run(share);
                            c.run(share)?;
                            nc.run(share)?;
                        }
                        (b.report(), c.report(), nc.report())
                    } else {
                        // One at a time, each dropped before the next is made.
                        let b = {
                            let mut b =
                                BeliefQ::new(dev.backend(&game, e)?, &game, &cfg, a.seconds);
                            b.run(a.seconds);
                            b.report()
                        };
                        let train = |method| -> Result<_> {
                            let mut t = TrainStep::new(dev, &game, &cfg, e, at, method, &pb)?;
                            t.run(a.seconds)?;
                            Ok(t.report())
                        };
                        (b, train(Method::Caql)?, train(Method::NoCoord)?)
                    })
                };
                let ((phase, belief_q, nnz), caql, no_coord) = match in_line(e) {
                    Some(pool) => pool.install(measure)?,
                    None => measure()?,
                };
                // Bytes one environment's belief + Q step must move at least.
                let bytes_per_env = match dev {
                    // Dense: predict reads and writes, normalise reads and writes, Q reads.
                    Device::Gpu(_) => 5.0 * j as f64 * 4.0 + nnz * na as f64 * 4.0,
                    // Sparse: old and new belief (index + value), theta rows of the new one.
                    Device::Cpu => nnz * 8.0 * 2.0 + nnz * (8.0 + na as f64 * 4.0),
                };
                let achieved = belief_q * bytes_per_env;
                let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
                let (train, n, steps) = (caql.rate, caql.env_steps, &caql.phases);
                // Env-steps per second of each phase alone.
                let share = |x: f64| if x > 0.0 { n / x } else { 0.0 };
                // No-Coord's own, so that what ABAP adds reads phase by phase.
                let no_coord_phases = phase_rates(&no_coord.phases.wall, no_coord.env_steps);
                let no_coord = no_coord.rate;
                let abap = share(steps.wall.search);
                let mut train_phases = phase_rates(&steps.wall, n);
                train_phases.insert("history_insert".into(), share(steps.insert).into());
                // CPU seconds over wall seconds: a phase that leaves cores idle reads below
                // the thread count.
                let cores_busy: serde_json::Map<String, Value> = steps
                    .wall
                    .named()
                    .into_iter()
                    .zip(steps.cpu.named())
                    .map(|((k, wall), (_, cpu))| {
                        let busy = if wall > 0.0 { cpu / wall } else { 0.0 };
                        (k.to_string(), busy.into())
                    })
                    .collect();
                let kernels = match dev {
                    Device::Gpu(g) => kernel_rates(g, &game, e),
                    Device::Cpu => Value::Null,
                };
                let row = json!({
                    "backend": dev.describe(), "scenario": s, "envs": e,
                    "train_step_env_steps_per_s": train,
                    "learnt_transitions": caql.at,
                    "delta": caql.delta,
                    "abap_search_env_steps_per_s": abap,
                    "searches_per_env_step": steps.searches / n.max(1.0),
                    "search_us_per_search": 1e6 * steps.wall.search / steps.searches.max(1.0),
                    // What the update's work depends on: the environments on the initial
                    // belief in a step, each adding to every state of its support.
                    "initial_belief_envs_per_step": e as f64 * steps.initial / n.max(1.0),
                    "initial_support_states": initial_support,
                    "train_phases_env_steps_per_s": train_phases,
                    "train_phases_cores_busy": cores_busy,
                    "no_coord_train_step_env_steps_per_s": no_coord,
                    "no_coord_train_phases_env_steps_per_s": no_coord_phases,
                    "belief_q_env_steps_per_s": belief_q,
                    // The scale targets are these ratios, all of one run's rounds. No-Coord
                    // pays the update and searches nothing, so its ratio to the belief + Q
                    // rate bounds CAQL's.
                    "caql_over_no_coord": ratio(train, no_coord),
                    "caql_over_belief_q": ratio(train, belief_q),
                    "no_coord_over_belief_q": ratio(no_coord, belief_q),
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
                            "{:<28} {:<9} E={:<6} t={:<8} train {:>9.0}/s  no-coord {:>9.0}/s  abap {:>9.0}/s  belief+Q {:>9.0}/s  train/no-coord {:>4.0}%  train/belief+Q {:>4.0}%  {:>9.0} B/step  {:>5.1}% of {:.1} GB/s",
                            dev.describe().chars().take(28).collect::<String>(),
                            s,
                            e,
                            caql.at,
                            train,
                            no_coord,
                            abap,
                            belief_q,
                            100.0 * ratio(train, no_coord),
                            100.0 * ratio(train, belief_q),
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

/// Env-steps per second of each phase alone, over `env_steps` (0 for a phase that took no
/// time).
fn phase_rates(
    wall: &caql::learn::phases::PhaseTimes,
    env_steps: f64,
) -> serde_json::Map<String, Value> {
    wall.named()
        .into_iter()
        .map(|(k, w)| {
            let rate = if w > 0.0 { env_steps / w } else { 0.0 };
            (k.to_string(), rate.into())
        })
        .collect()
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
