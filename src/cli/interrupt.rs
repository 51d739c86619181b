//! Ctrl-C (SIGINT) and SIGTERM. Every command ends at once on either, with one line and
//! 128 + the signal's number (130 or 143) as shells expect, after removing the files it was
//! writing under their temporary names. During training (`watch`) the first is recorded
//! instead, and training writes a checkpoint and stops between steps; a second one ends the
//! process at once. A local sweep passes the first on to its trainers and waits for them.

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
    let handler = on_signal_end as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only calls async-signal-safe functions (`end`).
    unsafe { install(handler, 0, true) };
}

/// Installs `handler` (with `flags`) for SIGINT and SIGTERM; with `keep_ignored`, not for one
/// ignored at the time.
///
/// # Safety
/// `handler` must be async-signal-safe and of the kind `flags` says.
unsafe fn install(handler: libc::sighandler_t, flags: libc::c_int, keep_ignored: bool) {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the actions are zeroed structs of the right type, filled as sigaction reads
        // them; the caller vouches for the handler.
        unsafe {
            let mut old: libc::sigaction = std::mem::zeroed();
            libc::sigaction(sig, std::ptr::null(), &mut old);
            if keep_ignored && old.sa_sigaction == libc::SIG_IGN {
                continue;
            }
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = handler;
            action.sa_flags = flags;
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
        let handler = on_signal
            as extern "C" fn(libc::c_int, *mut libc::siginfo_t, *mut libc::c_void)
            as libc::sighandler_t;
        // SAFETY: the handler only touches atomics, reads its siginfo and ends as `end` does.
        unsafe { install(handler, libc::SA_SIGINFO, false) };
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
