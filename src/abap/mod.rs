//! Approximate biased adaptive play: the belief keys, the history of past plays with its exact
//! nearest-play index, and BAP's decision rule on the plays nearest the current belief.

pub mod bap;
pub mod history;
pub mod key;
