//! A reader for Tony Cassandra's `.POMDP` text format.
//!
//! The whole format is read: header lines in any order (before the first entry that needs
//! them), counts or name lists, every `start` form, `T`/`O`/`R` entries in single-entry, row
//! and matrix forms with `*` wildcards, the `uniform`, `identity` and `reset` keywords, `#`
//! comments, and later entries overriding earlier ones. Transition and observation tables are
//! dense (their size is checked before allocation); rewards are kept as the ordered list of
//! their rules, since the last matching rule wins and a dense `A x S x S x O` table would be
//! large for no use here. Every error names the file, line and column.

mod lex;
mod parse;

use crate::error::Result;
use parse::Parser;
use std::path::Path;

/// Largest dense table this reader allocates (T plus O, f64).
const MAX_TABLE_BYTES: u128 = 2 << 30;
const ROW_TOLERANCE: f64 = 1e-5;
/// The largest .POMDP file read: the navigation models of the benchmarks are under 1 MB, and
/// a file far past this would hold tables beyond `MAX_TABLE_BYTES` anyway.
const MAX_FILE_BYTES: u64 = 1 << 30;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Values {
    Reward,
    Cost,
}

/// One `R:` rule; `None` is the `*` wildcard.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardRule {
    pub action: Option<usize>,
    pub start: Option<usize>,
    pub end: Option<usize>,
    pub obs: Option<usize>,
    pub value: f64,
}

#[derive(Debug, Clone)]
pub struct Pomdp {
    pub discount: f64,
    pub values: Values,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    pub obs_names: Vec<String>,
    pub start: Vec<f64>,
    /// `t[(a * S + s) * S + s2]`
    pub t: Vec<f64>,
    /// `o[(a * S + s2) * O + o]`
    pub o: Vec<f64>,
    pub rewards: Vec<RewardRule>,
}

impl Pomdp {
    pub fn states(&self) -> usize {
        self.state_names.len()
    }
    pub fn actions(&self) -> usize {
        self.action_names.len()
    }
    pub fn observations(&self) -> usize {
        self.obs_names.len()
    }
    pub fn trans(&self, a: usize, s: usize, s2: usize) -> f64 {
        let n = self.states();
        self.t[(a * n + s) * n + s2]
    }
    pub fn obs(&self, a: usize, s2: usize, o: usize) -> f64 {
        self.o[(a * self.states() + s2) * self.observations() + o]
    }
    /// The reward of a transition, as a reward (costs are negated); the last matching rule wins.
    pub fn reward(&self, a: usize, s: usize, s2: usize, o: usize) -> f64 {
        let hit = |r: &Option<usize>, v: usize| r.is_none_or(|x| x == v);
        let v = self
            .rewards
            .iter()
            .rev()
            .find(|r| hit(&r.action, a) && hit(&r.start, s) && hit(&r.end, s2) && hit(&r.obs, o))
            .map_or(0.0, |r| r.value);
        match self.values {
            Values::Reward => v,
            Values::Cost => -v,
        }
    }

    pub fn read(path: &Path) -> Result<Pomdp> {
        let text = crate::error::read_text(path, ".POMDP file", MAX_FILE_BYTES)?;
        Pomdp::parse(&text, path)
    }

    pub fn parse(text: &str, file: &Path) -> Result<Pomdp> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        Parser::new(text, file).run()
    }
}
