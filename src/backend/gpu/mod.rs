//! The GPU side: finding an adapter, the kernels' sources and binding tables, and the
//! backend that runs E environments' beliefs on the device (`backend`).
//!
//! A kernel's WGSL is the generated constants of `kernels::layout`, then
//! `shaders/common.wgsl`, then (for the two filter kernels) `shaders/dynamics.wgsl`, then the
//! kernel's own file. Its binding table below is what the Rust side builds bind groups from;
//! a test reflects every shader with naga and checks the two agree.

pub mod backend;
mod resources;

use crate::error::{Error, Result};
use crate::kernels::layout::{Params, VG_BLOCK, wgsl_constants};

pub mod harness;

/// How a binding is declared in WGSL.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    Uniform,
    Read,
    ReadWrite,
}

pub struct KernelSpec {
    pub name: &'static str,
    source: &'static str,
    dynamics: bool,
    pub entry_points: &'static [&'static str],
    /// `bindings[i]` is `@group(0) @binding(i)`.
    pub bindings: &'static [Access],
    /// Workgroups to dispatch for one chunk.
    pub grid: fn(&Params) -> [u32; 3],
}

fn per_state_and_env(p: &Params) -> [u32; 3] {
    [p.blocks, p.envs, 1]
}
fn per_env(p: &Params) -> [u32; 3] {
    [p.envs, 1, 1]
}
fn per_state(p: &Params) -> [u32; 3] {
    [p.blocks, 1, 1]
}
fn per_env_block(p: &Params) -> [u32; 3] {
    [p.envs.div_ceil(VG_BLOCK), 1, 1]
}

use Access::{Read as R, ReadWrite as W, Uniform as U};

pub const BELIEF_PREDICT: KernelSpec = KernelSpec {
    name: "belief_predict",
    source: include_str!("../../../shaders/belief_predict.wgsl"),
    dynamics: true,
    entry_points: &["main"],
    bindings: &[U, R, R, R, R, R, R, R, R, W, W],
    grid: per_state_and_env,
};
pub const BELIEF_NORMALISE: KernelSpec = KernelSpec {
    name: "belief_normalise",
    source: include_str!("../../../shaders/belief_normalise.wgsl"),
    dynamics: true,
    entry_points: &["main"],
    bindings: &[U, R, R, R, R, R, R, R, R, W, R, W],
    grid: per_env,
};
pub const Q_VALUES: KernelSpec = KernelSpec {
    name: "q_values",
    source: include_str!("../../../shaders/q_values.wgsl"),
    dynamics: false,
    entry_points: &["main"],
    bindings: &[U, R, R, W],
    grid: per_env,
};
pub const VIRTUAL_GAME: KernelSpec = KernelSpec {
    name: "virtual_game",
    source: include_str!("../../../shaders/virtual_game.wgsl"),
    dynamics: false,
    entry_points: &["main"],
    bindings: &[U, R, W],
    grid: per_env_block,
};
pub const BELIEF_KEY: KernelSpec = KernelSpec {
    name: "belief_key",
    source: include_str!("../../../shaders/belief_key.wgsl"),
    dynamics: false,
    entry_points: &["main"],
    bindings: &[U, R, W],
    grid: per_env,
};
pub const BELIEF_RESET: KernelSpec = KernelSpec {
    name: "belief_reset",
    source: include_str!("../../../shaders/belief_reset.wgsl"),
    dynamics: false,
    entry_points: &["main"],
    bindings: &[U, R, R, W],
    grid: per_state_and_env,
};
pub const THETA_UPDATE: KernelSpec = KernelSpec {
    name: "theta_update",
    source: include_str!("../../../shaders/theta_update.wgsl"),
    dynamics: false,
    entry_points: &["accumulate", "apply"],
    bindings: &[U, R, R, R, R, W, W, W, W],
    grid: per_state,
};

pub const ALL_KERNELS: [&KernelSpec; 7] = [
    &BELIEF_PREDICT,
    &BELIEF_NORMALISE,
    &Q_VALUES,
    &VIRTUAL_GAME,
    &BELIEF_KEY,
    &BELIEF_RESET,
    &THETA_UPDATE,
];

impl KernelSpec {
    /// The complete WGSL the device compiles.
    pub fn wgsl(&self) -> String {
        let mut s = wgsl_constants();
        s.push_str(include_str!("../../../shaders/common.wgsl"));
        if self.dynamics {
            s.push_str(include_str!("../../../shaders/dynamics.wgsl"));
        }
        s.push_str(self.source);
        s
    }
}

/// A device and its queue, built once and shared by every backend and test.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
}

impl Gpu {
    /// The first Vulkan, Metal or DX12 adapter, or `None`. `WGPU_BACKEND` (and the other wgpu
    /// variables) override the choice: GL only when asked for, since wgpu's GLES backend shares
    /// one context behind a lock that panics after a second's wait, which a slow shader
    /// compile on another thread exceeds. With `hardware_only`, software adapters count as none.
    pub fn open(hardware_only: bool) -> Result<Option<Gpu>> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::PRIMARY;
        let instance = wgpu::Instance::new(desc.with_env());
        let adapter =
            match pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            })) {
                Ok(a) => a,
                Err(_) => return Ok(None),
            };
        let info = adapter.get_info();
        if hardware_only && info.device_type == wgpu::DeviceType::Cpu {
            return Ok(None);
        }
        // The adapter's own limits: the defaults cap a storage binding at 128 MiB.
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("caql"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Device(format!("the GPU adapter refused a device: {e}")))?;
        Ok(Some(Gpu {
            device,
            queue,
            info,
            limits,
        }))
    }

    /// The same device and queue, treated as binding at most `bytes` per buffer: an adapter
    /// with smaller limits, whose backends split their environments into more chunks.
    pub fn with_binding_cap(&self, bytes: u64) -> Gpu {
        let mut limits = self.limits.clone();
        limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(bytes);
        Gpu {
            device: self.device.clone(),
            queue: self.queue.clone(),
            info: self.info.clone(),
            limits,
        }
    }

    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.device_type, self.info.backend
        )
    }
}
