//! Saved parameters: theta, the step sizes' visit counts (in a mid-run checkpoint) and the ABAP
//! history, in one versioned, checksummed file written atomically (temporary file, fsync,
//! rename), so a crash mid-write leaves the previous file.
//!
//! Layout (little endian): magic `CAQLPARM`, version u32, header length u64, JSON header,
//! theta as f32, the visit counts as f32 (when the header's `visits` says so), the plays (key
//! length u8, 16 indices u32, 16 probabilities f32, action u32, time u64), then an FNV-1a 64
//! checksum of everything before it.

use crate::error::{Error, Result};
use crate::history::{BeliefKey, History, KEY_LEN, Metric, Play};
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
    pub resume: Option<crate::learn::train::Snapshot>,
    /// Whether the per-entry visit counts (`learn.alpha_by = "visits"`) follow theta; a
    /// mid-run checkpoint of such a run holds them.
    #[serde(default)]
    pub visits: bool,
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

/// Writes `bytes` to `path` via a temporary file in the same folder, fsynced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let io = |e| Error::io(&tmp, e);
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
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
        .checked_mul(header.joint_actions)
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
    let mut history = History::new(header.history_capacity.max(1), header.metric);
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
        if len == 0
            || len as usize > KEY_LEN
            || (action as usize) >= header.joint_actions
            || key.idx[..len as usize]
                .iter()
                .any(|&x| x as usize >= header.joint_states)
        {
            return Err(bad("a stored play is out of range".into()));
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

pub fn read(path: &Path) -> Result<Saved> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode(&bytes, path)
}
