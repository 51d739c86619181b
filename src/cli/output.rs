//! Pictures written whole or not at all: drawn into a hidden file beside the target, renamed
//! into place when done, removed on an error or a signal that ends the process.

use anyhow::Result;
use caql::error::Error;
use std::path::Path;

/// Draws through a hidden file beside `out`, renamed into place when whole.
pub(super) fn via_temp(
    out: &Path,
    draw: impl FnOnce(&Path) -> std::result::Result<(), String>,
) -> Result<()> {
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = out
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}.tmp.{ext}", std::process::id()));
    // Removed by a signal that ends the process before the rename.
    let _watched = caql::temp_file::watch(&tmp);
    match draw(&tmp) {
        Ok(()) => std::fs::rename(&tmp, out).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::io(out, e).into()
        }),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(Error::invalid(out.display().to_string(), e).into())
        }
    }
}
