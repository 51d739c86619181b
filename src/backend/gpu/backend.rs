//! The GPU backend: E environments' dense beliefs, theta and every per-step buffer live on
//! the device; pipelines, buffers and bind groups are made once in `new`.
//!
//! Environments are split into chunks whose belief buffers fit the adapter's binding and
//! buffer limits (and at most 65535 environments, a dispatch's reach); every dispatch of a
//! phase, for every chunk, is recorded in one command encoder and one submission. Beliefs
//! are double-buffered: the filter reads one buffer and writes the other, so the beliefs
//! before the step stay on the device for the parameter update. `learn` and `reset` are
//! recorded at the head of the next submission. What the host reads back per step is the
//! Q-values (twice), the D_t masks, the keys and the fallback flags; it writes the joint
//! actions, observations, flags and update coefficients.

use super::resources::{Kernel, bind, init, kernel, staging, storage};
use super::{
    BELIEF_KEY, BELIEF_NORMALISE, BELIEF_PREDICT, BELIEF_RESET, Gpu, Q_VALUES, THETA_UPDATE,
    VIRTUAL_GAME,
};
use crate::abap::key::BeliefKey;
use crate::backend::{Backend, FilterReport, StepSize, UpdateForm};
use crate::belief::sparse::SparseBelief;
use crate::error::{Error, Result};
use crate::kernels::layout::{KEY_LEN, KeyEntry, NONE, Params, Tables};
use crate::model::team::TeamGame;
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// Most environments one dispatch dimension reaches.
const MAX_CHUNK_ENVS: usize = 65535;

struct Kernels {
    predict: Kernel,
    normalise: Kernel,
    q: Kernel,
    vg: Kernel,
    key: Kernel,
    reset: Kernel,
    update: Kernel,
}

struct Chunk {
    first: usize,
    envs: usize,
    params: Params,
    params_buf: wgpu::Buffer,
    actions: wgpu::Buffer,
    obs: wgpu::Buffer,
    skip: wgpu::Buffer,
    reset: wgpu::Buffer,
    coeff: wgpu::Buffer,
    target: wgpu::Buffer,
    fallback: wgpu::Buffer,
    q: wgpu::Buffer,
    mask: wgpu::Buffer,
    keys: wgpu::Buffer,
    beliefs: [wgpu::Buffer; 2],
    q_read: wgpu::Buffer,
    mask_read: wgpu::Buffer,
    keys_read: wgpu::Buffer,
    fallback_read: wgpu::Buffer,
    /// Bind groups by the index of the current belief buffer.
    predict: [wgpu::BindGroup; 2],
    normalise: [wgpu::BindGroup; 2],
    q_of: [wgpu::BindGroup; 2],
    key: [wgpu::BindGroup; 2],
    reset_bg: [wgpu::BindGroup; 2],
    /// Reads the belief buffer given as the one before the step.
    update: [wgpu::BindGroup; 2],
    vg: wgpu::BindGroup,
}

pub struct GpuBackend {
    /// The first device fault seen (see `read_back`); shared with the map callbacks.
    fault: Arc<std::sync::Mutex<Option<String>>>,
    /// The joint actions last written to the device (by `filter`), so that `learn` writes them
    /// again only when it is given others.
    sent_actions: Vec<u32>,
    gpu: Arc<Gpu>,
    game: Arc<TeamGame>,
    kernels: Kernels,
    chunks: Vec<Chunk>,
    theta: wgpu::Buffer,
    /// `StepSize::Visits` counts, theta's shape.
    visits: wgpu::Buffer,
    /// Reads back theta or the visit counts.
    theta_read: wgpu::Buffer,
    /// Index of the current belief buffer.
    cur: usize,
    /// An update waits for the next submission.
    pending_learn: bool,
    pending_reset: Vec<u32>,
    any_reset: bool,
    host_u32: Vec<u32>,
    host_keys: Vec<KeyEntry>,
}

impl GpuBackend {
    /// Environments are split into chunks whose beliefs fit the device's largest binding (and
    /// at most `MAX_CHUNK_ENVS`).
    pub fn new(gpu: Arc<Gpu>, game: Arc<TeamGame>, envs: usize) -> Result<GpuBackend> {
        if envs == 0 {
            return Err(Error::invalid("learn.envs", "must be at least 1"));
        }
        let device = &gpu.device;
        let lim = &gpu.limits;
        let binding_cap = lim.max_storage_buffer_binding_size.min(lim.max_buffer_size);
        let (j, na) = (game.joint_states, game.joint_actions);
        let theta_bytes = (j * na * 4) as u64;
        if theta_bytes > binding_cap {
            return Err(Error::Device(format!(
                "theta needs {theta_bytes} bytes, more than this adapter binds ({binding_cap})"
            )));
        }
        let belief_bytes = (j * 4) as u64;
        let per_chunk = ((binding_cap / belief_bytes) as usize).min(MAX_CHUNK_ENVS);
        if per_chunk == 0 {
            return Err(Error::Device(
                "one belief is larger than this adapter binds".into(),
            ));
        }
        let tables = Tables::new(&game);
        let pre_start = init(device, "pre_start", bytemuck::cast_slice(&tables.pre_start));
        let pre = init(device, "pre", bytemuck::cast_slice(&tables.pre));
        let support = init(device, "support", bytemuck::cast_slice(&tables.support));
        let likelihood = init(
            device,
            "likelihood",
            bytemuck::cast_slice(&tables.likelihood),
        );
        let initial = init(device, "initial", bytemuck::cast_slice(&tables.initial));
        let theta = storage(device, "theta", j * na * 4);
        let theta_add = storage(device, "theta_add", j * na * 4);
        let theta_weight = storage(device, "theta_weight", j * na * 4);
        let visits = storage(device, "visits", j * na * 4);
        let theta_read = staging(device, "theta_read", j * na * 4);
        let kernels = Kernels {
            predict: kernel(device, &BELIEF_PREDICT),
            normalise: kernel(device, &BELIEF_NORMALISE),
            q: kernel(device, &Q_VALUES),
            vg: kernel(device, &VIRTUAL_GAME),
            key: kernel(device, &BELIEF_KEY),
            reset: kernel(device, &BELIEF_RESET),
            update: kernel(device, &THETA_UPDATE),
        };
        let mut chunks = Vec::new();
        let mut first = 0;
        while first < envs {
            let n = per_chunk.min(envs - first);
            let params = Params::new(&game, n);
            let w = params.mask_words as usize;
            let params_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::bytes_of(&params),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            });
            let actions = storage(device, "actions", n * 4);
            let obs = storage(device, "obs", n * game.robots * 4);
            let skip = storage(device, "skip", n * 4);
            let reset = storage(device, "reset", n * 4);
            let coeff = storage(device, "coeff", n * 4);
            let target = storage(device, "target", n * 4);
            let partial = storage(device, "partial", n * params.blocks as usize * 4);
            let fallback = storage(device, "fallback", n * 4);
            let q = storage(device, "q", n * na * 4);
            let mask = storage(device, "mask", n * w * 4);
            let keys = storage(device, "keys", n * KEY_LEN as usize * 8);
            let beliefs = [
                storage(device, "belief0", n * j * 4),
                storage(device, "belief1", n * j * 4),
            ];
            let model = [&params_buf, &pre_start, &pre, &support, &likelihood];
            let filter_bg = |k: &Kernel, c: usize, last: &[&wgpu::Buffer]| {
                let mut v: Vec<&wgpu::Buffer> = model.to_vec();
                v.extend([&actions, &obs, &skip, &beliefs[c], &beliefs[1 - c]]);
                v.extend(last);
                bind(device, k, &v)
            };
            let per_c = |f: &dyn Fn(usize) -> wgpu::BindGroup| [f(0), f(1)];
            let predict = per_c(&|c| filter_bg(&kernels.predict, c, &[&partial]));
            let normalise = per_c(&|c| filter_bg(&kernels.normalise, c, &[&partial, &fallback]));
            let q_of =
                per_c(&|c| bind(device, &kernels.q, &[&params_buf, &beliefs[c], &theta, &q]));
            let key = per_c(&|c| bind(device, &kernels.key, &[&params_buf, &beliefs[c], &keys]));
            let reset_bg = per_c(&|c| {
                bind(
                    device,
                    &kernels.reset,
                    &[&params_buf, &reset, &initial, &beliefs[c]],
                )
            });
            let update = per_c(&|c| {
                bind(
                    device,
                    &kernels.update,
                    &[
                        &params_buf,
                        &actions,
                        &coeff,
                        &target,
                        &beliefs[c],
                        &theta,
                        &theta_add,
                        &visits,
                        &theta_weight,
                    ],
                )
            });
            let vg = bind(device, &kernels.vg, &[&params_buf, &q, &mask]);
            chunks.push(Chunk {
                first,
                envs: n,
                params,
                q_read: staging(device, "q_read", n * na * 4),
                mask_read: staging(device, "mask_read", n * w * 4),
                keys_read: staging(device, "keys_read", n * KEY_LEN as usize * 8),
                fallback_read: staging(device, "fallback_read", n * 4),
                params_buf,
                actions,
                obs,
                skip,
                reset,
                coeff,
                target,
                fallback,
                q,
                mask,
                keys,
                beliefs,
                predict,
                normalise,
                q_of,
                key,
                reset_bg,
                update,
                vg,
            });
            first += n;
        }
        let mut b = GpuBackend {
            gpu,
            game,
            kernels,
            chunks,
            theta,
            visits,
            theta_read,
            fault: Arc::new(std::sync::Mutex::new(None)),
            sent_actions: Vec::new(),
            cur: 0,
            pending_learn: false,
            pending_reset: vec![1; envs],
            any_reset: true,
            host_u32: Vec::new(),
            host_keys: Vec::new(),
        };
        // theta starts at zero (fresh buffers are zeroed) and every belief at the initial one.
        b.flush();
        Ok(b)
    }

    /// theta (`true`) or the visit counts, read back whole.
    fn read_table(&mut self, theta: bool) -> Vec<f32> {
        self.flush();
        let src = if theta { &self.theta } else { &self.visits };
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(src, 0, &self.theta_read, 0, None);
        self.gpu.queue.submit([enc.finish()]);
        let mut out = Vec::new();
        self.read_back(&[&self.theta_read], |_, bytes| {
            out = bytemuck::cast_slice::<u8, f32>(bytes).to_vec();
        });
        out.truncate(self.game.joint_states * self.game.joint_actions);
        out
    }

    /// Writes theta (`true`) or the visit counts, whole.
    fn write_table(&mut self, theta: bool, data: &[f32]) {
        assert_eq!(
            data.len(),
            self.game.joint_states * self.game.joint_actions,
            "theta and its visit counts have J * U entries"
        );
        self.flush();
        let dst = if theta { &self.theta } else { &self.visits };
        self.gpu
            .queue
            .write_buffer(dst, 0, bytemuck::cast_slice(data));
    }

    fn envs_total(&self) -> usize {
        self.chunks.iter().map(|c| c.envs).sum()
    }

    fn write_params(&self) {
        for c in &self.chunks {
            self.gpu
                .queue
                .write_buffer(&c.params_buf, 0, bytemuck::bytes_of(&c.params));
        }
    }

    /// Records the deferred update and resets at the head of `pass`.
    fn encode_pending(&mut self, pass: &mut wgpu::ComputePass) {
        if std::mem::take(&mut self.pending_learn) {
            pass.set_pipeline(&self.kernels.update.pipelines[0]);
            for c in &self.chunks {
                pass.set_bind_group(0, &c.update[1 - self.cur], &[]);
                let [x, y, z] = (THETA_UPDATE.grid)(&c.params);
                pass.dispatch_workgroups(x, y, z);
            }
            // Every chunk gathers into the one pair of sums, so the cap sees all E.
            pass.set_pipeline(&self.kernels.update.pipelines[1]);
            let c = &self.chunks[0];
            pass.set_bind_group(0, &c.update[1 - self.cur], &[]);
            let [x, y, z] = (THETA_UPDATE.grid)(&c.params);
            pass.dispatch_workgroups(x, y, z);
        }
        if self.any_reset {
            pass.set_pipeline(&self.kernels.reset.pipelines[0]);
            for c in &self.chunks {
                let flags = &self.pending_reset[c.first..c.first + c.envs];
                self.gpu
                    .queue
                    .write_buffer(&c.reset, 0, bytemuck::cast_slice(flags));
                pass.set_bind_group(0, &c.reset_bg[self.cur], &[]);
                let [x, y, z] = (BELIEF_RESET.grid)(&c.params);
                pass.dispatch_workgroups(x, y, z);
            }
            self.pending_reset.fill(0);
            self.any_reset = false;
        }
    }

    /// Submits whatever is deferred.
    fn flush(&mut self) {
        if !self.pending_learn && !self.any_reset {
            return;
        }
        self.write_params();
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.encode_pending(&mut pass);
        }
        self.gpu.queue.submit([enc.finish()]);
    }

    /// Maps the staging buffers, waits, and hands each one's bytes to `take`.
    /// A failed map or a lost device is recorded in `fault` (the trait's `fault` reports it and
    /// the step stops); `take` then sees nothing and the caller's buffers keep their contents.
    fn read_back(&self, buffers: &[&wgpu::Buffer], mut take: impl FnMut(usize, &[u8])) {
        if self.fault().is_some() {
            return;
        }
        for b in buffers {
            let fault = self.fault.clone();
            b.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                if let Err(e) = r {
                    record(&fault, format!("a GPU readback failed: {e}"));
                }
            });
        }
        if let Err(e) = self.gpu.device.poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        }) {
            record(&self.fault, format!("the GPU device was lost: {e}"));
        }
        if self.fault().is_some() {
            return;
        }
        for (i, b) in buffers.iter().enumerate() {
            match b.slice(..).get_mapped_range() {
                Ok(view) => take(i, &view),
                Err(e) => record(
                    &self.fault,
                    format!("a GPU readback could not be mapped: {e}"),
                ),
            }
            b.unmap();
        }
    }

    fn set_delta(&mut self, delta: f64) {
        for c in &mut self.chunks {
            c.params.delta = delta as f32;
        }
    }
}

/// Keeps the first fault: later ones follow from it.
fn record(fault: &std::sync::Mutex<Option<String>>, msg: String) {
    if let Ok(mut f) = fault.lock() {
        f.get_or_insert(msg);
    }
}

impl Backend for GpuBackend {
    fn fault(&self) -> Option<String> {
        self.fault.lock().ok().and_then(|f| f.clone())
    }

    fn describe(&self) -> String {
        format!(
            "gpu: {} ({} chunk{})",
            self.gpu.describe(),
            self.chunks.len(),
            if self.chunks.len() == 1 { "" } else { "s" }
        )
    }

    fn envs(&self) -> usize {
        self.envs_total()
    }

    fn set_theta(&mut self, theta: &[f32]) {
        self.write_table(true, theta);
    }

    fn theta(&mut self) -> Vec<f32> {
        self.read_table(true)
    }

    fn reset(&mut self, envs: &[usize]) {
        for &e in envs {
            self.pending_reset[e] = 1;
            self.any_reset = true;
        }
    }

    fn observe(
        &mut self,
        delta: f64,
        q: &mut [f32],
        mask: &mut [u32],
        keys: Option<&mut [BeliefKey]>,
    ) {
        self.set_delta(delta);
        self.write_params();
        let want_keys = keys.is_some();
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.encode_pending(&mut pass);
            for c in &self.chunks {
                pass.set_pipeline(&self.kernels.q.pipelines[0]);
                pass.set_bind_group(0, &c.q_of[self.cur], &[]);
                let [x, y, z] = (Q_VALUES.grid)(&c.params);
                pass.dispatch_workgroups(x, y, z);
                pass.set_pipeline(&self.kernels.vg.pipelines[0]);
                pass.set_bind_group(0, &c.vg, &[]);
                let [x, y, z] = (VIRTUAL_GAME.grid)(&c.params);
                pass.dispatch_workgroups(x, y, z);
                if want_keys {
                    pass.set_pipeline(&self.kernels.key.pipelines[0]);
                    pass.set_bind_group(0, &c.key[self.cur], &[]);
                    let [x, y, z] = (BELIEF_KEY.grid)(&c.params);
                    pass.dispatch_workgroups(x, y, z);
                }
            }
        }
        for c in &self.chunks {
            enc.copy_buffer_to_buffer(&c.q, 0, &c.q_read, 0, None);
            enc.copy_buffer_to_buffer(&c.mask, 0, &c.mask_read, 0, None);
            if want_keys {
                enc.copy_buffer_to_buffer(&c.keys, 0, &c.keys_read, 0, None);
            }
        }
        self.gpu.queue.submit([enc.finish()]);
        let (na, w) = (
            self.game.joint_actions,
            crate::backend::mask_words(self.game.joint_actions),
        );
        let per = if want_keys { 3 } else { 2 };
        let mut bufs: Vec<&wgpu::Buffer> = Vec::new();
        for c in &self.chunks {
            bufs.push(&c.q_read);
            bufs.push(&c.mask_read);
            if want_keys {
                bufs.push(&c.keys_read);
            }
        }
        let mut host_keys = std::mem::take(&mut self.host_keys);
        host_keys.resize(self.envs_total() * KEY_LEN as usize, KeyEntry::default());
        self.read_back(&bufs, |i, bytes| {
            let c = &self.chunks[i / per];
            match i % per {
                0 => q[c.first * na..(c.first + c.envs) * na]
                    .copy_from_slice(&bytemuck::cast_slice(bytes)[..c.envs * na]),
                1 => mask[c.first * w..(c.first + c.envs) * w]
                    .copy_from_slice(&bytemuck::cast_slice(bytes)[..c.envs * w]),
                _ => {
                    let k = KEY_LEN as usize;
                    host_keys[c.first * k..(c.first + c.envs) * k]
                        .copy_from_slice(&bytemuck::cast_slice(bytes)[..c.envs * k]);
                }
            }
        });
        if let Some(out) = keys {
            for (e, key) in out.iter_mut().enumerate() {
                let entries = &host_keys[e * KEY_LEN as usize..(e + 1) * KEY_LEN as usize];
                *key = BeliefKey::from_pairs(
                    entries
                        .iter()
                        .filter(|k| k.idx != NONE)
                        .map(|k| (k.idx, k.p)),
                );
            }
        }
        self.host_keys = host_keys;
    }

    fn filter(
        &mut self,
        actions: &[u32],
        obs: &[u32],
        skip: &[bool],
        q_next: Option<&mut [f32]>,
    ) -> FilterReport {
        // A deferred update reads this step's actions buffer, about to be overwritten.
        if self.pending_learn {
            self.flush();
        }
        let n = self.game.robots;
        let mut flags = std::mem::take(&mut self.host_u32);
        for c in &self.chunks {
            let r = c.first..c.first + c.envs;
            self.gpu
                .queue
                .write_buffer(&c.actions, 0, bytemuck::cast_slice(&actions[r.clone()]));
            self.gpu.queue.write_buffer(
                &c.obs,
                0,
                bytemuck::cast_slice(&obs[r.start * n..r.end * n]),
            );
            flags.clear();
            flags.extend(skip[r].iter().map(|&s| s as u32));
            self.gpu
                .queue
                .write_buffer(&c.skip, 0, bytemuck::cast_slice(&flags));
        }
        self.host_u32 = flags;
        self.sent_actions.clear();
        self.sent_actions.extend_from_slice(actions);
        self.write_params();
        let next = 1 - self.cur;
        let want_q = q_next.is_some();
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.encode_pending(&mut pass);
            for c in &self.chunks {
                pass.set_pipeline(&self.kernels.predict.pipelines[0]);
                pass.set_bind_group(0, &c.predict[self.cur], &[]);
                let [x, y, z] = (BELIEF_PREDICT.grid)(&c.params);
                pass.dispatch_workgroups(x, y, z);
                pass.set_pipeline(&self.kernels.normalise.pipelines[0]);
                pass.set_bind_group(0, &c.normalise[self.cur], &[]);
                let [x, y, z] = (BELIEF_NORMALISE.grid)(&c.params);
                pass.dispatch_workgroups(x, y, z);
                if want_q {
                    pass.set_pipeline(&self.kernels.q.pipelines[0]);
                    pass.set_bind_group(0, &c.q_of[next], &[]);
                    let [x, y, z] = (Q_VALUES.grid)(&c.params);
                    pass.dispatch_workgroups(x, y, z);
                }
            }
        }
        for c in &self.chunks {
            enc.copy_buffer_to_buffer(&c.fallback, 0, &c.fallback_read, 0, None);
            if want_q {
                enc.copy_buffer_to_buffer(&c.q, 0, &c.q_read, 0, None);
            }
        }
        self.gpu.queue.submit([enc.finish()]);
        self.cur = next;
        let per = if want_q { 2 } else { 1 };
        let mut bufs: Vec<&wgpu::Buffer> = Vec::new();
        for c in &self.chunks {
            bufs.push(&c.fallback_read);
            if want_q {
                bufs.push(&c.q_read);
            }
        }
        let na = self.game.joint_actions;
        let mut report = FilterReport::default();
        let mut q_next = q_next;
        self.read_back(&bufs, |i, bytes| {
            let c = &self.chunks[i / per];
            if i % per == 0 {
                let f: &[u32] = bytemuck::cast_slice(bytes);
                report.fallbacks += f[..c.envs].iter().filter(|&&x| x != 0).count();
            } else if let Some(q) = q_next.as_deref_mut() {
                q[c.first * na..(c.first + c.envs) * na]
                    .copy_from_slice(&bytemuck::cast_slice(bytes)[..c.envs * na]);
            }
        });
        report
    }

    fn learn(
        &mut self,
        form: UpdateForm,
        step: StepSize,
        actions: &[u32],
        coeff: &[f32],
        target: &[f32],
    ) {
        debug_assert_eq!(actions.len(), self.envs_total());
        // Usually what `filter` sent already; the trait lets them differ.
        let resend = self.sent_actions != actions;
        if resend {
            self.sent_actions.clear();
            self.sent_actions.extend_from_slice(actions);
        }
        for c in &mut self.chunks {
            let r = c.first..c.first + c.envs;
            if resend {
                self.gpu.queue.write_buffer(
                    &c.actions,
                    0,
                    bytemuck::cast_slice(&actions[r.clone()]),
                );
            }
            self.gpu
                .queue
                .write_buffer(&c.coeff, 0, bytemuck::cast_slice(&coeff[r.clone()]));
            self.gpu
                .queue
                .write_buffer(&c.target, 0, bytemuck::cast_slice(&target[r]));
            c.params.form = match form {
                UpdateForm::SemiGradient => 0,
                UpdateForm::SoftAggregation => 1,
            };
            (
                c.params.step,
                c.params.alpha0,
                c.params.alpha_scale,
                c.params.alpha_power,
            ) = match step {
                StepSize::Schedule { alpha } => (0, alpha, 1.0, 0.0),
                StepSize::Visits {
                    alpha0,
                    scale,
                    power,
                } => (1, alpha0, scale, power),
            };
        }
        self.pending_learn = true;
    }

    fn visits(&mut self) -> Vec<f32> {
        self.read_table(false)
    }

    fn set_visits(&mut self, visits: &[f32]) {
        self.write_table(false, visits);
    }

    fn save_beliefs(&mut self) -> Vec<SparseBelief> {
        self.flush();
        let j = self.game.joint_states;
        let mut out = Vec::with_capacity(self.envs_total());
        for c in &self.chunks {
            let read = staging(&self.gpu.device, "beliefs_read", c.envs * j * 4);
            let mut enc = self.gpu.device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(&c.beliefs[self.cur], 0, &read, 0, None);
            self.gpu.queue.submit([enc.finish()]);
            self.read_back(&[&read], |_, bytes| {
                let b: &[f32] = bytemuck::cast_slice(bytes);
                for e in 0..c.envs {
                    let (idx, p): (Vec<u32>, Vec<f32>) = b[e * j..(e + 1) * j]
                        .iter()
                        .enumerate()
                        .filter(|(_, p)| **p != 0.0)
                        .map(|(x, &p)| (x as u32, p))
                        .unzip();
                    out.push(SparseBelief {
                        initial: false,
                        idx,
                        p,
                    });
                }
            });
        }
        out
    }

    fn load_beliefs(&mut self, beliefs: &[SparseBelief]) {
        assert_eq!(beliefs.len(), self.envs_total());
        self.flush();
        let j = self.game.joint_states;
        for c in &self.chunks {
            let mut dense = vec![0.0f32; c.envs * j];
            for e in 0..c.envs {
                let b = &beliefs[c.first + e];
                for (&x, &p) in b.idx.iter().zip(&b.p) {
                    dense[e * j + x as usize] = p;
                }
            }
            self.gpu
                .queue
                .write_buffer(&c.beliefs[self.cur], 0, bytemuck::cast_slice(&dense));
        }
        for (e, b) in beliefs.iter().enumerate() {
            if b.initial {
                self.pending_reset[e] = 1;
                self.any_reset = true;
            }
        }
    }

    fn belief(&mut self, env: usize) -> Vec<(usize, f64)> {
        self.flush();
        let j = self.game.joint_states;
        let c = self
            .chunks
            .iter()
            .find(|c| (c.first..c.first + c.envs).contains(&env))
            .expect("environment index in range");
        let read = staging(&self.gpu.device, "belief_read", j * 4);
        let mut enc = self.gpu.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(
            &c.beliefs[self.cur],
            ((env - c.first) * j * 4) as u64,
            &read,
            0,
            Some((j * 4) as u64),
        );
        self.gpu.queue.submit([enc.finish()]);
        let mut out = Vec::new();
        self.read_back(&[&read], |_, bytes| {
            let b: &[f32] = bytemuck::cast_slice(bytes);
            out = b[..j]
                .iter()
                .enumerate()
                .filter(|(_, p)| **p != 0.0)
                .map(|(x, &p)| (x, p as f64))
                .collect();
        });
        out
    }
}
