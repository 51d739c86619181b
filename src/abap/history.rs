//! The ABAP history: past plays (belief key, joint action, time) in a fixed capacity that
//! evicts the oldest play first, and the index its nearest-play search reads (`search`): an
//! inverted list per joint state, split by the probability the key gives the state, and the
//! plays ordered by norm.

use std::sync::OnceLock;

use super::key::{BeliefKey, KeyBits, Metric};

mod approximate;
mod by_norm;
mod search;
pub use search::{Near, Scratch, SearchCounts};

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Play {
    pub key: BeliefKey,
    pub action: u32,
    pub time: u64,
}

/// Buckets of one state's posting list, by the probability the key gives the state.
const BUCKETS: usize = 16;

/// The bucket of a probability (a state's probabilities lie in [0, 1]).
#[inline]
fn bucket(p: f32) -> usize {
    ((p * BUCKETS as f32) as usize).min(BUCKETS - 1)
}

/// The most plays a history holds: configs and checkpoints are checked against it before
/// anything is allocated.
pub const MAX_CAPACITY: usize = 1 << 28;

/// One bucket's postings, (slot, probability), oldest first. Plays leave the history in the
/// order they came, so the play leaving is at the front of every list that holds it: removal
/// pops fronts, and nothing in the lists moves or needs its place recorded.
#[derive(Debug, Clone, Default)]
struct Fifo {
    items: Vec<(u32, f32)>,
    /// Postings before this have left; dropped once they are half the vector.
    head: usize,
}

impl Fifo {
    #[inline]
    fn live(&self) -> &[(u32, f32)] {
        &self.items[self.head..]
    }
    #[inline]
    fn len(&self) -> usize {
        self.items.len() - self.head
    }
    #[inline]
    fn pop_front(&mut self, slot: u32) {
        debug_assert_eq!(
            self.items[self.head].0, slot,
            "the oldest play leaves first"
        );
        self.head += 1;
        if self.head == self.items.len() {
            self.items.clear();
            self.head = 0;
        } else if 2 * self.head >= self.items.len() {
            self.items.drain(..self.head);
            self.head = 0;
        }
    }
}

/// One state's postings split by `bucket`: a query walks only the buckets whose probabilities
/// could bring a play within the m-th distance at that state.
#[derive(Debug, Clone, Default)]
struct Postings {
    /// Bit b is set while bucket b holds a posting, and `count` is the postings in all: a
    /// state's 16 buckets span eight cache lines, and most are empty, so the searches read
    /// these two (in the first line) rather than every bucket.
    held: u16,
    count: u32,
    buckets: [Fifo; BUCKETS],
}

impl Postings {
    fn len(&self) -> usize {
        self.count as usize
    }

    /// Bucket `b`'s live postings, oldest first.
    #[inline]
    fn live(&self, b: usize) -> &[(u32, f32)] {
        if self.held >> b & 1 == 0 {
            return &[];
        }
        self.buckets[b].live()
    }

    fn push(&mut self, b: usize, posting: (u32, f32)) {
        self.buckets[b].items.push(posting);
        self.held |= 1 << b;
        self.count += 1;
    }

    fn pop_front(&mut self, b: usize, slot: u32) {
        let fifo = &mut self.buckets[b];
        fifo.pop_front(slot);
        if fifo.len() == 0 {
            self.held &= !(1 << b);
        }
        self.count -= 1;
    }
}

/// (|p| bits, key hash, !time, !seq, slot): non-negative floats order as their bits, and plays
/// of one key and norm in `Near`'s order.
type NormKey = (u64, u64, u64, u64, u32);

/// `History::places` of a joint state no key has held.
const NO_LISTS: u32 = u32::MAX;

#[derive(Debug, Clone)]
pub struct History {
    capacity: usize,
    metric: Metric,
    plays: Vec<Play>,
    /// Plays pushed so far: the newest play's arrival number (`seq`).
    pushed: u64,
    /// Slot of the oldest play once full.
    next: usize,
    /// Each play's `|p|`.
    norms: Vec<f64>,
    /// Joint state -> where its postings lie in `lists` (`NO_LISTS` for a state no key has
    /// held): the (slot, probability) of the plays whose key holds it. A table, not a hash
    /// map: a play's entry reads 16 states' lists and its removal 16 more, and a lookup here
    /// is one read of a table of 4 bytes per joint state (the keys' states are the game's).
    /// Its length is one more than the largest joint state any key has held.
    places: Vec<u32>,
    lists: Vec<Postings>,
    /// Plays by norm, and among equal norms in `Near`'s order (latest time, then latest seq).
    by_norm: by_norm::ByNorm,
    /// Each play's key hash.
    hashes: Vec<u64>,
    /// `|p|` of the plays in norm order, at most m of each key (as `Apart` takes them), for m
    /// the first query's: how many light plays a query would measure, found by bisection.
    /// Made by the first query after the plays change.
    light: OnceLock<(usize, Vec<f64>)>,
}

impl History {
    /// At most `MAX_CAPACITY` plays (configs and checkpoints are checked against it).
    pub fn new(capacity: usize, metric: Metric) -> History {
        History {
            capacity: capacity.clamp(1, MAX_CAPACITY),
            metric,
            plays: Vec::new(),
            pushed: 0,
            next: 0,
            norms: Vec::new(),
            places: Vec::new(),
            lists: Vec::new(),
            by_norm: Default::default(),
            hashes: Vec::new(),
            light: OnceLock::new(),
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
    pub fn in_order(&self) -> impl DoubleEndedIterator<Item = &Play> {
        let (a, b) = self.plays.split_at(if self.plays.len() == self.capacity {
            self.next
        } else {
            0
        });
        b.iter().chain(a.iter())
    }

    fn norm_key(&self, slot: u32) -> NormKey {
        let s = slot as usize;
        let (n, h) = (self.norms[s].to_bits(), self.hashes[s]);
        (n, h, !self.plays[s].time, !self.seq(slot), slot)
    }

    /// The arrival number of the play in `slot` (the first push is 1). Slots fill in order
    /// and then turn over oldest first, so it follows from the slot's place behind the newest
    /// without a table: a search reads it for every play it measures, and a table as large as
    /// the history would miss the cache there.
    #[inline]
    pub(super) fn seq(&self, slot: u32) -> u64 {
        let (s, len) = (slot as usize, self.plays.len());
        // Before the history is full, `next` stays 0 and the newest is the last slot.
        let newest = self.next.checked_sub(1).unwrap_or(len - 1);
        let back = if s <= newest {
            newest - s
        } else {
            newest + len - s
        };
        self.pushed - back as u64
    }

    fn norm(&self, k: &BeliefKey) -> f64 {
        k.entries().map(|(_, p)| self.metric.term(p, 0.0)).sum()
    }

    /// The lists of joint state `x`, if a key has held it.
    #[inline]
    fn postings(&self, x: u32) -> Option<&Postings> {
        let at = *self.places.get(x as usize)?;
        self.lists.get(at as usize)
    }

    /// Asks for the lists of the joint state at `place` (`BeliefKey::search_place`), a query
    /// before `ask_for_place`, which reads them to find its bucket.
    pub fn ask_for_lists(&self, place: u64) {
        if let Some(lists) = self.postings((place >> 32) as u32) {
            let start = (lists as *const Postings).cast::<u8>();
            for line in 0..std::mem::size_of::<Postings>().div_ceil(64) {
                crate::prefetch::prefetch(start.wrapping_add(64 * line));
            }
        }
    }

    /// Asks for the postings a search at `place` reads first with `m` plays an answer: the
    /// newest 4m of its home bucket, then of the buckets outward, in the order the approximate
    /// search reads them (the exact one walks the home bucket whole).
    pub fn ask_for_place(&self, place: u64, m: usize) {
        let (x, p) = ((place >> 32) as u32, f32::from_bits(place as u32));
        let Some(lists) = self.postings(x) else {
            return;
        };
        let per_line = 64 / std::mem::size_of::<(u32, f32)>();
        let mut left = approximate::PER_ANSWER * m;
        for b in search::outward(bucket(p)) {
            let live = lists.live(b);
            let take = live.len().min(left);
            for at in (0..take).step_by(per_line) {
                crate::prefetch::prefetch(&live[live.len() - 1 - at]);
            }
            left -= take;
            if left == 0 {
                return;
            }
        }
    }

    /// The lists of joint state `x`, made empty the first time.
    fn postings_mut(&mut self, x: u32) -> &mut Postings {
        let x = x as usize;
        if x >= self.places.len() {
            self.places.resize(x + 1, NO_LISTS);
        }
        if self.places[x] == NO_LISTS {
            self.places[x] = self.lists.len() as u32;
            self.lists.push(Postings::default());
        }
        &mut self.lists[self.places[x] as usize]
    }

    fn index(&mut self, slot: u32) {
        let s = slot as usize;
        let key = self.plays[s].key;
        self.norms[s] = self.norm(&key);
        let bits = KeyBits::of(&key);
        self.hashes[s] = bits.hash64();
        self.by_norm.note_push(slot);
        for (x, p) in key.entries() {
            self.postings_mut(x).push(bucket(p), (slot, p));
        }
    }

    fn unindex(&mut self, slot: u32) {
        let s = slot as usize;
        let key = self.plays[s].key;
        for (x, p) in key.entries() {
            let at = self.places[x as usize] as usize;
            self.lists[at].pop_front(bucket(p), slot);
        }
    }

    pub fn push(&mut self, play: Play) {
        assert!(play.key.len > 0, "a play's key is never empty");
        self.pushed += 1;
        self.light = OnceLock::new();
        if self.plays.len() < self.capacity {
            self.plays.push(play);
            self.norms.push(0.0);
            self.hashes.push(0);
            self.index(self.plays.len() as u32 - 1);
        } else {
            let slot = self.next as u32;
            self.unindex(slot);
            self.plays[self.next] = play;
            self.index(slot);
            self.next = (self.next + 1) % self.capacity;
        }
        if self.by_norm.backlog(self.capacity) {
            self.settle();
        }
    }
}
