//! The buffers the kernels share: one `#[repr(C)]` mirror per WGSL struct of
//! `shaders/common.wgsl`, the constants the shaders are compiled with, and the model tables
//! (single-robot predecessors, move supports, reading likelihoods, the initial belief).
//!
//! Layout of the per-environment buffers (E environments, J joint states, U joint actions,
//! N robots, W = ceil(U / 32) mask words, B = ceil(J / BLOCK) blocks):
//! beliefs `[E * J]` f32, actions `[E]`, observations `[E * N]`, skip and reset flags `[E]`,
//! partial sums `[E * B]`, fallback flags `[E]`, Q-values `[E * U]`, masks `[E * W]`, keys
//! `[E * KEY_LEN]`, coefficients and targets `[E]`; theta `[J * U]`, row-major by joint state.

use crate::abap::key::KEY_LEN as HISTORY_KEY_LEN;
use crate::model::team::{MAX_ROBOTS as TEAM_MAX_ROBOTS, TeamGame};
use bytemuck::{Pod, Zeroable};

/// Invocations per workgroup of the per-joint-state kernels.
pub const BLOCK: u32 = 256;
/// Invocations per workgroup of `q_values`, and joint actions summed per pass.
pub const Q_BLOCK: u32 = 128;
pub const Q_CHUNK: u32 = 16;
pub const VG_BLOCK: u32 = 64;
pub const KEY_BLOCK: u32 = 64;
pub const KEY_LEN: u32 = HISTORY_KEY_LEN as u32;
pub const MAX_ROBOTS: u32 = TEAM_MAX_ROBOTS as u32;
/// An absent entry (no cell, no key slot).
pub const NONE: u32 = u32::MAX;

/// The WGSL text of every constant above, prepended to each shader.
pub fn wgsl_constants() -> String {
    [
        ("BLOCK", BLOCK),
        ("Q_BLOCK", Q_BLOCK),
        ("Q_CHUNK", Q_CHUNK),
        ("VG_BLOCK", VG_BLOCK),
        ("KEY_BLOCK", KEY_BLOCK),
        ("KEY_LEN", KEY_LEN),
        ("MAX_ROBOTS", MAX_ROBOTS),
        ("NONE", NONE),
    ]
    .iter()
    .map(|(n, v)| format!("const {n}: u32 = {v}u;\n"))
    .collect()
}

/// Mirror of WGSL `Params`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct Params {
    pub envs: u32,
    pub joint_states: u32,
    pub joint_actions: u32,
    pub robots: u32,
    pub s1: u32,
    pub obs_symbols: u32,
    pub mask_words: u32,
    pub blocks: u32,
    pub delta: f32,
    /// 0 semi-gradient, 1 soft aggregation.
    pub form: u32,
    /// 0: one step size, `alpha0`; 1: each entry's own, from its visit count.
    pub step: u32,
    /// `alpha0 (1 + n / alpha_scale)^(-alpha_power)` when `step` is 1.
    pub alpha0: f32,
    pub alpha_scale: f32,
    pub alpha_power: f32,
    pub _pad0: u32,
    pub _pad1: u32,
}

impl Params {
    pub fn new(game: &TeamGame, envs: usize) -> Params {
        let j = game.joint_states as u32;
        let u = game.joint_actions as u32;
        Params {
            envs: envs as u32,
            joint_states: j,
            joint_actions: u,
            robots: game.robots as u32,
            s1: game.s1 as u32,
            obs_symbols: game.obs_symbols() as u32,
            mask_words: u.div_ceil(32),
            blocks: j.div_ceil(BLOCK),
            ..Default::default()
        }
    }
    pub fn j(&self) -> usize {
        self.joint_states as usize
    }
    pub fn u(&self) -> usize {
        self.joint_actions as usize
    }
    pub fn n(&self) -> usize {
        self.robots as usize
    }
    pub fn e(&self) -> usize {
        self.envs as usize
    }
}

/// Mirror of WGSL `Pred`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct Pred {
    pub state: u32,
    pub p: f32,
}

/// Mirror of WGSL `KeyEntry`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct KeyEntry {
    pub idx: u32,
    pub p: f32,
}

/// The model as flat tables.
#[derive(Debug, Clone, PartialEq)]
pub struct Tables {
    /// `pre[pre_start[s * 4 + a] .. pre_start[s * 4 + a + 1]]`: the states that move to `s` under `a`.
    pub pre_start: Vec<u32>,
    pub pre: Vec<Pred>,
    /// `support[(s * 4 + a) * 4 ..][..3]`: the cells a move can end in, `NONE`-padded.
    pub support: Vec<u32>,
    /// `likelihood[s * obs_symbols + z]`: one robot's reading probability.
    pub likelihood: Vec<f32>,
    /// The initial belief, dense.
    pub initial: Vec<f32>,
}

impl Tables {
    pub fn new(game: &TeamGame) -> Tables {
        let s1 = game.s1;
        let mut lists: Vec<Vec<Pred>> = vec![Vec::new(); s1 * 4];
        let mut support = vec![NONE; s1 * 16];
        for s in 0..s1 {
            for a in 0..4 {
                for (to, p) in game.robot_moves(s, a).iter() {
                    lists[to * 4 + a].push(Pred {
                        state: s as u32,
                        p: p as f32,
                    });
                }
                support[(s * 4 + a) * 4..(s * 4 + a) * 4 + 3]
                    .copy_from_slice(game.robot_support(s, a));
            }
        }
        let mut pre_start = vec![0u32];
        let mut pre = Vec::new();
        for l in lists {
            pre.extend(l);
            pre_start.push(pre.len() as u32);
        }
        let z = game.obs_symbols();
        let likelihood = (0..s1 * z)
            .map(|k| game.robot_likelihood(k / z, k % z) as f32)
            .collect();
        let weight: Vec<bool> = (0..game.joint_states)
            .map(|x| game.initial_weight(&game.decode(x)))
            .collect();
        let p = 1.0 / weight.iter().filter(|&&w| w).count() as f32;
        let initial = weight.iter().map(|&w| if w { p } else { 0.0 }).collect();
        Tables {
            pre_start,
            pre,
            support,
            likelihood,
            initial,
        }
    }
}
