//! The exact common-belief filter in f64 over the dense joint space: the reference every
//! batched backend is checked against. `b'(y) ∝ O(z|y) sum_x P(y|x,a) b(x)`, computed by
//! pushing each believed state through the sparse joint kernel.

use crate::model::team::TeamGame;

/// The initial belief: each robot uniform outside its goal cell, the product restricted to
/// valid joint states and renormalised.
pub fn initial(game: &TeamGame) -> Vec<f64> {
    let mut b: Vec<f64> = (0..game.joint_states)
        .map(|x| {
            if game.initial_weight(&game.decode(x)) {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let z: f64 = b.iter().sum();
    b.iter_mut().for_each(|p| *p /= z);
    b
}

/// The prediction step alone: `sum_x P(y|x,u) b(x)`.
pub fn predict(game: &TeamGame, b: &[f64], u: usize) -> Vec<f64> {
    let mut pred = vec![0.0; game.joint_states];
    for (x, &p) in b.iter().enumerate() {
        if p != 0.0 {
            game.for_each_successor(x, u, |y, q| pred[y] += q * p);
        }
    }
    pred
}

/// One filter step. Returns the new belief and whether the observation had zero (or
/// non-finite) likelihood under the prediction, in which case the prediction alone,
/// renormalised, is returned (docs/model.md, "The common belief").
pub fn update(game: &TeamGame, b: &[f64], u: usize, z: &[u32]) -> (Vec<f64>, bool) {
    let pred = predict(game, b, u);
    let mut post: Vec<f64> = pred
        .iter()
        .enumerate()
        .map(|(y, &p)| {
            if p == 0.0 {
                0.0
            } else {
                p * game.likelihood(&game.decode(y), z)
            }
        })
        .collect();
    let norm: f64 = post.iter().sum();
    if norm > 0.0 && norm.is_finite() {
        post.iter_mut().for_each(|p| *p /= norm);
        (post, false)
    } else {
        let s: f64 = pred.iter().sum();
        (pred.into_iter().map(|p| p / s).collect(), true)
    }
}

/// Shannon entropy in nats.
pub fn entropy(b: impl IntoIterator<Item = f64>) -> f64 {
    b.into_iter()
        .filter(|&p| p > 0.0)
        .map(|p| -p * p.ln())
        .sum()
}
