//! The backend trait: everything the learner asks of the E parallel beliefs and of theta.
//!
//! A backend owns the beliefs of E environments and the parameter table theta, and answers in
//! the step's two phases: `observe` (Q-values, the virtual game's sets D_t as bit masks, and
//! the ABAP keys of the current beliefs) and `filter` (the belief update, then the Q-values of
//! the new beliefs for the TD target). `learn` adds the step's summed update, computed on the
//! beliefs before the filter; `reset` returns environments to the initial belief. A backend
//! may defer `learn` and `reset` to its next call, so long as every answer reflects them.
//! Beliefs never leave the backend: what crosses per step is O(E * (joint actions + key)).
//! The CPU backend (`cpu`) is the reference; the GPU backend (`gpu`) must agree with it within
//! a stated tolerance. `device` is the one module that names both: it picks where backends
//! are made. This module names neither.

pub mod cpu;
pub mod device;
pub mod gpu;
pub mod power;
mod pushed;
mod summed;

use crate::abap::key::BeliefKey;
use crate::belief::sparse::SparseBelief;

/// How one step's parameter update is formed (docs/model.md, "Learning").
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateForm {
    /// `theta[:, a] += alpha * b * delta` with `delta` given per environment.
    SemiGradient,
    /// `theta[:, a] += alpha * b * (target - theta[:, a])` with `target` given per environment.
    SoftAggregation,
}

/// Where one update's step size comes from (docs/model.md, "Step sizes"). In both cases
/// `coeff` holds `delta` (semi-gradient) or 1 (soft aggregation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepSize {
    /// One step size `alpha_t` for every entry, from the transition count.
    Schedule { alpha: f32 },
    /// Each entry `k` of theta has its own, `alpha0 (1 + n_k / scale)^(-power)`, where `n_k`
    /// is the belief mass it has been updated with, this update's included. The backend keeps
    /// the counts.
    Visits { alpha0: f32, scale: f32, power: f32 },
}

impl StepSize {
    /// The step size of an entry whose count is `n` (`Schedule` ignores it).
    pub fn alpha(self, n: f32) -> f32 {
        match self {
            StepSize::Schedule { alpha } => alpha,
            StepSize::Visits {
                alpha0,
                scale,
                power,
            } => alpha0 * power::neg_pow(1.0 + n / scale, power),
        }
    }
}

/// Per-step summary of the filter.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FilterReport {
    /// Environments whose observation had zero likelihood under the prediction.
    pub fallbacks: usize,
}

/// Words of one environment's D_t mask.
pub fn mask_words(joint_actions: usize) -> usize {
    joint_actions.div_ceil(32)
}

/// One environment's `D_t = {u : Q(b, u) >= max Q(b, .) - delta}` as `mask_words` bits.
pub fn delta_optimal(q: &[f32], delta: f64, mask: &mut [u32]) {
    let max = q.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    mask.fill(0);
    for (u, &v) in q.iter().enumerate() {
        if v as f64 >= max - delta {
            mask[u / 32] |= 1 << (u % 32);
        }
    }
}

pub fn in_mask(mask: &[u32], u: usize) -> bool {
    mask[u / 32] >> (u % 32) & 1 == 1
}

/// D_t's mask unpacked, one flag per joint action of `in_d`.
pub fn unpack_mask(mask: &[u32], in_d: &mut [bool]) {
    for (u, d) in in_d.iter_mut().enumerate() {
        *d = in_mask(mask, u);
    }
}

pub trait Backend: Send {
    /// A device fault that has made the answers since unreliable (a failed GPU readback, a
    /// lost device); the step stops with `Error::Device` when there is one.
    fn fault(&self) -> Option<String> {
        None
    }
    /// A short description, e.g. "cpu (sparse f32, 2 threads)".
    fn describe(&self) -> String;
    fn envs(&self) -> usize;
    fn set_theta(&mut self, theta: &[f32]);
    fn theta(&mut self) -> Vec<f32>;
    /// Sets the listed environments' beliefs to the initial belief.
    fn reset(&mut self, envs: &[usize]);
    /// For the current beliefs: `q[e * U + u] = sum_i b_e(i) theta[i * U + u]`; the mask of
    /// `D_t = {u : Q(b_e, u) >= max Q(b_e, .) - delta}` in `mask[e * W ..]`; with `keys`, each
    /// belief's ABAP key.
    fn observe(
        &mut self,
        delta: f64,
        q: &mut [f32],
        mask: &mut [u32],
        keys: Option<&mut [BeliefKey]>,
    );
    /// Filters every belief: joint action `actions[e]`, joint observation
    /// `obs[e * robots .. (e + 1) * robots]`; environments flagged in `skip` keep theirs. With
    /// `q_next`, the Q-values of the new beliefs under the current theta.
    fn filter(
        &mut self,
        actions: &[u32],
        obs: &[u32],
        skip: &[bool],
        q_next: Option<&mut [f32]>,
    ) -> FilterReport;
    /// Adds the step's batched update to theta, for the beliefs as they were before the last
    /// `filter` (docs/model.md, "One update from many environments"). Each environment `e`
    /// gives entry `k = (x, a_e)` the weight `w = alpha_k b_e(x)` and the term `w * c`, where
    /// `c` is `coeff[e]` (semi-gradient: `delta`) or `target[e] - theta[k]` (soft aggregation,
    /// theta as before the step); then `theta[k] += sum(w c) / max(1, sum(w))`, so that no
    /// entry moves past its targets however many environments share it. Environments with
    /// `coeff[e] == 0` contribute nothing and count no visits. Environments are taken in
    /// order, so an entry's count and step size follow each environment's update in turn.
    fn learn(
        &mut self,
        form: UpdateForm,
        step: StepSize,
        actions: &[u32],
        coeff: &[f32],
        target: &[f32],
    );
    /// The visit counts `n_k` of `StepSize::Visits` (zeros before any such update).
    fn visits(&mut self) -> Vec<f32>;
    fn set_visits(&mut self, visits: &[f32]);
    /// Every belief, for a checkpoint (valid between steps).
    fn save_beliefs(&mut self) -> Vec<SparseBelief>;
    /// Restores what `save_beliefs` returned.
    fn load_beliefs(&mut self, beliefs: &[SparseBelief]);
    /// The belief of one environment as (joint state, probability) pairs, for inspection.
    fn belief(&mut self, env: usize) -> Vec<(usize, f64)>;
}
