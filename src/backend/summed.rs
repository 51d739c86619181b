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
use crate::prefetch::prefetch;
use rayon::prelude::*;

/// Joint actions of a two-robot team: the reuse pass's rows of this width take the fast way.
const ROW: usize = 16;

/// How many environments ahead the loops ask for a belief's entries: each belief is two
/// allocations of its own, and its first read would otherwise wait on memory.
const AHEAD: usize = 4;

/// Asks for the entries of the belief `AHEAD` places after the i-th of `envs`.
#[inline]
fn prefetch_ahead(prev: &[SparseBelief], envs: &[u32], i: usize) {
    if let Some(&e) = envs.get(i + AHEAD) {
        let b = &prev[e as usize];
        for v in [b.idx.as_ptr(), b.p.as_ptr().cast()] {
            prefetch(v);
            prefetch(v.wrapping_add(16));
        }
    }
}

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
    /// Whether the step takes the reuse pass (`reuses`).
    pub reuse: bool,
    /// Per environment, the first and last joint state it adds to (`Plan`).
    pub spans: &'a [(u32, u32)],
    /// Where the counts are shared (`Range::shared`): per joint action, the count of its
    /// sharing entries before the step. Empty otherwise.
    pub shared_start: &'a [f32],
    /// Under the semi-gradient form, with the reuse pass: per joint action, the chain of the
    /// entries with its common count (the shared one; 0 where nothing is counted). Empty
    /// otherwise.
    pub leads: &'a [Lead],
}

/// One entry's additions this step: `sum(w c)` and `sum(w)`.
#[derive(Debug, Default, Clone, Copy)]
#[repr(C, align(8))]
pub(super) struct Sum {
    total: f32,
    weight: f32,
}

/// One range's slices of theta, the sums and the counts (empty unless counted).
pub(super) struct Range<'a> {
    pub lo: usize,
    pub hi: usize,
    pub theta: &'a mut [f32],
    pub sums: &'a mut [Sum],
    pub visits: &'a mut [f32],
    /// Per entry, whether its count is its joint action's shared one (`Step::shared_start`)
    /// rather than its own in `visits`: the entries only initial beliefs reach all count
    /// alike, so the reuse pass need not read or write their counts. Empty where not shared.
    pub shared: &'a mut [bool],
}

/// A range's work space, kept across steps.
#[derive(Debug, Default)]
pub(super) struct Scratch {
    /// Entries with additions in `sums`, once per addition to an empty one.
    touched: Vec<u32>,
    /// The environments that add to the range, in order.
    envs: Vec<u32>,
    /// Per entry, whether a belief other than the initial one reaches it this step.
    reached: Vec<u64>,
    /// Per joint action, the states of such entries (in no order: each entry's additions are
    /// in environment order whatever the order of the entries).
    reached_states: Vec<Vec<u32>>,
    memo: Vec<Memo>,
    /// Per joint action.
    chains: Vec<Chains>,
    /// The entries of the reuse pass, their joint actions and their chains.
    entries: Vec<(u32, u32, u32)>,
    /// The joint actions some environment on the initial belief updates.
    actions: Vec<u32>,
    /// Per joint action, the last memo entry found.
    last: Vec<Memo>,
    /// One environment's entries, their probabilities and step sizes (`additions`).
    ks: Vec<u32>,
    ps: Vec<f32>,
    alphas: Vec<f32>,
}

/// Which chain works out the initial beliefs' additions from one starting count.
#[derive(Debug, Clone, Copy, Default)]
struct Memo {
    /// Count bits + 1; 0 for an empty slot.
    key: u64,
    chain: u32,
}

/// One chain's result: the entry's count after the step, its step and how many times it would
/// have entered `touched`.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Lead {
    /// Starting count bits + 1; 0 for none.
    key: u64,
    pub(super) count: f32,
    delta: f32,
    pushes: u32,
}

impl Lead {
    /// The chain of an entry counted `start` that only the environments `envs`, on the
    /// initial belief, update (semi-gradient only: under soft aggregation a chain reads theta).
    fn of(s: &Step, envs: &[u32], start: f32, one: &mut Chains) -> Lead {
        one.clear();
        one.start(start, 0.0);
        one.run(s, envs, false);
        Lead {
            key: start.to_bits() as u64 + 1,
            count: one.count[0],
            delta: one.delta[0],
            pushes: one.pushes[0],
        }
    }
}

/// Adds a chain's step to theta's entry, as `apply` would have after `pushes` entries into
/// `touched`.
#[inline]
fn add_step(theta: &mut f32, delta: f32, pushes: u32) {
    *theta += delta;
    // An entry entered twice was cleared by its first entry, and the second adds zero.
    for _ in 1..pushes {
        *theta += 0.0;
    }
}

/// Per joint action with environments on the initial belief, the chain of the entries whose
/// count is `starts[a]` (`None`: nothing is counted, every start is 0).
pub(super) fn leads(s: &Step, starts: Option<&[f32]>, out: &mut Vec<Lead>) {
    out.clear();
    out.resize(s.na, Lead::default());
    let mut one = Chains::default();
    for (a, envs) in s.initial_by_action.iter().enumerate() {
        if !envs.is_empty() {
            out[a] = Lead::of(s, envs, starts.map_or(0.0, |v| v[a]), &mut one);
        }
    }
}

/// Whether a step with these environments on the initial belief takes the reuse pass. Under
/// the semi-gradient form it visits each (state of the support, joint action updated) once and
/// adds a step worked out before (`Step::leads`), where one pass would make an addition, step
/// size and all, per environment and state: it is the cheaper way whenever an environment
/// holds the initial belief (on CMU* crossing, whose support is 134 000 states and about 26
/// environments a step hold it, it halves the update). Under soft aggregation each entry runs
/// a chain of its own, so it pays only from `MEMO_FROM` environments per joint action on.
pub(super) fn reuses(initial_by_action: &[Vec<u32>], form: UpdateForm) -> bool {
    let initial: usize = initial_by_action.iter().map(Vec::len).sum();
    match form {
        UpdateForm::SemiGradient => initial > 0,
        UpdateForm::SoftAggregation => initial >= MEMO_FROM * initial_by_action.len(),
    }
}

/// The initial beliefs' additions to entries no other belief reached, one chain per starting
/// count (per entry, for soft aggregation): each chain is the sequence of additions one such
/// entry would get, and the chains run side by side, one environment at a time, so that
/// their step sizes are found together.
#[derive(Debug, Default)]
struct Chains {
    count: Vec<f32>,
    total: Vec<f32>,
    weight: Vec<f32>,
    /// How many times the entry would have entered `touched`.
    pushes: Vec<u32>,
    /// Theta's entry (soft aggregation only).
    theta: Vec<f32>,
    alphas: Vec<f32>,
    /// Each chain's step, once it has run.
    delta: Vec<f32>,
}

impl Chains {
    fn clear(&mut self) {
        for v in [
            &mut self.count,
            &mut self.total,
            &mut self.weight,
            &mut self.theta,
        ] {
            v.clear();
        }
        self.pushes.clear();
    }

    fn start(&mut self, count: f32, theta: f32) -> u32 {
        self.count.push(count);
        self.total.push(0.0);
        self.weight.push(0.0);
        self.pushes.push(0);
        self.theta.push(theta);
        self.count.len() as u32 - 1
    }

    /// Every chain's additions from `envs`, in order: the operations of `additions`.
    fn run(&mut self, s: &Step, envs: &[u32], soft: bool) {
        let p = s.init.p;
        for &e in envs {
            let e = e as usize;
            self.alphas.clear();
            match s.step {
                StepSize::Visits {
                    alpha0,
                    scale,
                    power,
                } => {
                    for n in &mut self.count {
                        *n += p;
                    }
                    self.alphas.extend_from_slice(&self.count);
                    super::power::visits_alphas(&mut self.alphas, alpha0, scale, power);
                }
                StepSize::Schedule { .. } => {
                    self.alphas.resize(self.count.len(), s.step.alpha(0.0));
                }
            }
            for i in 0..self.count.len() {
                let c = if soft {
                    s.target[e] - self.theta[i]
                } else {
                    s.coeff[e]
                };
                let wk = self.alphas[i] * p;
                self.pushes[i] += (self.weight[i] == 0.0) as u32;
                self.total[i] += wk * c;
                self.weight[i] += wk;
            }
        }
        self.delta.clear();
        let steps = self.total.iter().zip(&self.weight);
        self.delta.extend(steps.map(|(t, w)| t / w.max(1.0)));
    }
}

/// Memo slots per joint action.
const MEMO_SLOTS: usize = 256;

/// The reuse pass visits each (state of the initial support, joint action) once, about what
/// one environment on the initial belief adds per joint action: it pays from this many such
/// environments per joint action on.
const MEMO_FROM: usize = 2;

/// Adds each touched entry's step and clears its sums.
fn apply(touched: &[u32], theta: &mut [f32], sums: &mut [Sum]) {
    for &k in touched {
        let k = k as usize;
        let Sum { total, weight } = std::mem::take(&mut sums[k]);
        theta[k] += total / weight.max(1.0);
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

/// What an addition from a belief other than the initial one costs the update, against one
/// entry of the reuse pass: it is scattered, and it takes a step size of its own.
const BELIEF_ENTRY_COST: u32 = 8;

/// How one step's update is shared among tasks: ranges of joint states of about equal work,
/// and each environment's span of joint states, so that a range reads only the beliefs that
/// meet it. The beliefs gather where the robots are, so ranges of equal width are not of equal
/// work: one task would be left with most of the step. Where the cuts fall does not change the
/// result (each entry lies in one range, which takes the environments in order), only how
/// evenly the threads share it, so the work is estimated per block of `PLAN_BLOCK` states:
/// the plan runs before the tasks, and a cost per state, on one core, was a tenth of the
/// update.
#[derive(Debug, Default)]
pub(super) struct Plan {
    /// Per block of joint states, the update's work there.
    cost: Vec<u32>,
    /// Per block, how many states of the initial support it holds (the support is fixed, so
    /// this is counted once).
    support: Vec<u32>,
    /// The ranges' bounds, from 0 to the number of joint states.
    pub cuts: Vec<usize>,
    /// Per environment, the first and last joint state it adds to (empty: first > last).
    pub spans: Vec<(u32, u32)>,
}

/// Joint states per block of the plan's estimate.
const PLAN_BLOCK: usize = 64;

/// Environments per task of the plan's estimate.
const PLAN_ENVS: usize = 1024;

/// Environments ahead whose entries the plan asks for.
const PLAN_AHEAD: usize = 6;

impl Plan {
    /// Plans a step over `states` joint states in at most `parts` ranges; `initial`: the
    /// environments on the initial belief by joint action, and whether the reuse pass takes
    /// them (`reuses`).
    pub(super) fn make(
        &mut self,
        prev: &[SparseBelief],
        coeff: &[f32],
        init: &Initial,
        (initial_by_action, reuse): (&[Vec<u32>], bool),
        states: usize,
        parts: usize,
    ) {
        let blocks = states.div_ceil(PLAN_BLOCK);
        let Plan {
            cost,
            support,
            cuts,
            spans,
        } = self;
        if support.len() != blocks {
            support.clear();
            support.resize(blocks, 0);
            for &x in &init.support {
                support[x as usize / PLAN_BLOCK] += 1;
            }
        }
        // The reuse pass visits each active joint action once per state; without it every
        // environment on the initial belief adds to each state of the support. Every state
        // costs a little (its rows are cleared and walked), so ranges stay finite.
        let per_state = if reuse {
            initial_by_action.iter().filter(|v| !v.is_empty()).count()
        } else {
            initial_by_action.iter().map(Vec::len).sum()
        } as u32;
        cost.clear();
        cost.extend((0..blocks).map(|k| {
            let width = PLAN_BLOCK.min(states - k * PLAN_BLOCK) as u32;
            support[k] * per_state + width
        }));
        // The beliefs' part on every core, in sums of integers (their order does not matter).
        spans.resize(prev.len(), (u32::MAX, 0));
        let parts_cost: Vec<Vec<u32>> = spans
            .par_chunks_mut(PLAN_ENVS)
            .zip(prev.par_chunks(PLAN_ENVS).zip(coeff.par_chunks(PLAN_ENVS)))
            .map(|(spans, (prev, coeff))| {
                let mut cost = vec![0u32; blocks];
                // Each belief's entries lie at their own place (this is the step's first read
                // of them): asked for a few environments ahead.
                for (i, ((span, b), &c)) in spans.iter_mut().zip(prev).zip(coeff).enumerate() {
                    if let Some(next) = prev.get(i + PLAN_AHEAD) {
                        prefetch(next.idx.as_ptr());
                        prefetch(
                            next.idx
                                .as_ptr()
                                .wrapping_add(next.idx.len().saturating_sub(1)),
                        );
                    }
                    *span = match (b.idx.first(), b.idx.last()) {
                        _ if c == 0.0 => (u32::MAX, 0),
                        _ if b.initial => (0, u32::MAX),
                        (Some(&first), Some(&last)) => (first, last),
                        _ => (u32::MAX, 0),
                    };
                    if c != 0.0 && !b.initial {
                        for &x in &b.idx {
                            cost[x as usize / PLAN_BLOCK] += BELIEF_ENTRY_COST;
                        }
                    }
                }
                cost
            })
            .collect();
        for part in &parts_cost {
            cost.iter_mut().zip(part).for_each(|(c, p)| *c += p);
        }
        let total: u64 = cost.iter().map(|&c| c as u64).sum();
        let parts = parts.clamp(1, blocks.max(1)) as u64;
        cuts.clear();
        cuts.push(0);
        let mut acc = 0u64;
        for (k, &c) in cost.iter().enumerate() {
            acc += c as u64;
            let end = ((k + 1) * PLAN_BLOCK).min(states);
            if acc * parts >= total * cuts.len() as u64 && end < states {
                cuts.push(end);
            }
        }
        cuts.push(states);
    }
}

/// One environment's entries in the range, `(lo, na, a)`: its states `xs` under joint action
/// a into `w.ks`, their probabilities `ps` (`None`: the initial belief's one, `p`) into
/// `w.ps`.
fn gather<'x>(
    w: &mut Scratch,
    xs: impl Iterator<Item = &'x u32>,
    ps: Option<&[f32]>,
    p: f32,
    (lo, na, a): (usize, usize, usize),
) {
    w.ks.clear();
    w.ks.extend(xs.map(|&x| ((x as usize - lo) * na + a) as u32));
    w.ps.clear();
    match ps {
        Some(ps) => w.ps.extend_from_slice(ps),
        None => w.ps.resize(w.ks.len(), p),
    }
}

/// `gather` of a belief other than the initial one, its entries `at` of the range.
fn gather_belief(
    w: &mut Scratch,
    b: &SparseBelief,
    at: std::ops::Range<usize>,
    place: (usize, usize, usize),
) {
    gather(w, b.idx[at.clone()].iter(), Some(&b.p[at]), 0.0, place);
}

/// The slices one environment's additions write.
struct Sums<'a> {
    theta: &'a [f32],
    sums: &'a mut [Sum],
    visits: &'a mut [f32],
}

/// Environment `e`'s additions to the entries `w.ks` (probabilities `w.ps`), which are
/// distinct: each entry's count raised, then all their step sizes at once (`power`), then
/// the sums. Per entry these are the operations of one addition after another, in the same
/// order, so the result is that of one addition after another.
fn additions(s: &Step, e: usize, r: Sums, w: &mut Scratch) {
    let Sums {
        theta,
        sums,
        visits,
    } = r;
    w.alphas.clear();
    match s.step {
        StepSize::Visits {
            alpha0,
            scale,
            power,
        } => {
            for (&k, &p) in w.ks.iter().zip(&w.ps) {
                let count = &mut visits[k as usize];
                *count += p;
                w.alphas.push(*count);
            }
            super::power::visits_alphas(&mut w.alphas, alpha0, scale, power);
        }
        StepSize::Schedule { .. } => w.alphas.resize(w.ks.len(), s.step.alpha(0.0)),
    }
    let soft = s.form == UpdateForm::SoftAggregation;
    for ((&k, &p), &step) in w.ks.iter().zip(&w.ps).zip(&w.alphas) {
        let k = k as usize;
        let c = if soft {
            s.target[e] - theta[k]
        } else {
            s.coeff[e]
        };
        let wk = step * p;
        let sum = &mut sums[k];
        if sum.weight == 0.0 {
            w.touched.push(k as u32);
        }
        sum.total += wk * c;
        sum.weight += wk;
    }
}

/// Adds the step's updates to the entries of `r`.
pub(super) fn update_range(s: &Step, r: Range, w: &mut Scratch) {
    let na = s.na;
    let counted = matches!(s.step, StepSize::Visits { .. });
    let soft = s.form == UpdateForm::SoftAggregation;
    let Range {
        lo,
        hi,
        theta,
        sums,
        visits,
        shared,
    } = r;
    let in_range = |idx: &[u32]| {
        let from = idx.partition_point(|&x| (x as usize) < lo);
        from..idx.partition_point(|&x| (x as usize) < hi)
    };
    // Only the environments whose span meets the range are read (most beliefs lie in one or
    // two ranges).
    let mut envs = std::mem::take(&mut w.envs);
    envs.clear();
    let meets = |&(_, &(first, last)): &(usize, &(u32, u32))| {
        first as usize <= hi.saturating_sub(1) && last as usize >= lo && lo < hi
    };
    envs.extend(
        s.spans
            .iter()
            .enumerate()
            .filter(meets)
            .map(|(e, _)| e as u32),
    );
    if !s.reuse {
        debug_assert!(
            shared.is_empty(),
            "counts are shared only with the reuse pass"
        );
        for (i, &e) in envs.iter().enumerate() {
            prefetch_ahead(s.prev, &envs, i);
            let (e, b) = (e as usize, &s.prev[e as usize]);
            let a = s.actions[e] as usize;
            if b.initial {
                let support = &s.init.support[in_range(&s.init.support)];
                gather(w, support.iter(), None, s.init.p, (lo, na, a));
            } else {
                gather_belief(w, b, in_range(&b.idx), (lo, na, a));
            }
            let sums = Sums {
                theta,
                sums,
                visits,
            };
            additions(s, e, sums, w);
        }
        apply(&w.touched, theta, sums);
        w.touched.clear();
        w.envs = envs;
        return;
    }
    let entries = (hi - lo) * na;
    w.reached.clear();
    w.reached.resize(entries.div_ceil(64), 0);
    w.reached_states.resize_with(na, Vec::new);
    w.reached_states.iter_mut().for_each(Vec::clear);
    // The entries the other beliefs reach.
    for (i, &e) in envs.iter().enumerate() {
        prefetch_ahead(s.prev, &envs, i);
        let (e, b) = (e as usize, &s.prev[e as usize]);
        if b.initial {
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
    for (i, &e) in envs.iter().enumerate() {
        prefetch_ahead(s.prev, &envs, i);
        let (e, b) = (e as usize, &s.prev[e as usize]);
        let a = s.actions[e] as usize;
        if b.initial {
            // Taken out of the scratch while its own lists are refilled.
            let reached = std::mem::take(&mut w.reached_states[a]);
            let held = reached.iter().filter(|&&x| s.init.holds(x as usize));
            gather(w, held, None, s.init.p, (lo, na, a));
            w.reached_states[a] = reached;
        } else {
            gather_belief(w, b, in_range(&b.idx), (lo, na, a));
        }
        if !shared.is_empty() {
            // These entries leave the shared count: theirs is written out first.
            for &k in &w.ks {
                let k = k as usize;
                if shared[k] {
                    shared[k] = false;
                    visits[k] = s.shared_start[a];
                }
            }
        }
        let sums = Sums {
            theta,
            sums,
            visits,
        };
        additions(s, e, sums, w);
    }
    w.envs = envs;
    apply(&w.touched, theta, sums);
    w.touched.clear();
    // The rest of the initial support: the same additions, in the same order, from the entry's
    // count alone (and theta's entry, for soft aggregation, which is not reused). Per joint
    // action, the entries are grouped by their starting count, and each group's additions are
    // worked out once, side by side with the other groups' (`Chains`). The entries are read and
    // written in the order they lie in memory.
    let support = &s.init.support[in_range(&s.init.support)];
    w.memo.clear();
    w.memo.resize(na * MEMO_SLOTS, Memo::default());
    w.chains.resize_with(na, Chains::default);
    w.chains.iter_mut().for_each(Chains::clear);
    w.entries.clear();
    w.actions.clear();
    let active = s.initial_by_action.iter().enumerate();
    w.actions.extend(
        active
            .filter(|(_, envs)| !envs.is_empty())
            .map(|(a, _)| a as u32),
    );
    // Most entries of an action share one count (those only initial beliefs ever reached:
    // 99% on CMU* follow late in a run), and its chain was worked out before the step
    // (`Step::leads`): those entries are finished as they are met. The other entries go by
    // the table, and each action's last key is tried before it.
    w.last.clear();
    w.last.resize(na, Memo::default());
    // A row whose updated entries all share their action's count and are reached by no other
    // belief takes each action's chain at once: the same additions, side by side. The joint
    // actions not updated add -0.0, which leaves every value as it is.
    let whole = (!shared.is_empty() && na == ROW).then(|| {
        let (mut delta, mut zero, mut active) = ([-0.0f32; ROW], [-0.0f32; ROW], 0u64);
        // The row's sharing flags read as one word: a byte of 1 for each joint action updated.
        let mut sharing = 0u128;
        for &a in &w.actions {
            let (a, lead) = (a as usize, &s.leads[a as usize]);
            delta[a] = lead.delta;
            active |= 1 << a;
            sharing |= 1 << (8 * a);
            // `add_step`'s later additions of 0.0 turn a -0.0 into 0.0, once; -0.0 adds nothing.
            if lead.pushes > 1 {
                zero[a] = 0.0;
            }
        }
        (delta, zero, active, sharing)
    });
    for &x in support {
        let row = (x as usize - lo) * na;
        if let Some((delta, zero, active, sharing)) = &whole {
            // Rows of 16 start at a multiple of 16, so a row's bits lie in one word.
            let unreached = (w.reached[row / 64] >> (row % 64)) & active == 0;
            let flags: &[u8; ROW] = bytemuck::cast_slice(&shared[row..row + ROW])
                .try_into()
                .expect("a row of flags");
            if unreached && u128::from_le_bytes(*flags) & sharing == *sharing {
                let t: &mut [f32; ROW] = (&mut theta[row..row + ROW]).try_into().unwrap();
                for a in 0..ROW {
                    t[a] = (t[a] + delta[a]) + zero[a];
                }
                continue;
            }
        }
        for &a in &w.actions {
            let a = a as usize;
            let k = row + a;
            if w.reached[k / 64] >> (k % 64) & 1 == 1 {
                continue;
            }
            if !shared.is_empty() {
                let lead = &s.leads[a];
                // An entry whose own count is the shared one joins it.
                if shared[k] || visits[k].to_bits() as u64 + 1 == lead.key {
                    if !shared[k] {
                        shared[k] = true;
                    }
                    add_step(&mut theta[k], lead.delta, lead.pushes);
                    continue;
                }
            } else if !counted && let Some(lead) = s.leads.get(a) {
                // Nothing counted: every entry starts at 0, the lead's start.
                add_step(&mut theta[k], lead.delta, lead.pushes);
                continue;
            }
            let start = if counted { visits[k] } else { 0.0 };
            let key = start.to_bits() as u64 + 1;
            let chain = if w.last[a].key == key && !soft {
                w.last[a].chain
            } else {
                let slot =
                    a * MEMO_SLOTS + (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 56) as usize;
                let m = match w.memo[slot] {
                    m if m.key == key && !soft => m,
                    _ => {
                        let chain = w.chains[a].start(start, if soft { theta[k] } else { 0.0 });
                        w.memo[slot] = Memo { key, chain };
                        w.memo[slot]
                    }
                };
                w.last[a] = m;
                m.chain
            };
            w.entries.push((k as u32, a as u32, chain));
        }
    }
    for (chains, envs) in w.chains.iter_mut().zip(s.initial_by_action) {
        chains.run(s, envs, soft);
    }
    for &(k, a, chain) in &w.entries {
        let (k, chain) = (k as usize, chain as usize);
        let chains = &w.chains[a as usize];
        if counted {
            visits[k] = chains.count[chain];
        }
        add_step(&mut theta[k], chains.delta[chain], chains.pushes[chain]);
    }
}
