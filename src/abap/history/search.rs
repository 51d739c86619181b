//! The exact search for the m plays nearest a query.
//!
//! A query walks the lists of its states from its most probable one down; a play first met in
//! the j-th list lacks the states before it, so the sum of their terms bounds its distance from
//! below, and the walk stops once that sum exceeds the m-th nearest distance found. Plays that
//! share no state with the query are at exactly `|q| + |p|` (`|.|`: a key's terms against zero)
//! and are visited in increasing `|p|` from the norm order. Every play that might enter the
//! answer is measured with the full distance, and a play is skipped only when a bound exceeds the
//! m-th distance by a margin far above rounding error, so the answer equals a full scan's bit
//! for bit, ties going to the most recent play.

use super::{BUCKETS, History, NormKey, Postings, bucket};
use crate::abap::key::{BeliefKey, KEY_LEN, Metric};
use crate::prefetch::prefetch;

/// One nearest-play answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Near {
    pub dist: f64,
    pub time: u64,
    /// Order of arrival in the history: breaks ties between plays of the same time.
    pub seq: u64,
    pub slot: u32,
    /// The play's joint action, read with its time (one cache line), so that an answer's
    /// reader need not go back to the history for it.
    pub action: u32,
}

impl Eq for Near {}
impl PartialOrd for Near {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Near {
    /// "Less" is nearer: smaller distance, then more recent.
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.dist
            .total_cmp(&o.dist)
            .then(o.time.cmp(&self.time))
            .then(o.seq.cmp(&self.seq))
    }
}

/// Far above the rounding error of either way of computing a distance (keys are at most
/// `KEY_LEN` entries of size at most one), far below any distance that matters.
const MARGIN: f64 = 1e-9;

/// The m-th nearest distance found so far (infinite until m are found).
fn bound(best: &[Near], m: usize) -> f64 {
    if best.len() == m {
        best[m - 1].dist
    } else {
        f64::INFINITY
    }
}

/// Packs each value's f32 bits (of it or 0, if below) above its place into `packed`, so that
/// the integers order as the values to f32 precision, then by place: where the order only
/// decides what is read first, a pair of f64 and index sorts and selects in twice the time.
fn pack(values: impl Iterator<Item = f64>, packed: &mut Vec<u64>) {
    packed.clear();
    packed.extend(
        values
            .enumerate()
            .map(|(i, v)| ((v.max(0.0) as f32).to_bits() as u64) << 32 | i as u64),
    );
}

/// `pack`, with about the m smallest first: for choosing which m bound an answer (any m do).
fn smallest_first(values: impl Iterator<Item = f64>, m: usize, packed: &mut Vec<u64>) {
    pack(values, packed);
    if packed.len() > m {
        packed.select_nth_unstable(m - 1);
    }
}

/// The place packed by `pack`.
#[inline]
fn place_of(packed: u64) -> usize {
    packed as u32 as usize
}

/// What the searches made with one `Scratch` did, summed: `caql bench --history` reports them
/// per query, to show where a search's work goes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SearchCounts {
    pub queries: u64,
    /// The query's states whose lists were walked.
    pub lists: u64,
    pub postings: u64,
    /// Distinct plays met in the lists.
    pub met: u64,
    /// Queries that walked every state's list.
    pub walked_all: u64,
    /// Queries that stopped the walk for the few light plays left (`light_limit`).
    pub light_stops: u64,
    /// Plays met whose bound was loose, measured in full before the final pass.
    pub loose: u64,
    /// Light plays not met, measured in full.
    pub light: u64,
    /// Values (distances or bounds) that went to the final pass.
    pub candidates: u64,
    /// Distances the final pass measured (equal keys are measured once).
    pub distances: u64,
    /// Upper bounds from measuring the m most promising plays met (`upper_bound`).
    pub bounds: u64,
}

/// Per-thread work space of `nearest_in`, reused across queries.
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    /// What the searches with this work space did.
    pub counts: SearchCounts,
    /// Per slot: where the play stands in `list` and `met` (`UNMET` if not met). One table
    /// read per posting, and the passes over the plays met then read `met` in order instead
    /// of gathering from tables as large as the history.
    pub(super) at: Vec<u32>,
    /// The plays met, in the order they were met.
    pub(super) list: Vec<u32>,
    pub(super) cand: Vec<(f64, u32)>,
    /// The selections' values packed with their places (`pack`).
    packed: Vec<u64>,
    values: Vec<f64>,
    /// Beside `list`: each play met's sums over the states walked, and its norm.
    met: Vec<Met>,
    /// The query as a dense vector over joint states (zero elsewhere).
    pub(super) dense: Vec<f32>,
    /// Plays to measure in full, gathered first so that their keys are fetched together.
    measure: Vec<u32>,
    /// The plays met whose bound is loose: (the bound, slot).
    loose: Vec<(f64, u32)>,
    /// The m smallest values measured in full (loose plays, then light ones), increasing.
    measured: Vec<f64>,
}

/// The places of `q`'s entries from the most probable down (ties: the lower place first).
pub(super) fn by_probability(q: &BeliefKey) -> [usize; KEY_LEN] {
    let len = q.len as usize;
    let mut order = [0usize; KEY_LEN];
    for (i, o) in order[..len].iter_mut().enumerate() {
        *o = i;
    }
    order[..len].sort_unstable_by(|&a, &b| q.p[b].total_cmp(&q.p[a]).then(a.cmp(&b)));
    order
}

/// The buckets from `home` outward, alternating above and below: nearest in probability first.
pub(super) fn outward(home: usize) -> impl Iterator<Item = usize> {
    let home = home as isize;
    (0..2 * BUCKETS as isize)
        .map(move |step| {
            home + if step % 2 == 0 {
                step / 2
            } else {
                -(step + 1) / 2
            }
        })
        .filter(|b| (0..BUCKETS as isize).contains(b))
        .map(|b| b as usize)
}

/// `Scratch::at` of a play not met.
pub(super) const UNMET: u32 = u32::MAX;

/// What the walk has summed for one play met.
#[derive(Debug, Default, Clone, Copy)]
struct Met {
    /// Its part of `s` so far.
    shared: f64,
    /// Its terms on the states walked.
    held: f64,
    /// `|p|`.
    norm: f64,
}

/// How many plays per answer the first bound reads (`History::seed_bound`). More give a
/// tighter first bound, but under callgrind on saved MIT crossing and CMU* follow histories
/// each step up from 1 (2, 4, 8) cost more than it saved later.
const SEED_PLAYS: usize = 1;

/// About what measuring one play in full costs, in postings walked: the walk stops early
/// when the light plays left to measure cost less than the lists left to walk.
const MEASURE_COST: usize = 16;

/// Buckets around the query's own holding fewer postings than this are walked without first
/// tightening the bound on what the own bucket found: measuring reads m keys scattered over
/// the history, walking reads lists in order (tried on the saved histories: 48, 128, 256, 512;
/// the last read the fewest keys and cost least).
const REFRESH_AFTER: usize = 512;

/// A lower bound on a play's distance within this fraction of the answer's bound of the
/// play's known value is taken as the play's value; a looser one is replaced by the exact one.
const LOOSE: f64 = 0.5;

/// How many loose plays ahead of the one measured have their keys asked for.
const LOOSE_AHEAD: usize = 8;

/// Lists shorter than this are walked without asking whether the light plays are fewer.
const LIGHT_AFTER: usize = 64;

/// The plays not met in the lists, by increasing norm, at most `m` of each key: equal keys are
/// at one distance from the query, so beyond the m latest none can enter the answer. Early in
/// learning hundreds of plays hold the initial belief's key; the walk jumps past them instead
/// of offering each. Two different keys of one norm and hash would share a run, so once the
/// history has held such a pair (`by_norm::Sorted::mixed`), it takes every play instead.
struct Apart<'a> {
    at: &'a [u32],
    m: usize,
    /// The plays left, up to the limit; cut again past a run after a jump.
    left: &'a [NormKey],
    /// Whether two different keys of one norm and hash have been held.
    mixed: bool,
    key: Option<(u64, u64)>,
    taken: usize,
}

impl<'a> Apart<'a> {
    /// The plays of `|p|` at most `limit`.
    fn new(history: &'a History, at: &'a [u32], m: usize, limit: f64) -> Apart<'a> {
        let sorted = history.by_norm();
        let end = limit.max(0.0).to_bits();
        let left = &sorted.keys[..sorted.keys.partition_point(|e| e.0 <= end)];
        Apart {
            at,
            m,
            left,
            mixed: sorted.mixed,
            key: None,
            taken: 0,
        }
    }
}

impl Iterator for Apart<'_> {
    type Item = u32;
    fn next(&mut self) -> Option<u32> {
        loop {
            let (e, rest) = self.left.split_first()?;
            let key = Some((e.0, e.1));
            if key == self.key && self.taken == self.m && !self.mixed {
                self.left = &rest[rest.partition_point(|r| (r.0, r.1) == (e.0, e.1))..];
                continue;
            }
            self.left = rest;
            if self.at[e.4 as usize] != UNMET {
                continue;
            }
            if key != self.key {
                (self.key, self.taken) = (key, 0);
            }
            self.taken += 1;
            return Some(e.4);
        }
    }
}

impl History {
    /// The `m` plays nearest `q`, nearest first (ties: most recent first), by the index.
    pub fn nearest(&self, q: &BeliefKey, m: usize) -> Vec<Near> {
        self.nearest_in(q, m, &mut Scratch::default())
    }

    /// `nearest` with a caller's work space (one per thread).
    ///
    /// The query's states are taken from the most to the least probable. Walking a state's list
    /// adds that state's part of `s` to each play met, and a play first met in the j-th list
    /// lacks the j - 1 states before it, so every play not yet met is at least the sum of their
    /// terms away. The walk stops once that sum exceeds the m-th smallest distance a play met can
    /// have at most (`|q| + |p| - 2 s` so far), which for a concentrated belief is after a few
    /// lists. Then a bound on what the lists not walked could still add (`Metric::overlap_bound`)
    /// leaves the few plays that can enter the answer; only those are read and measured. Where
    /// the plays not met that could still be near are few and light (`light_limit`), the walk
    /// stops sooner and measures those instead.
    pub fn nearest_in(&self, q: &BeliefKey, m: usize, w: &mut Scratch) -> Vec<Near> {
        let n = self.plays.len();
        if m == 0 || n == 0 {
            return Vec::new();
        }
        if w.at.len() < n {
            w.at.resize(n, UNMET);
        }
        w.list.clear();
        w.met.clear();
        w.counts.queries += 1;
        let len = q.len as usize;
        let order = by_probability(q);
        let qn = self.norm(q);
        self.spread(q, w);
        // `lacking`: the terms of the states walked, which every play not yet met lacks.
        // `rest`: the terms of the states not walked, summed from the smallest up (`after`),
        // never as |q| minus the walked ones: a tail of 1e-9 entries vanishes from |q| in
        // rounding yet can move a distance by more than the margin. `upper`: a bound on the
        // m-th nearest distance, which only falls as lists are walked.
        let mut after = [0.0f64; KEY_LEN + 1];
        for j in (0..len).rev() {
            after[j] = after[j + 1] + self.metric.term(q.p[order[j]], 0.0);
        }
        let (mut lacking, mut rest) = (0.0, after[0]);
        let mut upper = match q.len {
            0 => f64::INFINITY,
            _ => self.seed_bound(q.idx[order[0]], q.p[order[0]], qn, m, w),
        };
        // Any m plays are at most `|q| + |p|` away: the m lightest bound the answer too, and
        // for a query far from every play met (the lightest are broad beliefs) that is tight.
        if let Some(e) = self.by_norm().keys.get(m - 1) {
            upper = upper.min(qn + f64::from_bits(e.0));
        }
        // Each state's lists, and the postings of the states from j on (`left`), looked up
        // once the walk goes past its first state (most queries stop there).
        let mut lists = [None; KEY_LEN];
        let mut left = [0usize; KEY_LEN + 1];
        let mut walked_all = true;
        // Set when the walk stops early because the plays not met that could still be near
        // are few and light: `lacking` and `rest` then, which give the largest `|p|` such a
        // play can have (`light_limit`).
        let mut light = None;
        let mut recheck = upper / 2.0;
        // Whether `at` holds the plays met: the first list meets each play once, so its walk
        // appends them without it, and they are placed only if something reads it.
        let mut placed = false;
        for (j, &i) in order[..len].iter().enumerate() {
            if lacking > upper + MARGIN {
                walked_all = false;
                break;
            }
            if j == 1 {
                Self::place(w);
                placed = true;
                for k in (1..len).rev() {
                    lists[k] = self.postings(q.idx[order[k]]);
                    left[k] = left[k + 1] + lists[k].map_or(0, Postings::len);
                }
            }
            if j > 0 && left[j] >= LIGHT_AFTER {
                let limit = self.light_limit(lacking, rest, upper);
                if self.light_count(m, limit, &w.at) <= left[j] / MEASURE_COST {
                    (walked_all, light) = (false, Some((lacking, rest)));
                    break;
                }
            }
            let qx = q.p[i];
            w.counts.lists += 1;
            let own = self.metric.term(qx, 0.0);
            rest = after[j + 1];
            lacking += own;
            let found = if j == 0 {
                self.postings(q.idx[i])
            } else {
                lists[j]
            };
            let Some(lists) = found else {
                continue;
            };
            // A play whose probability at x is more than `reach` from the query's has a term
            // there alone beyond the m-th distance (with the margin), so it is not in the
            // answer: its bucket is left unwalked. Such a play may still be met at another
            // state; whatever its bounds say there, its measured distance keeps it out.
            let reach = |upper: f64| match self.metric {
                Metric::L2 => (upper + MARGIN).sqrt(),
                Metric::L1 => upper + MARGIN,
            };
            // Bucket b holds probabilities in [b, b + 1) / BUCKETS, widened for the rounding
            // of `bucket`. The buckets within reach, other than the query's own, that hold
            // postings, as bits: most are empty, and testing each by a branch missed often.
            let home = bucket(qx);
            let around = |reach: f64| {
                let mut within = 0u16;
                for b in 0..BUCKETS {
                    let (from, to) = (b as f64 / BUCKETS as f64, (b + 1) as f64 / BUCKETS as f64);
                    let near = to + 1e-6 >= qx as f64 - reach && from - 1e-6 <= qx as f64 + reach;
                    within |= (near as u16) << b;
                }
                within & lists.held & !(1 << home)
            };
            let buckets = |mut bits: u16| {
                std::iter::from_fn(move || {
                    let b = bits.trailing_zeros() as usize;
                    bits &= bits.wrapping_sub(1);
                    (b < BUCKETS).then_some(b)
                })
            };
            // The query's own bucket first: the plays there are the likeliest to be near, and
            // where many postings lie in the buckets around it, the bound they give may leave
            // those unwalked.
            self.walk(lists.live(home), qx, j == 0, w);
            let held = around(reach(upper));
            let postings: usize = buckets(held).map(|b| lists.buckets[b].len()).sum();
            if postings >= REFRESH_AFTER && w.list.len() >= m {
                upper = upper.min(self.upper_bound(qn, m, w));
            }
            for b in buckets(around(reach(upper))) {
                self.walk(lists.buckets[b].live(), qx, j == 0, w);
            }
            // The bound costs a pass over the plays met, so it is sought again only once
            // `lacking` has come halfway to it: a query whose nearest plays are far walks all
            // its lists without paying for it at each.
            if w.list.len() >= m && lacking >= recheck {
                upper = upper.min(self.upper_bound(qn, m, w));
                recheck = lacking + (upper - lacking) / 2.0;
            }
        }
        w.counts.met += w.list.len() as u64;
        if !placed && (walked_all || light.is_some()) {
            Self::place(w);
            placed = true;
        }
        w.counts.walked_all += walked_all as u64;
        w.counts.light_stops += light.is_some() as u64;
        w.cand.clear();
        w.loose.clear();
        // The plays met that the states not walked could still bring within `upper`.
        for (&slot, met) in w.list.iter().zip(&w.met) {
            let Met { shared, held, norm } = *met;
            let known = qn + norm - 2.0 * shared;
            let near = if !walked_all {
                // The play's terms off the walked states, by subtraction: allow for its
                // rounding, which the bound would otherwise take for certainty.
                // A tight lower bound is its value: the final pass measures in full every
                // play whose value is within the m-th distance found, and reading its key
                // here as well would read it twice. A loose one would send too many there.
                // Both tests ask only how `2 overlap_bound` compares with a number, which for
                // L2 needs no square root; the bound itself only for the plays kept.
                let others = (norm - held).max(0.0) + 1e-14 * norm;
                if self
                    .metric
                    .overlap_below(rest, others, known - (upper + MARGIN))
                {
                    continue;
                }
                let bound = known - 2.0 * self.metric.overlap_bound(rest, others);
                if !self.metric.overlap_below(rest, others, LOOSE * upper) {
                    w.loose.push((bound, slot));
                    continue;
                }
                bound
            } else {
                known
            };
            if near <= upper + MARGIN {
                w.cand.push((near, slot));
            }
        }
        // The loose ones measured in full, the lowest bound first: each value measured is a
        // play's distance (up to rounding), so the m-th smallest bounds the answer, and a
        // play whose bound lies beyond it is left unread.
        pack(w.loose.iter().map(|l| l.0), &mut w.packed);
        w.packed.sort_unstable();
        w.measured.clear();
        let read = |k: &u64| self.prefetch_key(w.loose[place_of(*k)].1);
        w.packed.iter().take(LOOSE_AHEAD).for_each(read);
        for (i, k) in w.packed.iter().enumerate() {
            if let Some(ahead) = w.packed.get(i + LOOSE_AHEAD) {
                read(ahead);
            }
            let (lower, slot) = w.loose[place_of(*k)];
            if lower > upper + MARGIN {
                continue;
            }
            w.counts.loose += 1;
            let near = qn + self.norms[slot as usize] - 2.0 * self.overlap(&w.dense, slot as usize);
            if near <= upper + MARGIN {
                w.cand.push((near, slot));
                if Self::keep_measured(&mut w.measured, near, m) {
                    upper = upper.min(w.measured[m - 1]);
                }
            }
        }
        // The light plays not met, measured in full: no other play left unmet can be near.
        // Their limit follows the bound, which the loose plays may have tightened since the
        // walk stopped, and which each light play measured may tighten again: they come
        // lightest first, so the first beyond the limit ends them.
        if let Some((lacking, rest)) = light {
            // Plays of one key come in a run (`Apart`): measured once.
            let mut run = (u64::MAX, u64::MAX, 0.0);
            let mixed = self.by_norm().mixed;
            let mut limit = self.light_limit(lacking, rest, upper);
            w.measure.clear();
            w.measure.extend(Apart::new(self, &w.at, m, limit));
            w.measure.iter().for_each(|&s| self.prefetch_key(s));
            for &slot in &w.measure {
                let s = slot as usize;
                if self.norms[s] > limit {
                    break;
                }
                w.counts.light += 1;
                let (n, h) = (self.norms[s].to_bits(), self.hashes[s]);
                if (n, h) != (run.0, run.1) || mixed {
                    run = (n, h, qn + self.norms[s] - 2.0 * self.overlap(&w.dense, s));
                }
                let near = run.2;
                if near <= upper + MARGIN {
                    w.cand.push((near, slot));
                    if Self::keep_measured(&mut w.measured, near, m) {
                        upper = upper.min(w.measured[m - 1]);
                        limit = self.light_limit(lacking, rest, upper);
                    }
                }
            }
        }
        Self::unspread(q, w);
        // Plays that share no state with q are at exactly |q| + |p|: taken in increasing |p|,
        // at least m of them while fewer than m plays were met.
        if walked_all {
            let mut apart = Apart::new(self, &w.at, m, f64::INFINITY)
                .map(|slot| (qn + self.norms[slot as usize], slot));
            let before = w.cand.len();
            w.cand.extend(apart.by_ref().take(m));
            if w.cand.len() > before {
                w.values.clear();
                w.values.extend(w.cand.iter().map(|c| c.0));
                let mth = if w.values.len() >= m {
                    *w.values.select_nth_unstable_by(m - 1, f64::total_cmp).1
                } else {
                    f64::INFINITY
                };
                let limit = upper.min(mth) + MARGIN;
                w.cand.extend(apart.take_while(|c| c.0 <= limit));
            }
        }
        if placed {
            for &slot in &w.list {
                w.at[slot as usize] = UNMET;
            }
        }
        // Each value is a play's distance or a lower bound on it: the m smallest are measured
        // first, then every other whose value is within the m-th distance found.
        w.counts.candidates += w.cand.len() as u64;
        let mut best = Vec::with_capacity(m + 1);
        if w.cand.len() > m {
            w.cand
                .select_nth_unstable_by(m - 1, |a, b| a.0.total_cmp(&b.0));
        }
        // Plays with one key are common early in learning (every environment at the start sees
        // the same); they have one distance, so a small cache keyed by `near` measures it once.
        let mut seen = [(u32::MAX, 0.0f64); 64];
        w.cand
            .iter()
            .take(m)
            .for_each(|&(_, s)| self.prefetch_key(s));
        for i in 0..w.cand.len() {
            let (near, slot) = w.cand[i];
            if near > bound(&best, m) + MARGIN {
                continue;
            }
            let key = &self.plays[slot as usize].key;
            let at = (near.to_bits().wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 58) as usize;
            let dist = match seen[at] {
                (s, d) if s != u32::MAX && self.plays[s as usize].key == *key => d,
                _ => {
                    w.counts.distances += 1;
                    let d = self.metric.distance(q, key);
                    seen[at] = (slot, d);
                    d
                }
            };
            self.offer(dist, slot, m, &mut best);
        }
        best
    }

    /// Keeps `near` among the m smallest values measured (distinct plays, increasing); whether
    /// m are held, so that the m-th bounds the answer.
    fn keep_measured(measured: &mut Vec<f64>, near: f64, m: usize) -> bool {
        let at = measured.partition_point(|&v| v <= near);
        if at < m {
            measured.truncate(m - 1);
            measured.insert(at, near);
        }
        measured.len() == m
    }

    /// Spreads `q` over the joint states in `w.dense`, so that a play's overlap with it is one
    /// read per entry instead of a merge of two keys (`overlap`); `unspread` clears it.
    pub(super) fn spread(&self, q: &BeliefKey, w: &mut Scratch) {
        let need = q
            .entries()
            .map(|(x, _)| x as usize + 1)
            .fold(self.places.len(), usize::max);
        if w.dense.len() < need {
            w.dense.resize(need, 0.0);
        }
        for (x, p) in q.entries() {
            w.dense[x as usize] = p;
        }
    }

    pub(super) fn unspread(q: &BeliefKey, w: &mut Scratch) {
        for (x, _) in q.entries() {
            w.dense[x as usize] = 0.0;
        }
    }

    /// Adds one bucket's postings (state probability `qx` in the query) to the plays met.
    #[inline]
    fn walk(&self, list: &[(u32, f32)], qx: f32, first: bool, w: &mut Scratch) {
        if first {
            // Every posting of the first list is a play not met yet.
            w.counts.postings += list.len() as u64;
            w.list.extend(list.iter().map(|&(slot, _)| slot));
            w.met.extend(list.iter().map(|&(slot, px)| Met {
                shared: self.metric.shared(qx, px),
                held: self.metric.term(px, 0.0),
                norm: self.norms[slot as usize],
            }));
            return;
        }
        // A play's first meeting is recorded without a branch: whether it was met before is a
        // coin toss that a predicted branch loses about half the time.
        let before = w.list.len();
        let mut len = before;
        w.counts.postings += list.len() as u64;
        w.list.resize(len + list.len(), 0);
        // Zeroed room for every posting to be a new play.
        w.met.resize(len + list.len(), Met::default());
        for &(slot, px) in list {
            let s = slot as usize;
            prefetch(&self.norms[s]);
            let known = w.at[s];
            let i = if known == UNMET { len } else { known as usize };
            w.at[s] = i as u32;
            w.list[len] = slot;
            len += (known == UNMET) as usize;
            let a = &mut w.met[i];
            a.shared += self.metric.shared(qx, px);
            a.held += self.metric.term(px, 0.0);
        }
        w.list.truncate(len);
        w.met.truncate(len);
        for (a, &slot) in w.met[before..].iter_mut().zip(&w.list[before..]) {
            a.norm = self.norms[slot as usize];
        }
    }

    /// Records in `at` where each play met stands.
    fn place(w: &mut Scratch) {
        for (i, &slot) in w.list.iter().enumerate() {
            w.at[slot as usize] = i as u32;
        }
    }

    /// Asks the cache for a play's key ahead of its reading: the keys a query measures lie
    /// scattered over the history, and fetched one after another each is a wait on memory.
    #[inline]
    pub(super) fn prefetch_key(&self, slot: u32) {
        let at = (&self.plays[slot as usize].key as *const BeliefKey).cast::<u8>();
        for line in 0..3 {
            prefetch(at.wrapping_add(64 * line));
        }
    }

    /// What the states a play shares with the query (spread in `dense`) take off `|q| + |p|`,
    /// halved: `d = |q| + |p| - 2 overlap`, up to rounding.
    #[inline]
    pub(super) fn overlap(&self, dense: &[f32], s: usize) -> f64 {
        let k = &self.plays[s].key;
        let mut o = 0.0;
        for i in 0..k.len as usize {
            o += self.metric.shared(dense[k.idx[i] as usize], k.p[i]);
        }
        o
    }

    /// How many plays of `|p|` at most `limit` `Apart` would take (met or not, unless m is not
    /// the one `light` was made for).
    fn light_count(&self, m: usize, limit: f64, at: &[u32]) -> usize {
        let (built_for, norms) = self.light.get_or_init(|| {
            let none_met = vec![UNMET; self.plays.len()];
            let taken = Apart::new(self, &none_met, m, f64::INFINITY);
            (m, taken.map(|s| self.norms[s as usize]).collect())
        });
        if *built_for == m {
            norms.partition_point(|&n| n <= limit)
        } else {
            Apart::new(self, at, m, limit).count()
        }
    }

    /// The largest `|p|` of a play that is not met in the lists walked yet is within `upper`.
    /// Such a play lacks every state walked (a play in a bucket left unwalked is beyond
    /// `upper` by that state alone), so its distance is `lacking` plus its distance from the
    /// query's states not walked (terms `rest`), which is at least the gap between their
    /// norms (the reverse triangle inequality: `(sqrt|p| - sqrt rest)^2` for L2, `||p| - rest|`
    /// for L1).
    fn light_limit(&self, lacking: f64, rest: f64, upper: f64) -> f64 {
        let room = (upper + MARGIN - lacking).max(0.0);
        let limit = match self.metric {
            Metric::L2 => (rest.sqrt() + room.sqrt()).powi(2),
            Metric::L1 => rest + room,
        };
        // The norms are sums of terms: allow for their rounding.
        limit * (1.0 + 1e-9) + 1e-12
    }

    /// A first bound on the m-th nearest distance, before any list is walked, from the
    /// postings of the query's most probable state `x` alone: every state's part of the
    /// overlap is non-negative, so a play with probability `px` there is at most
    /// `|q| + |p| - 2 shared(qx, px)` away, and the m-th smallest of these over any m plays
    /// bounds the m-th nearest distance. It reads no key: it takes the plays whose probability
    /// at x is nearest `qx` (its own bucket first, then outward), `SEED_PLAYS` per answer.
    /// Infinite if fewer than m plays hold `x`.
    fn seed_bound(&self, x: u32, qx: f32, qn: f64, m: usize, w: &mut Scratch) -> f64 {
        let Some(lists) = self.postings(x) else {
            return f64::INFINITY;
        };
        let want = SEED_PLAYS * m;
        w.values.clear();
        for b in outward(bucket(qx)) {
            let list = lists.live(b);
            let take = list.len().min(want - w.values.len());
            w.values.extend(list[..take].iter().map(|&(slot, px)| {
                qn + self.norms[slot as usize] - 2.0 * self.metric.shared(qx, px)
            }));
            if w.values.len() == want {
                break;
            }
        }
        if w.values.len() < m {
            return f64::INFINITY;
        }
        // The largest of any m bounds the answer: of about the m smallest, it is about the
        // m-th smallest.
        smallest_first(w.values.iter().copied(), m, &mut w.packed);
        w.packed[..m]
            .iter()
            .map(|&k| w.values[place_of(k)])
            .fold(0.0, f64::max)
    }

    /// An upper bound on the m-th nearest distance: the m plays met with about the smallest
    /// `|q| + |p| - 2 s` so far, measured in full (the query is spread in `dense`); far tighter
    /// than the partial sums while few lists are walked.
    fn upper_bound(&self, qn: f64, m: usize, w: &mut Scratch) -> f64 {
        w.counts.bounds += 1;
        // Any m plays bound the answer, so the m taken need only be about the smallest.
        let values = w.met.iter().map(|met| qn + met.norm - 2.0 * met.shared);
        smallest_first(values, m, &mut w.packed);
        let top = &w.packed[..w.packed.len().min(m)];
        let slots = top.iter().map(|&k| w.list[place_of(k)]);
        slots.clone().for_each(|s| self.prefetch_key(s));
        slots
            .map(|s| qn + self.norms[s as usize] - 2.0 * self.overlap(&w.dense, s as usize))
            .fold(0.0, f64::max)
    }

    /// The answer entry of a play at `dist`.
    pub(super) fn near(&self, dist: f64, slot: u32) -> Near {
        let s = slot as usize;
        let play = &self.plays[s];
        Near {
            dist,
            time: play.time,
            seq: self.seq(slot),
            slot,
            action: play.action,
        }
    }

    /// Keeps a play at `dist` if it is among the m nearest so far.
    fn offer(&self, dist: f64, slot: u32, m: usize, best: &mut Vec<Near>) {
        let near = self.near(dist, slot);
        if best.len() == m && near >= best[m - 1] {
            return;
        }
        let at = best.partition_point(|b| *b < near);
        if best.len() == m {
            best.pop();
        }
        best.insert(at, near);
    }

    /// The same answer by scanning every play (the index's reference).
    pub fn nearest_scan(&self, q: &BeliefKey, m: usize) -> Vec<Near> {
        let mut all: Vec<Near> = self
            .plays
            .iter()
            .enumerate()
            .map(|(s, p)| self.near(self.metric.distance(q, &p.key), s as u32))
            .collect();
        all.sort();
        all.truncate(m);
        all
    }
}
