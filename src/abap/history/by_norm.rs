//! The plays in norm order, for the search's plays that share no state with the query.
//!
//! A step pushes thousands of plays and evicts as many before any search reads the order, so
//! the order is a sorted vector brought up to date once, by `History::settle` at the end of
//! the step's insertions (or else by the first read after them): the plays still held keep
//! their places, the new ones are sorted and merged in. A balanced tree updated per play cost
//! three tree walks a play, the largest part of a step's insertions.

use std::sync::OnceLock;

use super::{History, NormKey};
use crate::abap::key::KeyBits;

/// The order as of some push.
#[derive(Debug, Clone, Default)]
pub(super) struct Sorted {
    pub keys: Vec<NormKey>,
    /// Whether two different keys of one norm and hash have ever been held together.
    pub mixed: bool,
}

/// `Sorted` brought up to date lazily.
#[derive(Debug, Clone, Default)]
pub(super) struct ByNorm {
    /// The order when it was last brought up to date.
    settled: Sorted,
    /// Slots pushed since, in push order (a slot may repeat).
    fresh: Vec<u32>,
    /// `settled` with `fresh` merged in, made by the first read after a push.
    current: OnceLock<Sorted>,
}

impl ByNorm {
    /// Before a push of `slot`: the order read since the last push becomes the settled one.
    pub fn note_push(&mut self, slot: u32) {
        if let Some(now) = self.current.take() {
            self.settled = now;
            self.fresh.clear();
        }
        self.fresh.push(slot);
    }

    /// Whether enough pushes wait that they should be merged now (pushes with no read between,
    /// as when a checkpoint is restored, would otherwise grow `fresh` without bound).
    pub fn backlog(&self, capacity: usize) -> bool {
        self.fresh.len() > capacity.max(1024)
    }
}

impl History {
    /// The plays by norm, and among equal norms in `Near`'s order.
    pub(super) fn by_norm(&self) -> &Sorted {
        self.by_norm.current.get_or_init(|| self.merge())
    }

    /// Merges the pushes since the last read into the norm order now, so that the first
    /// search after them does not (training calls it at the end of a step's insertions).
    pub fn settle(&mut self) {
        if self.by_norm.current.get().is_some() {
            return;
        }
        let now = self.merge();
        let b = &mut self.by_norm;
        b.settled = Sorted::default();
        b.fresh.clear();
        b.current = OnceLock::from(now);
    }

    /// Whether the entry is a play still held (not one evicted since). Plays leave in the
    /// order they came, so those held are the last `len` pushed: the entry's arrival number
    /// says it without reading its slot.
    fn live(&self, e: &NormKey) -> bool {
        !e.3 > self.pushed - self.plays.len() as u64
    }

    fn merge(&self) -> Sorted {
        let b = &self.by_norm;
        if b.fresh.is_empty() {
            return b.settled.clone();
        }
        let mut fresh: Vec<NormKey> = b.fresh.iter().map(|&s| self.norm_key(s)).collect();
        fresh.sort_unstable();
        fresh.dedup();
        let old = b.settled.keys.iter().filter(|e| self.live(e));
        let mut keys = Vec::with_capacity(self.plays.len());
        let mut new = fresh.iter().peekable();
        for e in old {
            while let Some(f) = new.next_if(|f| *f < e) {
                keys.push(*f);
            }
            keys.push(*e);
        }
        keys.extend(new);
        let mixed = b.settled.mixed || self.mixes(&keys, &fresh);
        Sorted { keys, mixed }
    }

    /// Whether a run of one norm and hash that a fresh play joined holds two different keys.
    /// The settled plays of a run hold one key (else `mixed` was set), so comparing each fresh
    /// play of the run, and one settled play, with the run's first finds any pair. The runs
    /// are found in one pass over the merged order: nearly every key is held once, and a
    /// look-up per fresh play cost more than the rest of the merge.
    fn mixes(&self, keys: &[NormKey], fresh: &[NormKey]) -> bool {
        let bits = |e: &NormKey| KeyBits::of(&self.plays[e.4 as usize].key);
        let mut at = 0;
        while at < keys.len() {
            let run = (keys[at].0, keys[at].1);
            let len = 1 + keys[at + 1..]
                .iter()
                .take_while(|e| (e.0, e.1) == run)
                .count();
            let in_run = &keys[at..at + len];
            at += len;
            if len < 2 {
                continue;
            }
            let from = fresh.partition_point(|e| (e.0, e.1) < run);
            let group = &fresh[from..from + fresh[from..].partition_point(|e| (e.0, e.1) == run)];
            if group.is_empty() {
                continue;
            }
            let first = bits(&in_run[0]);
            let settled = in_run.iter().find(|e| group.binary_search(e).is_err());
            if group.iter().chain(settled).any(|e| bits(e) != first) {
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::super::{History, Play};
    use crate::abap::key::{BeliefKey, Metric};

    fn play(key: BeliefKey, time: u64) -> Play {
        Play {
            key,
            action: 0,
            time,
        }
    }

    /// The held plays' order keys, sorted as a tree would hold them.
    fn brute(h: &History) -> Vec<super::NormKey> {
        let mut v: Vec<_> = (0..h.len() as u32).map(|s| h.norm_key(s)).collect();
        v.sort_unstable();
        v
    }

    #[test]
    fn the_merged_order_is_the_held_plays_sorted_whenever_it_is_read() {
        let mut h = History::new(37, Metric::L2);
        let mut x = 12345u64;
        for t in 0..2000u64 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            // Few distinct keys, so that runs of one key and norm are long.
            let a = (x >> 33) as u32 % 5;
            let p = 0.25 + 0.125 * ((x >> 40) % 4) as f32;
            h.push(play(
                BeliefKey::from_pairs([(a, p), (a + 7, 1.0 - p)]),
                t / 3,
            ));
            if (x >> 20).is_multiple_of(7) {
                assert_eq!(h.by_norm().keys, brute(&h), "read after push {t}");
            }
            if (x >> 24).is_multiple_of(50) {
                h.settle();
                assert_eq!(h.by_norm().keys, brute(&h), "settled after push {t}");
            }
        }
        assert_eq!(h.by_norm().keys, brute(&h));
        assert!(
            !h.by_norm().mixed,
            "no two different keys share a hash here"
        );
    }

    #[test]
    fn two_keys_of_one_norm_and_hash_are_marked_mixed_for_good() {
        let mut h = History::new(4, Metric::L2);
        h.push(play(BeliefKey::from_pairs([(1, 0.6), (2, 0.4)]), 0));
        h.push(play(BeliefKey::from_pairs([(3, 0.6), (4, 0.4)]), 1));
        assert!(!h.by_norm().mixed);
        // The same norm already; a hash collision made by hand.
        h.push(play(BeliefKey::from_pairs([(5, 0.6), (6, 0.4)]), 2));
        h.hashes[2] = h.hashes[0];
        assert!(h.by_norm().mixed);
        for t in 3..20 {
            h.push(play(BeliefKey::from_pairs([(1, 0.6), (2, 0.4)]), t));
        }
        assert!(h.by_norm().mixed, "the mark stays once set");
    }
}
