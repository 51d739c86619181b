//! The temporary files being written right now, so that a signal that ends the process can
//! remove them first: a file is written beside its target under a hidden name and renamed
//! into place when whole, and a Ctrl-C in between would otherwise leave the hidden one behind.
//!
//! The handler may run on any thread at any moment, so it only swaps pointers out of atomics
//! and calls `unlink`, both async-signal-safe; whoever swaps a path out (the handler or the
//! guard's drop) owns it.

use std::ffi::{CString, c_char};
use std::path::Path;
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, Ordering};

/// At most this many temporary files are watched at once (more are written unwatched).
const SLOTS: usize = 32;

static WRITING: [AtomicPtr<c_char>; SLOTS] = [const { AtomicPtr::new(null_mut()) }; SLOTS];

/// A temporary file watched until this is dropped (after its rename or removal).
#[must_use]
pub struct Watched {
    slot: Option<usize>,
}

/// Watches `path` until the guard is dropped.
pub fn watch(path: &Path) -> Watched {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = CString::new(path.as_os_str().as_bytes()) else {
        return Watched { slot: None };
    };
    let raw = c.into_raw();
    for (i, slot) in WRITING.iter().enumerate() {
        if slot
            .compare_exchange(null_mut(), raw, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
        {
            return Watched { slot: Some(i) };
        }
    }
    // SAFETY: `raw` came from `into_raw` above and was stored nowhere.
    drop(unsafe { CString::from_raw(raw) });
    Watched { slot: None }
}

impl Drop for Watched {
    fn drop(&mut self) {
        if let Some(i) = self.slot {
            let raw = WRITING[i].swap(null_mut(), Ordering::SeqCst);
            if !raw.is_null() {
                // SAFETY: a non-null pointer here came from `into_raw` in `watch`, and the swap
                // made this its only owner.
                drop(unsafe { CString::from_raw(raw) });
            }
        }
    }
}

/// Removes every watched file. Async-signal-safe: for a signal handler about to end the
/// process (the paths it takes are leaked, as the process is ending).
pub fn remove_all() {
    for slot in &WRITING {
        let raw = slot.swap(null_mut(), Ordering::SeqCst);
        if !raw.is_null() {
            // SAFETY: a NUL-terminated path from `watch`, owned here after the swap.
            unsafe { libc::unlink(raw) };
        }
    }
}
