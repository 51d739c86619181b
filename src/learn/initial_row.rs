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

    /// The row a run of `learn` starts with: zeros where `learn.initial_row` asks for one.
    pub fn for_run(learn: &crate::config::LearnConfig, joint_actions: usize) -> Option<InitialRow> {
        learn.initial_row.then(|| InitialRow::new(joint_actions))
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
        const ON_STACK: usize = 64;
        let na = self.theta.len();
        let (mut stack, mut heap) = ([0.0f32; 2 * ON_STACK], Vec::new());
        let sums = crate::scratch::stack_or_heap(&mut stack, &mut heap, 2 * na, 0.0);
        let (total, weight) = sums.split_at_mut(na);
        for e in (0..actions.len()).filter(|&e| at_start(e)) {
            let u = actions[e] as usize;
            self.visits[u] += 1.0;
            let w = step.alpha(self.visits[u]);
            total[u] += w * coeff[e];
            weight[u] += w;
        }
        for ((t, s), w) in self.theta.iter_mut().zip(total.iter()).zip(weight.iter()) {
            if *w > 0.0 {
                *t += s / w.max(1.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_moves_as_an_entry_of_theta_does() {
        let mut r = InitialRow::new(3);
        let step = StepSize::Schedule { alpha: 0.5 };
        // Two environments at the start play joint action 1 (weights sum to 1: a plain sum),
        // one plays 2, one is elsewhere.
        let at_start = |e: usize| e != 3;
        r.learn(step, &[1, 1, 2, 0], &[1.0, 3.0, -4.0, 100.0], at_start);
        assert_eq!(r.theta, vec![0.0, 2.0, -2.0]);
        assert_eq!(r.visits, vec![0.0, 2.0, 1.0]);
        // Four at once on one entry: weights sum to 2, so it moves by their mean error.
        r.learn(step, &[0; 4], &[1.0, 2.0, 3.0, 6.0], |_| true);
        assert_eq!(r.theta[0], 3.0);
        // At the start only: the row adds to the Q-values and D_t is made from the sum.
        let mut q = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut mask = vec![0u32; 2];
        r.add_to(&mut q, &mut mask, 0.1, |e| e == 0);
        assert_eq!(q, vec![3.0, 2.0, -2.0, 0.0, 0.0, 0.0]);
        assert_eq!(mask, vec![0b001, 0]);
    }
}
