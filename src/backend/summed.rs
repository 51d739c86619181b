//! The CPU backend's summed theta update (docs/model.md, "Learning") over one range of joint
//! states. Every entry of theta sees its environments' additions in environment order, as in
//! one pass over the environments, so the result depends neither on the cut into ranges nor
//! on the number of threads.
//!
//! Environments just reset hold the initial belief, which spans nearly every joint state with
//! one probability, so at large E they make almost all of the update's additions. An entry
//! (x, a) that no other belief reaches this step gets from them a sequence of additions that
//! depends only on a and on the entry's visit count before the step; and the entries only
//! initial beliefs have ever reached share their counts bit for bit. Such an entry's result is
//! worked out once per (action, count) and reused, with the same operations in the same order.

use super::{StepSize, UpdateForm};
use crate::belief::sparse::{Initial, SparseBelief};

/// What every range's task reads.
pub(super) struct Step<'a> {
    pub prev: &'a [SparseBelief],
    pub init: &'a Initial,
    pub actions: &'a [u32],
    pub coeff: &'a [f32],
    pub target: &'a [f32],
    pub step: StepSize,
    pub form: UpdateForm,
    pub na: usize,
    /// Per joint action, the environments on the initial belief that update it, in order.
    pub initial_by_action: &'a [Vec<u32>],
}

/// One range's slices of theta, the sums and the counts (empty unless counted).
pub(super) struct Range<'a> {
    pub lo: usize,
    pub hi: usize,
    pub theta: &'a mut [f32],
    pub sum: &'a mut [f32],
    pub weight: &'a mut [f32],
    pub visits: &'a mut [f32],
}

/// A range's work space, kept across steps.
#[derive(Debug, Default)]
pub(super) struct Scratch {
    /// Entries with additions in `sum` and `weight`, once per addition to an empty one.
    touched: Vec<u32>,
    /// Per entry, whether a belief other than the initial one reaches it this step.
    reached: Vec<u64>,
    /// Per joint action, the states of such entries (in no order: each entry's additions are
    /// in environment order whatever the order of the entries).
    reached_states: Vec<Vec<u32>>,
    memo: Vec<Memo>,
}

/// The result of the initial beliefs' additions to an entry no other belief reached.
#[derive(Debug, Clone, Copy, Default)]
struct Memo {
    /// (action, count bits) + 1; 0 for an empty slot.
    key: u64,
    visits: f32,
    delta: f32,
    /// How many times the entry would have entered `touched`.
    pushes: u32,
}

const MEMO_SLOTS: usize = 1024;

/// The reuse pass visits each (state of the initial support, joint action) once, about what
/// one environment on the initial belief adds per joint action: it pays from this many such
/// environments per joint action on.
const MEMO_FROM: usize = 2;

/// Adds each touched entry's step and clears its sums.
fn apply(touched: &[u32], theta: &mut [f32], sum: &mut [f32], weight: &mut [f32]) {
    for &k in touched {
        let k = k as usize;
        theta[k] += sum[k] / weight[k].max(1.0);
        sum[k] = 0.0;
        weight[k] = 0.0;
    }
}

/// The step size after an entry's count became `count`, the last one kept: the entries the
/// initial beliefs reach share their counts, so most calls repeat the one before.
struct Alpha {
    step: StepSize,
    last: (u32, f32),
}

impl Alpha {
    fn at(&mut self, count: f32) -> f32 {
        if count.to_bits() != self.last.0 {
            self.last = (count.to_bits(), self.step.alpha(count));
        }
        self.last.1
    }

    /// One addition of probability `p` and coefficient `c` to an entry: its count raised
    /// first (when counted), then its sums. Whether the entry's weight was zero before. The
    /// one pass and the reuse both add through here, so their operations are the same.
    #[inline]
    fn add(
        &mut self,
        counted: bool,
        count: &mut f32,
        sums: (&mut f32, &mut f32),
        p: f32,
        c: f32,
    ) -> bool {
        let step = if counted {
            *count += p;
            self.at(*count)
        } else {
            self.step.alpha(0.0)
        };
        let wk = step * p;
        let empty = *sums.1 == 0.0;
        *sums.0 += wk * c;
        *sums.1 += wk;
        empty
    }
}

/// Per joint action, the environments on the initial belief that update it, in order
/// (`Step::initial_by_action`), into buffers kept across steps.
pub(super) fn initial_by_action(
    prev: &[SparseBelief],
    actions: &[u32],
    coeff: &[f32],
    out: &mut Vec<Vec<u32>>,
    na: usize,
) {
    out.resize_with(na, Vec::new);
    out.iter_mut().for_each(Vec::clear);
    for (e, b) in prev.iter().enumerate() {
        if b.initial && coeff[e] != 0.0 {
            out[actions[e] as usize].push(e as u32);
        }
    }
}

/// Adds the step's updates to the entries of `r`.
pub(super) fn update_range(s: &Step, r: Range, w: &mut Scratch) {
    let na = s.na;
    let counted = matches!(s.step, StepSize::Visits { .. });
    let soft = s.form == UpdateForm::SoftAggregation;
    let mut alpha = Alpha {
        step: s.step,
        last: (f32::NAN.to_bits(), 1.0),
    };
    let Range {
        lo,
        hi,
        theta,
        sum,
        weight,
        visits,
    } = r;
    let in_range = |idx: &[u32]| {
        let from = idx.partition_point(|&x| (x as usize) < lo);
        from..idx.partition_point(|&x| (x as usize) < hi)
    };
    let mut uncounted = 0.0;
    let mut add = |x: usize, p: f32, e: usize, a: usize, touched: &mut Vec<u32>| {
        let k = (x - lo) * na + a;
        let c = if soft {
            s.target[e] - theta[k]
        } else {
            s.coeff[e]
        };
        let count = if counted {
            &mut visits[k]
        } else {
            &mut uncounted
        };
        if alpha.add(counted, count, (&mut sum[k], &mut weight[k]), p, c) {
            touched.push(k as u32);
        }
    };
    let initial: usize = s.initial_by_action.iter().map(Vec::len).sum();
    // With few environments on the initial belief, the marking and the reuse cost more than
    // they save: every addition in one pass over the environments.
    if initial < MEMO_FROM * na {
        for (e, b) in s.prev.iter().enumerate() {
            if s.coeff[e] == 0.0 {
                continue;
            }
            let a = s.actions[e] as usize;
            let idx = if b.initial { &s.init.support } else { &b.idx };
            for i in in_range(idx) {
                let p = if b.initial { s.init.p } else { b.p[i] };
                add(idx[i] as usize, p, e, a, &mut w.touched);
            }
        }
        apply(&w.touched, theta, sum, weight);
        w.touched.clear();
        return;
    }
    let entries = (hi - lo) * na;
    w.reached.clear();
    w.reached.resize(entries.div_ceil(64), 0);
    w.reached_states.resize_with(na, Vec::new);
    w.reached_states.iter_mut().for_each(Vec::clear);
    // The entries the other beliefs reach.
    for (e, b) in s.prev.iter().enumerate() {
        if s.coeff[e] == 0.0 || b.initial {
            continue;
        }
        let a = s.actions[e] as usize;
        for &x in &b.idx[in_range(&b.idx)] {
            let k = (x as usize - lo) * na + a;
            if w.reached[k / 64] >> (k % 64) & 1 == 0 {
                w.reached[k / 64] |= 1 << (k % 64);
                w.reached_states[a].push(x);
            }
        }
    }
    // Those entries, environment by environment as in one pass.
    for (e, b) in s.prev.iter().enumerate() {
        if s.coeff[e] == 0.0 {
            continue;
        }
        let a = s.actions[e] as usize;
        if b.initial {
            for &x in &w.reached_states[a] {
                if s.init.holds(x as usize) {
                    add(x as usize, s.init.p, e, a, &mut w.touched);
                }
            }
        } else {
            for i in in_range(&b.idx) {
                add(b.idx[i] as usize, b.p[i], e, a, &mut w.touched);
            }
        }
    }
    apply(&w.touched, theta, sum, weight);
    w.touched.clear();
    // The rest of the initial support: the same additions, in the same order, from the entry's
    // count alone (and theta's entry, for soft aggregation, which is not reused).
    w.memo.clear();
    w.memo.resize(MEMO_SLOTS, Memo::default());
    let p = s.init.p;
    for &x in &s.init.support[in_range(&s.init.support)] {
        let row = (x as usize - lo) * na;
        for (a, envs) in s.initial_by_action.iter().enumerate() {
            let k = row + a;
            if envs.is_empty() || w.reached[k / 64] >> (k % 64) & 1 == 1 {
                continue;
            }
            let start = if counted { visits[k] } else { 0.0 };
            let key = ((a as u64) << 32 | start.to_bits() as u64) + 1;
            let slot = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 54) as usize;
            let m = match w.memo[slot] {
                m if m.key == key && !soft => m,
                _ => {
                    let (mut count, mut total, mut weight, mut pushes) = (start, 0.0f32, 0.0f32, 0);
                    for &e in envs {
                        let c = if soft {
                            s.target[e as usize] - theta[k]
                        } else {
                            s.coeff[e as usize]
                        };
                        pushes +=
                            alpha.add(counted, &mut count, (&mut total, &mut weight), p, c) as u32;
                    }
                    let m = Memo {
                        key,
                        visits: count,
                        delta: total / weight.max(1.0),
                        pushes,
                    };
                    w.memo[slot] = m;
                    m
                }
            };
            if counted {
                visits[k] = m.visits;
            }
            theta[k] += m.delta;
            // An entry entered twice was cleared by its first entry, and the second adds zero.
            for _ in 1..m.pushes {
                theta[k] += 0.0;
            }
        }
    }
}
