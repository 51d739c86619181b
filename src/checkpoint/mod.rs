//! Saved parameters: theta, the step sizes' visit counts (in a mid-run checkpoint) and the ABAP
//! history, in one versioned, checksummed file written atomically (temporary file, fsync,
//! rename), so a crash mid-write leaves the previous file.
//!
//! Layout (little endian): magic `CAQLPARM`, version u32, header length u64, JSON header,
//! theta as f32, the visit counts as f32 (when the header's `visits` says so), the plays (key
//! length u8, 16 indices u32, 16 probabilities f32, action u32, time u64), then an FNV-1a 64
//! checksum of everything before it.

pub mod state;

use crate::abap::history::{History, MAX_CAPACITY, Play};
use crate::abap::key::{BeliefKey, KEY_LEN, Metric};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

const MAGIC: &[u8; 8] = b"CAQLPARM";
pub const VERSION: u32 = 1;
const PLAY_BYTES: usize = 1 + KEY_LEN * 8 + 4 + 8;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub scenario: String,
    pub method: String,
    pub joint_states: usize,
    pub joint_actions: usize,
    pub transitions: u64,
    pub history_capacity: usize,
    pub metric: Metric,
    pub plays: usize,
    /// Present in a mid-run checkpoint: what `caql train --resume` needs besides theta and
    /// the history.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resume: Option<state::Snapshot>,
    /// Whether the per-entry visit counts (`learn.alpha_by = "visits"`) follow theta; a
    /// mid-run checkpoint of such a run holds them.
    #[serde(default)]
    pub visits: bool,
    /// Whether theta (and the counts) hold one more row, the initial belief's own
    /// (`learn.initial_row`), after the J x U table.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub initial_row: bool,
}

/// What a parameter file holds.
#[derive(Debug)]
pub struct Saved {
    pub header: Header,
    pub theta: Vec<f32>,
    /// Theta's shape; `Some` exactly when `header.visits`.
    pub visits: Option<Vec<f32>>,
    pub history: History,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    })
}

/// The file's bytes; `header.visits` is set from `visits`.
pub fn encode(
    header: &Header,
    theta: &[f32],
    visits: Option<&[f32]>,
    history: &History,
) -> Vec<u8> {
    let header = Header {
        visits: visits.is_some(),
        initial_row: theta.len() == (header.joint_states + 1) * header.joint_actions,
        ..header.clone()
    };
    let json = serde_json::to_vec(&header).expect("header serialises");
    let tables = theta.len() + visits.map_or(0, |v| v.len());
    let mut out = Vec::with_capacity(24 + json.len() + tables * 4 + history.len() * PLAY_BYTES + 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    if let Some(v) = visits {
        assert_eq!(v.len(), theta.len(), "visits have theta's shape");
    }
    for v in theta.iter().chain(visits.unwrap_or(&[])) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for p in history.in_order() {
        out.push(p.key.len);
        p.key
            .idx
            .iter()
            .for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
        p.key
            .p
            .iter()
            .for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
        out.extend_from_slice(&p.action.to_le_bytes());
        out.extend_from_slice(&p.time.to_le_bytes());
    }
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Writes `bytes` to `path` via a temporary file of its own in the same folder, fsynced, then
/// renamed over `path`. The temporary name is unique to this process and call (a hidden name
/// beside the target), so no other file is ever touched; on any error it is removed, and the
/// error names `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let io = |e| Error::io(path, e);
    if path.is_dir() {
        return Err(io(std::io::Error::other("is a folder, not a file")));
    }
    let name = path
        .file_name()
        .ok_or_else(|| io(std::io::Error::other("names no file")))?;
    let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.{n}.tmp", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    // Removed by a signal that ends the process before the rename.
    let _watched = crate::temp_file::watch(&tmp);
    let written = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    if let Some(dir) = path.parent().and_then(|d| {
        std::fs::File::open(if d.as_os_str().is_empty() {
            Path::new(".")
        } else {
            d
        })
        .ok()
    }) {
        let _ = dir.sync_all();
    }
    Ok(())
}

/// Removes the temporary files that `write_atomic` calls of processes no longer running left
/// in `dir` (after a `kill -9`, say).
pub fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else {
            continue;
        };
        // `.{file}.{pid}.{n}.tmp`
        let mut parts = rest.rsplitn(3, '.');
        let (Some(_n), Some(pid), Some(_file)) = (parts.next(), parts.next(), parts.next()) else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

pub fn decode(bytes: &[u8], origin: &Path) -> Result<Saved> {
    let bad = |msg: String| Error::invalid(origin.display().to_string(), msg);
    if bytes.len() < 28 || &bytes[..8] != MAGIC {
        return Err(bad(
            "not a caql parameter file (bad magic or too short)".into()
        ));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != VERSION {
        return Err(bad(format!(
            "parameter file version {version}, this caql reads version {VERSION}"
        )));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().unwrap()) {
        return Err(bad(
            "checksum mismatch: the file is truncated or corrupt".into()
        ));
    }
    let hlen = u64::from_le_bytes(body[12..20].try_into().unwrap()) as usize;
    let json = body
        .get(20..20usize.saturating_add(hlen))
        .ok_or_else(|| bad("header runs past the end".into()))?;
    let header: Header =
        serde_json::from_slice(json).map_err(|e| bad(format!("bad header: {e}")))?;
    let n_theta = header
        .joint_states
        .checked_add(header.initial_row as usize)
        .and_then(|rows| rows.checked_mul(header.joint_actions))
        .ok_or_else(|| bad("header sizes overflow".into()))?;
    let tables = if header.visits { 2 } else { 1 };
    let need = n_theta
        .checked_mul(4 * tables)
        .and_then(|t| t.checked_add(header.plays.checked_mul(PLAY_BYTES)?))
        .and_then(|t| t.checked_add(20 + hlen));
    if need != Some(body.len()) {
        return Err(bad(format!(
            "size {} does not match the header ({} parameters, {} plays)",
            bytes.len(),
            n_theta,
            header.plays
        )));
    }
    let mut pos = 20 + hlen;
    let mut word = |n: usize| {
        let s = &body[pos..pos + n];
        pos += n;
        s
    };
    let mut table = || -> Vec<f32> {
        (0..n_theta)
            .map(|_| f32::from_le_bytes(word(4).try_into().unwrap()))
            .collect()
    };
    let theta = table();
    let visits = header.visits.then(&mut table);
    // The checksum says the bytes are as written, not that what was written makes sense.
    if let Some(i) = theta.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!("theta entry {i} is {}", theta[i])));
    }
    if let Some(v) = &visits
        && let Some(i) = v.iter().position(|n| !(n.is_finite() && *n >= 0.0))
    {
        return Err(bad(format!("visit count {i} is {}", v[i])));
    }
    if header.history_capacity > MAX_CAPACITY {
        return Err(bad(format!(
            "a history of capacity {} is over the most, {MAX_CAPACITY}",
            header.history_capacity
        )));
    }
    if header.history_capacity == 0 || header.plays > header.history_capacity {
        return Err(bad(format!(
            "{} plays do not fit a history of capacity {}",
            header.plays, header.history_capacity
        )));
    }
    if let Some(snap) = &header.resume {
        check_snapshot(&header, snap).map_err(bad)?;
    }
    let mut history = History::new(header.history_capacity, header.metric);
    for _ in 0..header.plays {
        let len = word(1)[0];
        let mut key = BeliefKey {
            len,
            ..Default::default()
        };
        for i in 0..KEY_LEN {
            key.idx[i] = u32::from_le_bytes(word(4).try_into().unwrap());
        }
        for i in 0..KEY_LEN {
            key.p[i] = f32::from_le_bytes(word(4).try_into().unwrap());
        }
        let action = u32::from_le_bytes(word(4).try_into().unwrap());
        let time = u64::from_le_bytes(word(8).try_into().unwrap());
        let n = (len as usize).min(KEY_LEN);
        if len == 0
            || len as usize > KEY_LEN
            || (action as usize) >= header.joint_actions
            || key.idx[..n]
                .iter()
                .any(|&x| x as usize >= header.joint_states)
        {
            return Err(bad("a stored play is out of range".into()));
        }
        if key.idx[..n].windows(2).any(|w| w[0] >= w[1]) {
            return Err(bad(
                "a stored play's key has unsorted or repeated joint states".into(),
            ));
        }
        if let Some(p) = key.p[..n]
            .iter()
            .find(|p| !(p.is_finite() && **p >= 0.0 && **p <= 1.0 + 1e-4))
        {
            return Err(bad(format!(
                "a stored play's key holds the probability {p}, outside [0, 1]"
            )));
        }
        // A play is stamped with the transitions before its step, so before the file's count.
        if time > header.transitions {
            return Err(bad(format!(
                "a stored play's time {time} lies past the file's {} transitions",
                header.transitions
            )));
        }
        history.push(Play { key, action, time });
    }
    Ok(Saved {
        header,
        theta,
        visits,
        history,
    })
}

/// A resume state that fits its header: one entry per environment everywhere, beliefs that
/// are distributions over the game's joint states, and counts that agree with each other.
fn check_snapshot(h: &Header, s: &state::Snapshot) -> std::result::Result<(), String> {
    let e = s.states.len();
    if e == 0 {
        return Err("its resume state holds no environments".into());
    }
    if s.beliefs.len() != e
        || s.env_rng.len() != e
        || s.agent_rng.len() != e
        || !(s.episode_steps.is_empty() || s.episode_steps.len() == e)
    {
        return Err("its resume state does not hold one entry per environment".into());
    }
    let robots = s.agent_rng[0].len();
    if robots == 0 || s.agent_rng.iter().any(|a| a.len() != robots) {
        return Err("its resume state holds unequal robot streams".into());
    }
    if s.states.iter().any(|&x| x >= h.joint_states) {
        return Err("its resume state holds a joint state out of range".into());
    }
    if s.totals.t != h.transitions {
        return Err(format!(
            "its resume state is at {} transitions, its header at {}",
            s.totals.t, h.transitions
        ));
    }
    for (i, b) in s.beliefs.iter().enumerate() {
        let bad = |what: &str| Err(format!("saved belief {i} {what}"));
        if b.initial {
            if !b.idx.is_empty() || !b.p.is_empty() {
                return bad("is marked initial but holds entries");
            }
            continue;
        }
        if b.idx.is_empty() || b.idx.len() != b.p.len() {
            return bad("is empty or has unequal index and value lists");
        }
        if b.idx.windows(2).any(|w| w[0] >= w[1])
            || b.idx.last().is_some_and(|&x| x as usize >= h.joint_states)
        {
            return bad("has unsorted, repeated or out-of-range joint states");
        }
        let total: f64 = b.p.iter().map(|&p| p as f64).sum();
        // Zero entries are allowed: the filter keeps an entry whose weight underflowed in f32.
        if b.p.iter().any(|p| !(p.is_finite() && *p >= 0.0)) || (total - 1.0).abs() > 1e-3 {
            return bad("is not a probability distribution");
        }
    }
    Ok(())
}

/// Reads and checks a parameter file. Its first bytes are checked before the rest is read,
/// so a wrong file (a log, a disk image, /dev/zero) costs an error, not its size in memory.
pub fn read(path: &Path) -> Result<Saved> {
    use std::io::Read;
    let io = |e| Error::io(path, e);
    let mut file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(Error::invalid(
            path.display().to_string(),
            "not a regular file, so not a caql parameter file",
        ));
    }
    let mut bytes = Vec::new();
    (&mut file)
        .take(MAGIC.len() as u64)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes[..] != MAGIC[..] {
        // The same message as a whole file's check gives.
        return decode(&bytes, path);
    }
    // `read_to_end` sizes its buffer from the file's length and reports a failed reservation
    // as an error, where reserving here would abort on a file too large for memory.
    file.read_to_end(&mut bytes).map_err(io)?;
    decode(&bytes, path)
}
