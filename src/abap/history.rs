//! The ABAP history: past plays (belief key, joint action, time) and an exact index for the
//! m plays whose beliefs are nearest a query.
//!
//! A belief key is the belief's `KEY_LEN` largest entries (ties to the lower joint state);
//! distances are L2 (default) or L1 between keys as sparse vectors. The history has a fixed
//! capacity and evicts the oldest play first.
//!
//! The index is exact and rests on `d(q, p) = |q| + |p| - 2 s(q, p)`, where `|.|` is the sum of
//! a key's terms against zero and `s` sums, over the joint states both keys hold, `q(x) p(x)`
//! (L2) or `min(q(x), p(x))` (L1). An inverted list per joint state gives `s` for every play
//! that shares a state with the query; every other play is at `|q| + |p|`, and those are
//! visited in increasing `|p|` from an ordered set, so only the few smallest are touched. The
//! m-th smallest of these values plus a margin far above rounding error bounds the answer;
//! every play within it is then measured with the full distance, so the answer equals a full
//! scan's bit for bit, ties going to the most recent play.

use std::collections::{BTreeSet, HashMap};

pub const KEY_LEN: usize = 16;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BeliefKey {
    pub len: u8,
    /// Joint states, increasing.
    pub idx: [u32; KEY_LEN],
    pub p: [f32; KEY_LEN],
}

impl Default for BeliefKey {
    fn default() -> Self {
        BeliefKey {
            len: 0,
            idx: [0; KEY_LEN],
            p: [0.0; KEY_LEN],
        }
    }
}

impl BeliefKey {
    /// Builds a key from at most `KEY_LEN` (joint state, probability) pairs in any order.
    pub fn from_pairs(pairs: impl IntoIterator<Item = (u32, f32)>) -> BeliefKey {
        let mut v: Vec<(u32, f32)> = pairs.into_iter().collect();
        assert!(v.len() <= KEY_LEN, "a key holds at most {KEY_LEN} entries");
        v.sort_unstable_by_key(|e| e.0);
        let mut k = BeliefKey {
            len: v.len() as u8,
            ..Default::default()
        };
        for (i, (x, p)) in v.into_iter().enumerate() {
            k.idx[i] = x;
            k.p[i] = p;
        }
        k
    }

    /// The key of a sparse belief: its `KEY_LEN` largest entries, ties to the lower index.
    pub fn top(idx: &[u32], p: &[f32]) -> BeliefKey {
        let mut order: Vec<usize> = (0..idx.len()).collect();
        if order.len() > KEY_LEN {
            order.select_nth_unstable_by(KEY_LEN - 1, |&a, &b| {
                p[b].total_cmp(&p[a]).then(idx[a].cmp(&idx[b]))
            });
            order.truncate(KEY_LEN);
        }
        BeliefKey::from_pairs(order.into_iter().map(|i| (idx[i], p[i])))
    }

    pub fn entries(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        (0..self.len as usize).map(|i| (self.idx[i], self.p[i]))
    }

    /// The largest entry (ties to the lower joint state).
    pub fn mode(&self) -> (u32, f32) {
        self.entries()
            .fold((u32::MAX, f32::NEG_INFINITY), |best, e| {
                if e.1 > best.1 { e } else { best }
            })
    }

    pub fn get(&self, x: u32) -> f32 {
        match self.idx[..self.len as usize].binary_search(&x) {
            Ok(i) => self.p[i],
            Err(_) => 0.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    L2,
    L1,
}

impl Metric {
    /// The contribution of one coordinate; the distance is the sum of these.
    #[inline]
    fn term(self, a: f32, b: f32) -> f64 {
        let d = a as f64 - b as f64;
        match self {
            Metric::L2 => d * d,
            Metric::L1 => d.abs(),
        }
    }

    /// What a state both keys hold takes off `|a| + |b|` (twice this), so that
    /// `distance = |a| + |b| - 2 sum shared`.
    #[inline]
    fn shared(self, a: f32, b: f32) -> f64 {
        match self {
            Metric::L2 => a as f64 * b as f64,
            Metric::L1 => (a as f64).min(b as f64),
        }
    }

    /// Distance between two keys (for L2, the squared distance: the order is the same).
    pub fn distance(self, a: &BeliefKey, b: &BeliefKey) -> f64 {
        let (mut i, mut j, mut s) = (0, 0, 0.0);
        let (na, nb) = (a.len as usize, b.len as usize);
        while i < na || j < nb {
            if j == nb || (i < na && a.idx[i] < b.idx[j]) {
                s += self.term(a.p[i], 0.0);
                i += 1;
            } else if i == na || b.idx[j] < a.idx[i] {
                s += self.term(0.0, b.p[j]);
                j += 1;
            } else {
                s += self.term(a.p[i], b.p[j]);
                i += 1;
                j += 1;
            }
        }
        s
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Play {
    pub key: BeliefKey,
    pub action: u32,
    pub time: u64,
}

/// One nearest-play answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Near {
    pub dist: f64,
    pub time: u64,
    /// Order of arrival in the history: breaks ties between plays of the same time.
    pub seq: u64,
    pub slot: u32,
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

/// Per-thread work space of `nearest_in`, reused across queries.
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    shared: Vec<f64>,
    touched: Vec<bool>,
    list: Vec<u32>,
    cand: Vec<(f64, u32)>,
    values: Vec<f64>,
}

#[derive(Debug, Clone)]
pub struct History {
    capacity: usize,
    metric: Metric,
    plays: Vec<Play>,
    seqs: Vec<u64>,
    pushed: u64,
    /// Slot of the oldest play once full.
    next: usize,
    /// Each play's `|p|`.
    norms: Vec<f64>,
    /// Joint state -> (slot, probability) of the plays whose key holds it.
    postings: HashMap<u32, Vec<(u32, f32)>>,
    /// Per slot and key entry: where that entry sits in its state's posting list.
    pos: Vec<[u32; KEY_LEN]>,
    /// (|p| bits, !seq, slot): plays by norm, newest first among equal norms.
    by_norm: BTreeSet<(u64, u64, u32)>,
}

impl History {
    pub fn new(capacity: usize, metric: Metric) -> History {
        History {
            capacity: capacity.max(1),
            metric,
            plays: Vec::new(),
            seqs: Vec::new(),
            pushed: 0,
            next: 0,
            norms: Vec::new(),
            postings: HashMap::new(),
            pos: Vec::new(),
            by_norm: BTreeSet::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.plays.len()
    }
    pub fn is_empty(&self) -> bool {
        self.plays.is_empty()
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn metric(&self) -> Metric {
        self.metric
    }
    pub fn play(&self, slot: u32) -> &Play {
        &self.plays[slot as usize]
    }

    /// The plays from oldest to newest (for checkpoints).
    pub fn in_order(&self) -> impl Iterator<Item = &Play> {
        let (a, b) = self.plays.split_at(if self.plays.len() == self.capacity {
            self.next
        } else {
            0
        });
        b.iter().chain(a.iter())
    }

    fn norm(&self, k: &BeliefKey) -> f64 {
        k.entries().map(|(_, p)| self.metric.term(p, 0.0)).sum()
    }

    fn index(&mut self, slot: u32) {
        let s = slot as usize;
        let key = self.plays[s].key;
        self.norms[s] = self.norm(&key);
        self.by_norm
            .insert((self.norms[s].to_bits(), !self.seqs[s], slot));
        for (j, (x, p)) in key.entries().enumerate() {
            let list = self.postings.entry(x).or_default();
            self.pos[s][j] = list.len() as u32;
            list.push((slot, p));
        }
    }

    fn unindex(&mut self, slot: u32) {
        let s = slot as usize;
        let key = self.plays[s].key;
        self.by_norm
            .remove(&(self.norms[s].to_bits(), !self.seqs[s], slot));
        for (j, (x, _)) in key.entries().enumerate() {
            let list = self.postings.get_mut(&x).expect("indexed state");
            let at = self.pos[s][j] as usize;
            list.swap_remove(at);
            if let Some(&(moved, _)) = list.get(at) {
                let mk = &self.plays[moved as usize].key;
                let jm = mk.idx[..mk.len as usize]
                    .binary_search(&x)
                    .expect("posting matches its key");
                self.pos[moved as usize][jm] = at as u32;
            }
        }
    }

    pub fn push(&mut self, play: Play) {
        assert!(play.key.len > 0, "a play's key is never empty");
        self.pushed += 1;
        if self.plays.len() < self.capacity {
            self.plays.push(play);
            self.seqs.push(self.pushed);
            self.norms.push(0.0);
            self.pos.push([0; KEY_LEN]);
            self.index(self.plays.len() as u32 - 1);
        } else {
            let slot = self.next as u32;
            self.unindex(slot);
            self.plays[self.next] = play;
            self.seqs[self.next] = self.pushed;
            self.index(slot);
            self.next = (self.next + 1) % self.capacity;
        }
    }

    /// The `m` plays nearest `q`, nearest first (ties: most recent first), by the index.
    pub fn nearest(&self, q: &BeliefKey, m: usize) -> Vec<Near> {
        self.nearest_in(q, m, &mut Scratch::default())
    }

    /// `nearest` with a caller's work space (one per thread).
    pub fn nearest_in(&self, q: &BeliefKey, m: usize, w: &mut Scratch) -> Vec<Near> {
        let n = self.plays.len();
        if m == 0 || n == 0 {
            return Vec::new();
        }
        if w.shared.len() < n {
            w.shared.resize(n, 0.0);
            w.touched.resize(n, false);
        }
        let qn = self.norm(q);
        w.list.clear();
        for (x, qx) in q.entries() {
            let Some(list) = self.postings.get(&x) else {
                continue;
            };
            for &(slot, px) in list {
                let s = slot as usize;
                if !w.touched[s] {
                    w.touched[s] = true;
                    w.list.push(slot);
                }
                w.shared[s] += self.metric.shared(qx, px);
            }
        }
        w.cand.clear();
        for &slot in &w.list {
            let s = slot as usize;
            w.cand.push((qn + self.norms[s] - 2.0 * w.shared[s], slot));
        }
        // When m plays that share a state with q are already nearer than any play that shares
        // none could be (at least |q| + the smallest |p|), the others need no visit: in a
        // crowded region of the belief space that skips a scan of nearly the whole history.
        let nearest_apart = qn
            + self
                .by_norm
                .first()
                .map_or(0.0, |e| self.norms[e.2 as usize]);
        if w.cand.len() >= m {
            w.values.clear();
            w.values.extend(w.cand.iter().map(|c| c.0));
            let mth = *w.values.select_nth_unstable_by(m - 1, f64::total_cmp).1;
            if mth + MARGIN < nearest_apart - MARGIN {
                return self.finish_nearest(q, m, mth + MARGIN, w);
            }
        }
        // Plays sharing no state with q, nearest first: the m first of them bound the answer.
        let mut apart = self
            .by_norm
            .iter()
            .filter(|e| !w.touched[e.2 as usize])
            .map(|e| (qn + self.norms[e.2 as usize], e.2));
        w.cand.extend(apart.by_ref().take(m));
        w.values.clear();
        w.values.extend(w.cand.iter().map(|c| c.0));
        let bound = if w.values.len() >= m {
            *w.values.select_nth_unstable_by(m - 1, f64::total_cmp).1
        } else {
            f64::INFINITY
        } + MARGIN;
        w.cand.extend(apart.take_while(|c| c.0 <= bound));
        self.finish_nearest(q, m, bound, w)
    }

    /// The candidates within `bound`, measured in full, nearest first; clears the work space.
    fn finish_nearest(&self, q: &BeliefKey, m: usize, bound: f64, w: &mut Scratch) -> Vec<Near> {
        let mut out: Vec<Near> = w
            .cand
            .iter()
            .filter(|c| c.0 <= bound)
            .map(|&(_, slot)| {
                let s = slot as usize;
                Near {
                    dist: self.metric.distance(q, &self.plays[s].key),
                    time: self.plays[s].time,
                    seq: self.seqs[s],
                    slot,
                }
            })
            .collect();
        for &slot in &w.list {
            w.shared[slot as usize] = 0.0;
            w.touched[slot as usize] = false;
        }
        out.sort_unstable();
        out.truncate(m);
        out
    }

    /// The same answer by scanning every play (the index's reference).
    pub fn nearest_scan(&self, q: &BeliefKey, m: usize) -> Vec<Near> {
        let mut all: Vec<Near> = self
            .plays
            .iter()
            .enumerate()
            .map(|(s, p)| Near {
                dist: self.metric.distance(q, &p.key),
                time: p.time,
                seq: self.seqs[s],
                slot: s as u32,
            })
            .collect();
        all.sort();
        all.truncate(m);
        all
    }
}
