//! The ABAP history: past plays (belief key, joint action, time) and an exact index for the
//! m plays whose beliefs are nearest a query.
//!
//! A belief key is the belief's `KEY_LEN` largest entries (ties to the lower joint state);
//! distances are L2 (default) or L1 between keys as sparse vectors. The history has a fixed
//! capacity and evicts the oldest play first.
//!
//! The index groups plays by their key's mode (its largest entry `h(y)`). For any play in the
//! group of `y`, the distance to a query `b` is at least the single term `|b(y) - h(y)|^q`,
//! which is computed bit-for-bit as in the full distance, so pruning on it is exact. Groups
//! whose mode is outside the query's key are visited in increasing order of their smallest
//! `h(y)`; inside a group, plays are visited outward from `b(y)`. Search stops when the bound
//! passes the m-th best distance found (strictly, so equal distances are still compared on
//! recency). The answers equal a full scan's, ties going to the most recent play.

use std::collections::{BTreeSet, BinaryHeap, HashMap};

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

#[derive(Debug, Default, Clone)]
struct Group {
    /// (mode probability bits, !seq, slot), increasing: positive f32 order as their bits, and
    /// plays with equal mode probability come newest first.
    plays: BTreeSet<(u32, u64, u32)>,
}

/// One query's state: the m best so far.
struct Search<'a> {
    h: &'a History,
    q: &'a BeliefKey,
    m: usize,
    best: &'a mut BinaryHeap<Near>,
}

impl Search<'_> {
    fn worst(&self) -> f64 {
        if self.best.len() < self.m {
            f64::INFINITY
        } else {
            self.best.peek().unwrap().dist
        }
    }

    /// Offers the plays of one run (equal mode probability `bits`, lower bound `bound`),
    /// newest first. Returns false when the bound already passes the m-th best, so that no
    /// run further out in this direction can enter.
    fn run(&mut self, g: &Group, bits: u32, bound: f64) -> bool {
        if bound > self.worst() {
            return false;
        }
        for &(_, inv_seq, slot) in g.plays.range((bits, 0, 0)..(bits.saturating_add(1), 0, 0)) {
            let seq = !inv_seq;
            if self.best.len() == self.m {
                let w = *self.best.peek().unwrap();
                // Older than the m-th best with a bound no better than it: so is the rest of the run.
                if bound == w.dist && seq < w.seq {
                    break;
                }
            }
            let p = &self.h.plays[slot as usize];
            let n = Near {
                dist: self.h.metric.distance(self.q, &p.key),
                time: p.time,
                seq,
                slot,
            };
            if self.best.len() < self.m {
                self.best.push(n);
            } else if n < *self.best.peek().unwrap() {
                self.best.pop();
                self.best.push(n);
            }
        }
        true
    }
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
    groups: HashMap<u32, Group>,
    /// (smallest mode probability bits in the group, mode).
    by_min: BTreeSet<(u32, u32)>,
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
            groups: HashMap::new(),
            by_min: BTreeSet::new(),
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

    fn group_min(&self, mode: u32) -> Option<u32> {
        self.groups
            .get(&mode)
            .and_then(|g| g.plays.first().map(|e| e.0))
    }

    fn index(&mut self, slot: u32, add: bool) {
        let (mode, hm) = self.plays[slot as usize].key.mode();
        let inv_seq = !self.seqs[slot as usize];
        let before = self.group_min(mode);
        let g = self.groups.entry(mode).or_default();
        if add {
            g.plays.insert((hm.to_bits(), inv_seq, slot));
        } else {
            g.plays.remove(&(hm.to_bits(), inv_seq, slot));
            if g.plays.is_empty() {
                self.groups.remove(&mode);
            }
        }
        let after = self.group_min(mode);
        if before != after {
            if let Some(b) = before {
                self.by_min.remove(&(b, mode));
            }
            if let Some(a) = after {
                self.by_min.insert((a, mode));
            }
        }
    }

    pub fn push(&mut self, play: Play) {
        assert!(play.key.len > 0, "a play's key is never empty");
        self.pushed += 1;
        if self.plays.len() < self.capacity {
            self.plays.push(play);
            self.seqs.push(self.pushed);
            self.index(self.plays.len() as u32 - 1, true);
        } else {
            let slot = self.next as u32;
            self.index(slot, false);
            self.plays[self.next] = play;
            self.seqs[self.next] = self.pushed;
            self.index(slot, true);
            self.next = (self.next + 1) % self.capacity;
        }
    }

    /// The `m` plays nearest `q`, nearest first (ties: most recent first), by the index.
    pub fn nearest(&self, q: &BeliefKey, m: usize) -> Vec<Near> {
        let mut best: BinaryHeap<Near> = BinaryHeap::with_capacity(m + 1);
        if m == 0 {
            return Vec::new();
        }
        let mut search = Search {
            h: self,
            q,
            m,
            best: &mut best,
        };
        // Groups whose mode is in the query's key: walk outward from b(y), one run of equal h(y) at a time.
        for (y, by) in q.entries() {
            let Some(g) = self.groups.get(&y) else {
                continue;
            };
            let pivot = by.to_bits();
            let mut up = g.plays.range((pivot, 0, 0)..).next().map(|e| e.0);
            let mut down = g.plays.range(..(pivot, 0, 0)).next_back().map(|e| e.0);
            loop {
                let bu = up.map(|b| self.metric.term(by, f32::from_bits(b)));
                let bd = down.map(|b| self.metric.term(by, f32::from_bits(b)));
                let take_up = match (bu, bd) {
                    (None, None) => break,
                    (Some(u), Some(d)) => u <= d,
                    (Some(_), None) => true,
                    (None, Some(_)) => false,
                };
                if take_up {
                    let b = up.unwrap();
                    if !search.run(g, b, bu.unwrap()) {
                        up = None;
                    } else {
                        up = g.plays.range((b + 1, 0, 0)..).next().map(|e| e.0);
                    }
                } else {
                    let b = down.unwrap();
                    if !search.run(g, b, bd.unwrap()) {
                        down = None;
                    } else {
                        down = g.plays.range(..(b, 0, 0)).next_back().map(|e| e.0);
                    }
                }
            }
        }
        // The other groups: b(y) = 0, so the bound is h(y)'s own term, smallest first.
        for &(min_bits, y) in &self.by_min {
            if self.metric.term(0.0, f32::from_bits(min_bits)) > search.worst() {
                break;
            }
            if q.idx[..q.len as usize].binary_search(&y).is_ok() {
                continue;
            }
            let g = &self.groups[&y];
            let mut next = Some(min_bits);
            while let Some(b) = next {
                if !search.run(g, b, self.metric.term(0.0, f32::from_bits(b))) {
                    break;
                }
                next = g.plays.range((b + 1, 0, 0)..).next().map(|e| e.0);
            }
        }
        best.into_sorted_vec()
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
