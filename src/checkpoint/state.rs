//! What a checkpoint saves besides theta and the history: the learning curve so far and the
//! state a run needs to go on exactly where it stopped. Plain data, so that the checkpoint
//! layer depends on no part of the trainer.

use crate::belief::sparse::SparseBelief;
use crate::rng::StreamState;
use serde::{Deserialize, Serialize};

/// One learning-curve row (cumulative counts since the start of learning).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    pub transitions: u64,
    pub total_reward: f64,
    pub successes: u64,
    pub collisions: u64,
    pub env_steps_per_s: f64,
    pub delta: f64,
    pub epsilon: f64,
    pub tau: f64,
    /// Share of this row's steps whose joint action was in D_t.
    pub coordination: f64,
    /// Episodes ended since the start (at the goal, or at `learn.episode_limit`).
    #[serde(default)]
    pub episodes: u64,
}

/// The running totals of a learning run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    pub t: u64,
    pub reward: f64,
    pub goals: u64,
    pub collisions: u64,
    pub window_steps: u64,
    pub window_coord: u64,
    pub next_log: u64,
    #[serde(default)]
    pub episodes: u64,
}

/// Everything besides theta and the history that a run needs to go on exactly where it
/// stopped: totals, the curve so far, the true states, every random stream, the beliefs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub totals: Totals,
    pub curve: Vec<CurveRow>,
    pub states: Vec<usize>,
    pub env_rng: Vec<StreamState>,
    pub agent_rng: Vec<Vec<StreamState>>,
    pub beliefs: Vec<SparseBelief>,
    #[serde(default)]
    pub episode_steps: Vec<u64>,
}
