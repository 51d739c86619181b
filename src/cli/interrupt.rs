//! Ctrl-C (SIGINT) and SIGTERM during training: the first is recorded, and training writes a
//! checkpoint and stops between steps, exiting 128 + the signal's number (130 or 143) as
//! shells expect; a second one ends the process at once. A local sweep passes the first on
//! to its trainers and waits for them.

use std::sync::atomic::{AtomicI32, Ordering};

static SIGNAL: AtomicI32 = AtomicI32::new(0);

/// The sweep that started this process (`SWEEP_PARENT`), or 0.
static SWEEP: AtomicI32 = AtomicI32::new(0);

/// Set by a local sweep on each child's environment: the sweep's pid.
pub const SWEEP_PARENT: &str = "CAQL_SWEEP_PARENT";

extern "C" fn on_signal(sig: libc::c_int, info: *mut libc::siginfo_t, _: *mut libc::c_void) {
    if SIGNAL
        .compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst)
        .is_ok()
    {
        return;
    }
    // A sweep passes a signal on once, but its death signal (PR_SET_PDEATHSIG) comes once per
    // thread of it that dies: a repeat from the sweep lets the checkpoint be written.
    // SAFETY: the kernel hands a valid siginfo to an SA_SIGINFO handler.
    let from = unsafe { (*info).si_pid() };
    let sweep = SWEEP.load(Ordering::SeqCst);
    if sweep != 0 && from == sweep {
        return;
    }
    // SAFETY: `_exit` is async-signal-safe.
    unsafe { libc::_exit(128 + sig) };
}

/// Installs the handlers (once; later calls do nothing).
pub fn watch() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let sweep = std::env::var(SWEEP_PARENT)
            .ok()
            .and_then(|v| v.parse::<i32>().ok())
            .filter(|&p| p > 0 && p == std::os::unix::process::parent_id() as i32);
        SWEEP.store(sweep.unwrap_or(0), Ordering::SeqCst);
        // SAFETY: the handler only touches atomics, reads its siginfo and calls `_exit`.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal
                as extern "C" fn(libc::c_int, *mut libc::siginfo_t, *mut libc::c_void)
                as libc::sighandler_t;
            action.sa_flags = libc::SA_SIGINFO;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(libc::SIGINT, &action, std::ptr::null_mut());
            libc::sigaction(libc::SIGTERM, &action, std::ptr::null_mut());
        }
    });
}

pub fn requested() -> bool {
    received().is_some()
}

/// The first signal received, if any (for passing it on to child processes).
pub fn received() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The exit status for the signal received (130 when none was).
pub fn exit_status() -> i32 {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => 130,
        s => 128 + s,
    }
}
