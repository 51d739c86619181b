//! The approximate nearest-play search (`abap.search = "approximate"`): the m nearest among
//! the newest plays that give the query's most probable state about the query's probability.
//!
//! The exact search spends most of its time on the plays that share the query's most probable
//! state, thousands late in a run, to prove which m are nearest. This one reads only the newest
//! `PER_ANSWER * m` postings of that state's bucket (then its neighbours, then the query's next
//! states, until it has them), measures each in full and keeps the m nearest: every robot of
//! a team asks with one key and reads one history, so the team still agrees on the answer, and
//! it is what ABAP adapts to. A query that finds fewer than m such plays is searched exactly.

use super::search::{Near, Scratch, UNMET, outward};
use super::{History, bucket};
use crate::abap::key::BeliefKey;

/// The places of `q`'s entries from the most probable down, as `by_probability` orders them,
/// found one at a time: most queries read only the first.
fn descending(q: &BeliefKey) -> impl Iterator<Item = usize> + '_ {
    let mut left = (1u32 << q.len) - 1;
    std::iter::from_fn(move || {
        let first = left.trailing_zeros() as usize;
        let mut rest = left;
        let mut best = (rest != 0).then_some(first)?;
        while rest != 0 {
            let i = rest.trailing_zeros() as usize;
            if q.p[i].total_cmp(&q.p[best]).is_gt() {
                best = i;
            }
            rest &= rest - 1;
        }
        left &= !(1 << best);
        Some(best)
    })
}

/// Plays measured per play of the answer.
pub(super) const PER_ANSWER: usize = 4;

impl History {
    /// About the `m` plays nearest `q`, nearest first (ties: most recent first); the exact
    /// answer where the newest plays near the query's mode are fewer than m.
    pub fn nearest_approx_in(&self, q: &BeliefKey, m: usize, w: &mut Scratch) -> Vec<Near> {
        let mut out = Vec::with_capacity(m);
        self.nearest_approx_into(q, m, w, &mut out);
        out
    }

    /// `nearest_approx_in` into `out` (cleared first): a step asks thousands of times, and
    /// the 4m plays read would not fit the allocator's per-thread cache.
    pub fn nearest_approx_into(
        &self,
        q: &BeliefKey,
        m: usize,
        w: &mut Scratch,
        out: &mut Vec<Near>,
    ) {
        out.clear();
        let n = self.plays.len();
        if m == 0 || n == 0 || q.len == 0 {
            out.extend(self.nearest_in(q, m, w));
            return;
        }
        if w.at.len() < n {
            w.at.resize(n, UNMET);
        }
        w.list.clear();
        let want = PER_ANSWER * m;
        'states: for i in descending(q) {
            let Some(lists) = self.postings(q.idx[i]) else {
                continue;
            };
            for b in outward(bucket(q.p[i])) {
                for &(slot, _) in lists.live(b).iter().rev() {
                    let s = slot as usize;
                    if w.at[s] == UNMET {
                        w.at[s] = 0;
                        w.list.push(slot);
                        if w.list.len() == want {
                            break 'states;
                        }
                    }
                }
            }
        }
        for &slot in &w.list {
            w.at[slot as usize] = UNMET;
        }
        if w.list.len() < m {
            out.extend(self.nearest_in(q, m, w));
            return;
        }
        w.counts.queries += 1;
        w.counts.distances += w.list.len() as u64;
        self.spread(q, w);
        let qn = self.norm(q);
        w.list.iter().for_each(|&s| self.prefetch_key(s));
        // Every play read is measured, so the m nearest are selected at the end. A play among
        // them is no farther than the m-th distance, so only those are made into answers (ties
        // included) and put in `Near`'s order: the same m as ordering all of them.
        w.cand.clear();
        w.cand.extend(w.list.iter().map(|&slot| {
            let s = slot as usize;
            let d = (qn + self.norms[s] - 2.0 * self.overlap(&w.dense, s)).max(0.0);
            (d, slot)
        }));
        Self::unspread(q, w);
        let mth = if w.cand.len() > m {
            w.cand
                .select_nth_unstable_by(m - 1, |a, b| a.0.total_cmp(&b.0))
                .1
                .0
        } else {
            f64::INFINITY
        };
        out.extend(
            w.cand
                .iter()
                .filter(|c| c.0.total_cmp(&mth).is_le())
                .map(|&(d, slot)| self.near(d, slot)),
        );
        out.sort_unstable();
        out.truncate(m);
    }
}

#[cfg(test)]
mod tests {
    use super::descending;
    use crate::abap::history::search::by_probability;
    use crate::abap::key::BeliefKey;

    #[test]
    fn the_places_come_in_the_order_of_the_exact_search() {
        let mut x = 99u64;
        for len in 1..=16u32 {
            for _ in 0..50 {
                let pairs: Vec<(u32, f32)> = (0..len)
                    .map(|i| {
                        x = x
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        // Few distinct values, so that ties are common.
                        (3 * i, ((x >> 40) % 5) as f32 / 8.0)
                    })
                    .collect();
                let q = BeliefKey::from_pairs(pairs);
                let want = by_probability(&q);
                let got: Vec<usize> = descending(&q).collect();
                assert_eq!(got, want[..len as usize], "{q:?}");
            }
        }
    }
}
