//! Memory estimates, checked against `memory_limit_bytes` before anything that input can scale
//! is allocated: the game's tables, theta and its companions, the relaxed start's value
//! iteration, the environments, the ABAP history, the curve and the evaluation's trials.
//!
//! Each part is an upper estimate of what the code allocates, from the sizes of its types. The
//! one part that depends on the run is a sparse belief: under camera sensing it is counted at
//! `SPARSE_ENTRIES` entries (it keeps about 30 after the first step), under onboard sensing at
//! the whole joint space (it spreads that far). The
//! integration tests compare the total with the peak memory `caql train --json` reports.

use crate::abap::history::Play;
use crate::abap::key::KEY_LEN;
use crate::checkpoint::state::CurveRow;
use crate::config::{Config, Init, Method};
use crate::error::{Error, Result};
use crate::model::navigation::Moves;

/// Entries a sparse belief is counted at (capped by the joint space).
pub const SPARSE_ENTRIES: u128 = 512;
/// The process itself: code, thread stacks, allocator slack.
pub const BASE: u128 = 12 << 20;
/// Operations of the relaxed start's value iteration beyond which it is refused as too slow.
pub const MAX_RELAXED_WORK: u128 = 2_000_000_000_000;
/// Sweeps the value iteration takes to 1e-6 at gamma = 0.95 (about log(1e-6) / log(0.95)).
const SWEEPS: u128 = 270;

/// The sizes an estimate needs, known before the game is built.
#[derive(Debug, Clone, Copy)]
pub struct Sizes {
    pub cells: u128,
    pub robots: u32,
    pub s1: u128,
    pub joint_states: u128,
    pub joint_actions: u128,
}

impl Sizes {
    pub fn new(cells: usize, robots: usize) -> Sizes {
        let s1 = 4 * cells as u128;
        Sizes {
            cells: cells as u128,
            robots: robots as u32,
            s1,
            joint_states: s1.saturating_pow(robots as u32),
            joint_actions: 4u128.pow(robots as u32),
        }
    }
    fn table(&self) -> u128 {
        self.joint_states.saturating_mul(self.joint_actions)
    }
}

/// A named list of byte counts.
#[derive(Debug, Clone, Default)]
pub struct Footprint {
    pub parts: Vec<(&'static str, u128)>,
}

impl Footprint {
    /// The parts' sum and a quarter more for the allocator's slack (vectors that grew by
    /// doubling, freed memory not returned).
    pub fn total(&self) -> u128 {
        let sum = self.parts.iter().fold(0u128, |a, p| a.saturating_add(p.1));
        sum.saturating_add(sum / 4)
    }

    /// Refuses a footprint over `limit`, naming its largest part.
    pub fn check(&self, what: &str, limit: u128) -> Result<()> {
        let need = self.total();
        if need <= limit {
            return Ok(());
        }
        let big = self.parts.iter().max_by_key(|p| p.1).map_or("", |p| p.0);
        Err(Error::TooLarge {
            what: format!("{what} (mostly {big})"),
            need,
            limit,
        })
    }
}

fn size<T>() -> u128 {
    std::mem::size_of::<T>() as u128
}

/// The game's own tables (single-robot moves and their supports, the neighbour lists).
pub fn game(s: Sizes) -> u128 {
    let per_move = size::<Moves>() + 12;
    s.s1 * 4 * per_move + s.cells * (24 + 4 * 4)
}

/// One environment's share of the step's work space, on the host.
fn per_env(cfg: &Config, s: Sizes, gpu: bool) -> u128 {
    let u = s.joint_actions;
    let rng = 160 * (1 + s.robots as u128);
    let near = 2 * cfg.abap.m as u128 * 16;
    let vectors = 2 * u * 4 + u.div_ceil(32) * 4 + size::<crate::abap::key::BeliefKey>() + 96;
    let belief = if gpu {
        // Two dense f32 beliefs on the device, and a readback when checkpointing.
        3 * s.joint_states * 4
    } else {
        // Current and previous sparse beliefs (index and value), and the filter's scratch.
        // Onboard sensing tells little, and its beliefs spread over the joint space.
        let entries = match cfg.game.sensing {
            crate::model::team::SensingKind::Camera => s.joint_states.min(SPARSE_ENTRIES),
            crate::model::team::SensingKind::Onboard => s.joint_states,
        };
        3 * entries * 8
    };
    rng + near + vectors + belief
}

/// The relaxed start's value iteration: Q in f64, V twice, two flags per joint state.
fn relaxed(s: Sizes) -> u128 {
    s.table().saturating_mul(8) + s.joint_states.saturating_mul(8 * 2 + 2)
}

/// The initial belief's mask and support, the predecessor lists, and on the CPU the beliefs
/// kept after it.
fn initial_belief(s: Sizes, gpu: bool) -> u128 {
    let after = if gpu {
        0
    } else {
        crate::backend::cpu::AFTER_INITIAL_ENTRIES as u128 * 8
    };
    s.joint_states.saturating_mul(5) + s.s1 * 4 * 3 * 8 * 2 + s.s1 * 4 * 24 + after
}

/// What training holds at its peak.
pub fn training(cfg: &Config, s: Sizes, gpu: bool) -> Footprint {
    let t = s.table();
    let e = cfg.learn.envs as u128;
    let play = size::<Play>() + KEY_LEN as u128 * 8 + KEY_LEN as u128 * 4 + 64;
    let mut f = Footprint::default();
    f.parts.push(("the process", BASE));
    f.parts.push(("the game's tables", game(s)));
    // theta, the visit counts, the update's two sums, and one copy of theta read back.
    f.parts
        .push(("theta and its visit counts", t.saturating_mul(4 * 5)));
    f.parts.push(("the initial belief", initial_belief(s, gpu)));
    if cfg.learn.init == Init::Relaxed || cfg.learn.method == Method::Qmdp {
        f.parts
            .push(("the relaxed start's value iteration", relaxed(s)));
    }
    f.parts
        .push(("the environments", e.saturating_mul(per_env(cfg, s, gpu))));
    let capacity = cfg.history_capacity() as u128;
    if cfg.team().uses_history() {
        // The plays, their index, and the checkpoint's copy of them.
        f.parts
            .push(("the ABAP history", capacity.saturating_mul(play * 2)));
    }
    let rows = (cfg.learn.transitions / cfg.learn.log_every.max(1)) as u128 + 2;
    f.parts
        .push(("the learning curve", rows * (size::<CurveRow>() + 200)));
    f
}

/// What one evaluation holds at its peak: a batch of environments and one record per trial.
pub fn evaluation(cfg: &Config, s: Sizes, plays: usize, gpu: bool) -> Footprint {
    let b = cfg.eval.batch.min(cfg.eval.trials) as u128;
    let play = size::<Play>() + KEY_LEN as u128 * 12 + 64;
    let mut f = Footprint::default();
    f.parts.push(("the process", BASE));
    f.parts.push(("the game's tables", game(s)));
    f.parts.push(("theta", s.table().saturating_mul(4 * 3)));
    f.parts.push(("the initial belief", initial_belief(s, gpu)));
    f.parts
        .push(("a batch of trials", b.saturating_mul(per_env(cfg, s, gpu))));
    f.parts.push((
        "the trials' returns",
        (cfg.eval.trials as u128).saturating_mul(16),
    ));
    f.parts
        .push(("the ABAP history", (plays as u128).saturating_mul(play)));
    f
}

/// Refuses a relaxed start whose value iteration would run far longer than learning itself.
pub fn check_relaxed_work(s: Sizes) -> Result<()> {
    let moves = 3u128.pow(s.robots);
    let work = s.table().saturating_mul(moves).saturating_mul(SWEEPS);
    if work > MAX_RELAXED_WORK {
        return Err(Error::invalid(
            "learn.init",
            format!(
                "\"relaxed\" would run value iteration over {} joint states x {} joint actions (about {work} operations, over {MAX_RELAXED_WORK}); use learn.init = \"solo\" or \"constant\"",
                s.joint_states, s.joint_actions
            ),
        ));
    }
    Ok(())
}
