//! The initial belief's own row of Q-values (`learn.initial_row`, off by default; docs/model.md,
//! "The first move").
//!
//! Every episode's first decision is made at the initial belief, spread over nearly every joint
//! state, so an update there moves its own Q-values by `alpha |b0|^2` (1e-5 or less): what the
//! team learns of its first move barely reaches them. With this row, `Q(b0, u)` is
//! `sum_x b0(x) theta[x, u] + row[u]`, a feature that is 1 at the initial belief and 0
//! elsewhere, and the row learns at the full step size. It lives on the host beside either
//! backend, and is stored as one more row of theta (its last).

use crate::backend::{StepSize, delta_optimal, mask_words};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitialRow {
    /// Added to the initial belief's Q-value of each joint action.
    pub theta: Vec<f32>,
    /// Each entry's count of updates, for `learn.alpha_by = "visits"` (the feature is 1, so a
    /// count is the number of environments that updated it).
    pub visits: Vec<f32>,
}

impl InitialRow {
    pub fn new(joint_actions: usize) -> InitialRow {
        InitialRow {
            theta: vec![0.0; joint_actions],
            visits: vec![0.0; joint_actions],
        }
    }

    /// A learnt theta's rows split into the backend's (J x U) and the initial row, if it holds
    /// one more row (its last): `theta` is then J x U + U long.
    pub fn split(
        theta: &[f32],
        joint_states: usize,
        joint_actions: usize,
    ) -> (&[f32], Option<&[f32]>) {
        let n = joint_states * joint_actions;
        if theta.len() == n + joint_actions {
            let (table, row) = theta.split_at(n);
            (table, Some(row))
        } else {
            (theta, None)
        }
    }

    /// Adds the row to the Q-values of the environments `at_start` (at the initial belief) and
    /// makes their D_t again from the sums.
    pub fn add_to(
        &self,
        q: &mut [f32],
        mask: &mut [u32],
        delta: f64,
        at_start: impl Fn(usize) -> bool,
    ) {
        let na = self.theta.len();
        let words = mask_words(na);
        for (e, (row, m)) in q
            .chunks_exact_mut(na)
            .zip(mask.chunks_exact_mut(words))
            .enumerate()
        {
            if !at_start(e) {
                continue;
            }
            for (v, r) in row.iter_mut().zip(&self.theta) {
                *v += r;
            }
            delta_optimal(row, delta, m);
        }
    }

    /// One step's update, summed as theta's entries are (docs/model.md, "One update from many
    /// environments"): each environment `at_start` gives its joint action's entry the weight
    /// `alpha` and the term `alpha coeff`, in environment order, and the entry moves by their
    /// sum over `max(1, sum of weights)`. `coeff` is the TD error (semi-gradient).
    pub fn learn(
        &mut self,
        step: StepSize,
        actions: &[u32],
        coeff: &[f32],
        at_start: impl Fn(usize) -> bool,
    ) {
        let na = self.theta.len();
        let (mut total, mut weight) = (vec![0.0f32; na], vec![0.0f32; na]);
        for e in (0..actions.len()).filter(|&e| at_start(e)) {
            let u = actions[e] as usize;
            self.visits[u] += 1.0;
            let w = step.alpha(self.visits[u]);
            total[u] += w * coeff[e];
            weight[u] += w;
        }
        for ((t, s), w) in self.theta.iter_mut().zip(&total).zip(&weight) {
            if *w > 0.0 {
                *t += s / w.max(1.0);
            }
        }
    }
}
