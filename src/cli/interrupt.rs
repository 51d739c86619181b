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
    end(sig);
}

/// Removes the files being written, says why in one line, and ends the process with 128 + the
/// signal's number. Async-signal-safe: `unlink`, `write` and `_exit` only.
fn end(sig: libc::c_int) -> ! {
    caql::temp_file::remove_all();
    let line: &[u8] = match sig {
        libc::SIGINT => b"caql: stopped by Ctrl-C (SIGINT); no half-written file is left\n",
        _ => b"caql: stopped by SIGTERM; no half-written file is left\n",
    };
    // SAFETY: `write` and `_exit` are async-signal-safe; the line is static.
    unsafe {
        libc::write(2, line.as_ptr().cast(), line.len());
        libc::_exit(128 + sig)
    }
}

extern "C" fn on_signal_end(sig: libc::c_int) {
    end(sig);
}

/// For every command until one that stops between steps installs its own (`watch`): Ctrl-C or
/// SIGTERM ends the process at once, without the files it was writing under their temporary
/// names. A signal ignored when caql started (a shell's background job) stays ignored.
pub fn end_on_signals() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only calls async-signal-safe functions (`end`); the old action
        // is read into a zeroed struct of the right type.
        unsafe {
            let mut old: libc::sigaction = std::mem::zeroed();
            libc::sigaction(sig, std::ptr::null(), &mut old);
            if old.sa_sigaction == libc::SIG_IGN {
                continue;
            }
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal_end as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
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
