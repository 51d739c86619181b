//! ABAP's belief key: a belief's `KEY_LEN` largest entries (ties to the lower joint state), the
//! key's exact bits for maps and sets, and the distance between two keys as sparse vectors, L2
//! (default) or L1. The backends make the keys; the history stores and searches them.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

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

    /// The key of a sparse belief (`idx` increasing): its `KEY_LEN` largest entries, ties to
    /// the lower index. Every environment builds one per step, so no heap for a belief of up
    /// to `ON_STACK` entries: the `KEY_LEN`-th entry in rank order is selected, and one pass in
    /// the belief's own order keeps it and those ranked before it, already by index.
    pub fn top(idx: &[u32], p: &[f32]) -> BeliefKey {
        const ON_STACK: usize = 256;
        debug_assert!(
            idx.windows(2).all(|w| w[0] < w[1]),
            "a belief's states increase"
        );
        let n = idx.len().min(p.len());
        let mut k = BeliefKey::default();
        if n <= KEY_LEN {
            k.len = n as u8;
            k.idx[..n].copy_from_slice(&idx[..n]);
            k.p[..n].copy_from_slice(&p[..n]);
            return k;
        }
        let rank = |i: usize| rank(p[i], idx[i]);
        let (mut stack, mut heap) = ([0u64; ON_STACK], Vec::new());
        let ranks = crate::scratch::stack_or_heap(&mut stack, &mut heap, n, 0);
        for (i, r) in ranks.iter_mut().enumerate() {
            *r = rank(i);
        }
        let cut = *ranks.select_nth_unstable(KEY_LEN - 1).1;
        let mut j = 0;
        for i in (0..n).filter(|&i| rank(i) <= cut) {
            k.idx[j] = idx[i];
            k.p[j] = p[i];
            j += 1;
        }
        k.len = j as u8;
        k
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

    /// Where the key's search will read: its most probable state, then the probability there.
    /// Queries searched in this order walk the same posting lists and measure the same plays
    /// one after another, which then stay in the cache.
    pub fn search_place(&self) -> u64 {
        let (x, p) = self.mode();
        (x as u64) << 32 | p.to_bits() as u64
    }

    pub fn get(&self, x: u32) -> f32 {
        match self.idx[..self.len as usize].binary_search(&x) {
            Ok(i) => self.p[i],
            Err(_) => 0.0,
        }
    }
}

/// An entry's place in a key's rank order, smallest first: larger probability (as
/// `f32::total_cmp` orders them), then lower joint state.
#[inline]
fn rank(p: f32, x: u32) -> u64 {
    let b = p.to_bits() as i32;
    // `total_cmp`'s order as unsigned integers, then reversed.
    let ordered = (b ^ (((b >> 31) as u32) >> 1) as i32) as u32 ^ 0x8000_0000;
    ((!ordered as u64) << 32) | x as u64
}

/// A key's exact bits, so that equal keys meet in a map or a set (floats have no `Eq`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct KeyBits {
    len: u8,
    idx: [u32; KEY_LEN],
    p: [u32; KEY_LEN],
}

impl KeyBits {
    pub fn of(k: &BeliefKey) -> KeyBits {
        KeyBits {
            len: k.len,
            idx: k.idx,
            p: k.p.map(f32::to_bits),
        }
    }
}

/// A key's bits with their hash worked out beforehand, so that the hashing of a step's
/// thousands of keys runs on every core and a map only compares (`KeyMap`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HashedKey {
    hash: u64,
    bits: KeyBits,
}

impl HashedKey {
    /// The hash alone, for a map that holds a small entry per key and compares keys itself
    /// (`HashMap64`).
    pub fn hash(&self) -> u64 {
        self.hash
    }

    pub fn of(k: &BeliefKey) -> HashedKey {
        let bits = KeyBits::of(k);
        HashedKey {
            hash: bits.hash64(),
            bits,
        }
    }
}

impl std::hash::Hash for HashedKey {
    fn hash<H: Hasher>(&self, h: &mut H) {
        h.write_u64(self.hash);
    }
}

/// Hands a `HashedKey`'s hash through.
#[derive(Debug, Default, Clone, Copy)]
pub struct Prehashed(u64);

impl Hasher for Prehashed {
    fn finish(&self) -> u64 {
        // The multiplies of `hash64` mix the high bits best; the map also reads the low ones.
        self.0 ^ (self.0 >> 32)
    }
    fn write(&mut self, _: &[u8]) {
        unreachable!("only a HashedKey's hash is written")
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = x;
    }
}

/// A map from keys whose hashes were worked out beforehand.
pub type KeyMap<V> = HashMap<HashedKey, V, BuildHasherDefault<Prehashed>>;

/// A map from keys' hashes alone (`HashedKey::hash`), whose user compares the keys itself.
pub type HashMap64<V> = HashMap<u64, V, BuildHasherDefault<Prehashed>>;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    L2,
    L1,
}

impl Metric {
    /// The contribution of one coordinate; the distance is the sum of these.
    #[inline]
    pub(crate) fn term(self, a: f32, b: f32) -> f64 {
        let d = a as f64 - b as f64;
        match self {
            Metric::L2 => d * d,
            Metric::L1 => d.abs(),
        }
    }

    /// What a state both keys hold takes off `|a| + |b|` (twice this), so that
    /// `distance = |a| + |b| - 2 sum shared`.
    #[inline]
    pub(crate) fn shared(self, a: f32, b: f32) -> f64 {
        match self {
            Metric::L2 => a as f64 * b as f64,
            Metric::L1 => (a as f64).min(b as f64),
        }
    }

    /// The most that `shared` can sum to over states where one key has terms summing to `a`
    /// and the other to `b` (Cauchy-Schwarz for L2).
    #[inline]
    pub(crate) fn overlap_bound(self, a: f64, b: f64) -> f64 {
        match self {
            Metric::L2 => (a * b).sqrt(),
            Metric::L1 => a.min(b),
        }
    }

    /// Whether `2 overlap_bound(a, b) < t`, without the square root for L2 (up to rounding,
    /// far below the search's margin).
    #[inline]
    pub(crate) fn overlap_below(self, a: f64, b: f64, t: f64) -> bool {
        match self {
            Metric::L2 => t > 0.0 && t * t > 4.0 * (a * b),
            Metric::L1 => 2.0 * a.min(b) < t,
        }
    }

    /// Distance between two keys (for L2, the squared distance: the order is the same).
    /// The terms are summed in the order of the joint states, each `term(a, b)` with 0 for a
    /// state the key lacks; while both keys have entries left, the merge picks by arithmetic
    /// rather than by branch, since which key's state comes next is a coin toss.
    pub fn distance(self, a: &BeliefKey, b: &BeliefKey) -> f64 {
        let (na, nb) = ((a.len as usize).min(KEY_LEN), (b.len as usize).min(KEY_LEN));
        let (mut i, mut j, mut s) = (0, 0, 0.0);
        while i < na && j < nb {
            let (x, y) = (a.idx[i], b.idx[j]);
            // All ones where the key holds the next state, by the sign of the gap: written as
            // a select, it compiles to a branch that misses about every other entry.
            let gap = y as i64 - x as i64;
            let (ma, mb) = (!((gap >> 63) as u32), ((gap - 1) >> 63) as u32);
            let pa = f32::from_bits(a.p[i].to_bits() & ma);
            let pb = f32::from_bits(b.p[j].to_bits() & mb);
            let (ta, tb) = (ma & 1, mb & 1);
            s += self.term(pa, pb);
            i += ta as usize;
            j += tb as usize;
        }
        for &p in &a.p[i..na] {
            s += self.term(p, 0.0);
        }
        for &p in &b.p[j..nb] {
            s += self.term(0.0, p);
        }
        s
    }
}

impl KeyBits {
    /// A 64-bit hash of the key, to group equal keys in the history's norm order with a small
    /// entry.
    pub(crate) fn hash64(&self) -> u64 {
        let words = self.idx.iter().chain(self.p.iter());
        words.fold(self.len as u64 ^ 0x5851_F42D_4C95_7F2D, |h, &w| {
            (h.rotate_left(5) ^ w as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        })
    }
}
