//! The process's CPU time, so that a phase's CPU seconds over its wall seconds tell how many
//! cores it kept busy (`caql bench`: work on one core while the others wait shows there).

/// CPU seconds this process has used on all its threads so far (0 where unknown).
pub fn process_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec for the call to write; the clock id is a constant.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0.0;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
