//! The backend trait: everything the learner asks of the E parallel beliefs.
//!
//! A backend owns the beliefs of E environments and answers in batches: filter them, evaluate
//! `Q(b, .) = theta^T b`, give each belief's ABAP key, and add one step's summed parameter
//! update to theta. Beliefs never leave the backend; what crosses is O(E * (joint actions +
//! key)) per step, plus theta. The CPU backend (`belief::sparse`) is the reference
//! implementation; every other backend must agree with it within a stated tolerance.

use crate::history::BeliefKey;

/// How one step's parameter update is formed (SPEC section 4, step 6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateForm {
    /// `theta[:, a] += alpha * b * delta` with `delta` given per environment.
    SemiGradient,
    /// `theta[:, a] += alpha * b * (target - theta[:, a])` with `target` given per environment.
    SoftAggregation,
}

/// Per-step summary of the filter.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FilterReport {
    /// Environments whose observation had zero likelihood under the prediction.
    pub fallbacks: usize,
}

pub trait Backend: Send {
    /// A short description, e.g. "cpu (sparse f32, 2 threads)".
    fn describe(&self) -> String;
    fn envs(&self) -> usize;
    /// Sets the listed environments' beliefs to the initial belief.
    fn reset(&mut self, envs: &[usize]);
    /// Filters every belief: joint action `actions[e]`, joint observation
    /// `obs[e * robots .. (e + 1) * robots]`. Environments flagged in `skip` are left as they are.
    fn update(&mut self, actions: &[u32], obs: &[u32], skip: &[bool]) -> FilterReport;
    /// `out[e * U + u] = sum_i b_e(i) theta[i * U + u]`.
    fn q_values(&self, theta: &[f32], out: &mut [f32]);
    /// Each belief's key for the ABAP history.
    fn keys(&self, out: &mut [BeliefKey]);
    /// Adds the step's summed update to theta, for the beliefs as they were before the last
    /// `update` (the update needs `Q(b', .)` first). `coeff[e]` is `alpha * delta` (semi-gradient) or
    /// `alpha` (soft aggregation, then `target[e]` is used); environments with `coeff[e] == 0`
    /// contribute nothing.
    fn apply_update(
        &self,
        theta: &mut [f32],
        form: UpdateForm,
        actions: &[u32],
        coeff: &[f32],
        target: &[f32],
    );
    /// The belief of one environment as (joint state, probability) pairs, for inspection.
    fn belief(&self, env: usize) -> Vec<(usize, f64)>;
}
