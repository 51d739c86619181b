//! What a command runs with besides its arguments: the device, opened once on first use, and
//! whether progress bars are hidden (while jobs run side by side).

use super::args::Cli;
use caql::backend::device::Device;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

pub(crate) struct Session {
    pub(crate) args: Cli,
    pub(crate) device: OnceLock<Device>,
    bars_hidden: AtomicBool,
}

impl Session {
    pub(crate) fn new(args: Cli) -> Session {
        Session {
            args,
            device: OnceLock::new(),
            bars_hidden: AtomicBool::new(false),
        }
    }
    pub(crate) fn hide_bars(&self) {
        self.bars_hidden.store(true, Ordering::Relaxed);
    }
    pub(crate) fn bars_hidden(&self) -> bool {
        self.bars_hidden.load(Ordering::Relaxed)
    }
}

impl std::ops::Deref for Session {
    type Target = Cli;
    fn deref(&self) -> &Cli {
        &self.args
    }
}
