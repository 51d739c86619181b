//! A belief stored sparsely (sorted joint-state indices and their probabilities), and the
//! initial belief, kept as a flag rather than expanded since it spans almost every joint
//! state. The CPU backend (`backend::cpu`) filters these; checkpoints save them.

use crate::abap::key::{BeliefKey, KEY_LEN};
use crate::model::team::TeamGame;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SparseBelief {
    /// The initial belief (then `idx` and `p` are empty).
    pub initial: bool,
    pub idx: Vec<u32>,
    pub p: Vec<f32>,
}

impl SparseBelief {
    /// A copy of this belief in `into`'s buffers (so that a step allocates nothing).
    pub(crate) fn copy_into(&self, into: SparseBelief) -> SparseBelief {
        let (mut idx, mut p) = (into.idx, into.p);
        idx.clone_from(&self.idx);
        p.clone_from(&self.p);
        SparseBelief {
            initial: self.initial,
            idx,
            p,
        }
    }

    pub(crate) fn get(&self, x: usize, init: &Initial) -> f32 {
        if self.initial {
            return init.prob(x);
        }
        match self.idx.binary_search(&(x as u32)) {
            Ok(k) => self.p[k],
            Err(_) => 0.0,
        }
    }
}

/// The initial belief's support, shared by every environment.
pub struct Initial {
    pub support: Vec<u32>,
    mask: Vec<bool>,
    pub(crate) p: f32,
    /// Its ABAP key (the first entries of the support, all equal).
    pub(crate) key: BeliefKey,
}

impl Initial {
    pub fn new(game: &TeamGame) -> Initial {
        let mask: Vec<bool> = (0..game.joint_states)
            .map(|x| game.initial_weight(&game.decode(x)))
            .collect();
        let support: Vec<u32> = (0..game.joint_states)
            .filter(|&x| mask[x])
            .map(|x| x as u32)
            .collect();
        let p = 1.0 / support.len() as f32;
        let n = support.len().min(KEY_LEN);
        let key = BeliefKey::from_pairs(support[..n].iter().map(|&x| (x, p)));
        Initial {
            support,
            mask,
            p,
            key,
        }
    }
    /// Whether joint state `x` is in the support.
    pub(crate) fn holds(&self, x: usize) -> bool {
        self.mask[x]
    }
    fn prob(&self, x: usize) -> f32 {
        if self.mask[x] { self.p } else { 0.0 }
    }
}
