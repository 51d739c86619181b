//! The team's common belief: the exact f64 reference filter and the batched CPU backend.

pub mod exact;
pub mod sparse;
