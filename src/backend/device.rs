//! Where backends are made: `--backend` resolved to the CPU or one opened GPU device, shared
//! by every backend of the process. The only module that names both implementations.

use super::Backend;
use super::cpu::CpuBackend;
use super::gpu::{Gpu, backend::GpuBackend};
use crate::error::Result;
use crate::model::team::TeamGame;
use std::sync::Arc;

/// Which backend to run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// The GPU when a hardware adapter exists, else the CPU.
    Auto,
    /// Any adapter, software ones (lavapipe) included; an error without one.
    Gpu,
    Cpu,
}

impl BackendChoice {
    pub fn parse(s: &str) -> Option<BackendChoice> {
        match s {
            "auto" => Some(BackendChoice::Auto),
            "gpu" => Some(BackendChoice::Gpu),
            "cpu" => Some(BackendChoice::Cpu),
            _ => None,
        }
    }
}

/// Where backends are made: the CPU, or one opened GPU device shared by every backend.
#[derive(Clone)]
pub enum Device {
    Cpu,
    Gpu(Arc<Gpu>),
}

impl Device {
    /// Resolves `--backend`: `auto` takes a hardware adapter when there is one, else the CPU.
    pub fn open(choice: BackendChoice) -> Result<Device> {
        Ok(match choice {
            BackendChoice::Cpu => Device::Cpu,
            BackendChoice::Auto => match Gpu::open(true)? {
                Some(g) => Device::Gpu(Arc::new(g)),
                None => Device::Cpu,
            },
            BackendChoice::Gpu => match Gpu::open(false)? {
                Some(g) => Device::Gpu(Arc::new(g)),
                None => {
                    return Err(crate::error::Error::invalid(
                        "--backend",
                        "gpu: no GPU adapter found (try --backend cpu or auto)",
                    ));
                }
            },
        })
    }

    pub fn describe(&self) -> String {
        match self {
            Device::Cpu => CpuBackend::description(),
            Device::Gpu(g) => format!("gpu: {}", g.describe()),
        }
    }

    pub fn backend(&self, game: &Arc<TeamGame>, envs: usize) -> Result<Box<dyn Backend>> {
        Ok(match self {
            Device::Cpu => Box::new(CpuBackend::new(game.clone(), envs)),
            Device::Gpu(g) => Box::new(GpuBackend::new(g.clone(), game.clone(), envs)?),
        })
    }
}
