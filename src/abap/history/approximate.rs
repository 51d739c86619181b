//! The approximate nearest-play search (`abap.search = "approximate"`): the m nearest among
//! the newest plays that give the query's most probable state about the query's probability.
//!
//! The exact search spends most of its time on the plays that share the query's most probable
//! state, thousands late in a run, to prove which m are nearest. This one reads only the newest
//! `PER_ANSWER * m` postings of that state's bucket (then its neighbours, then the query's next
//! states, until it has them), measures each in full and keeps the m nearest: every robot of
//! a team asks with one key and reads one history, so the team still agrees on the answer, and
//! it is what ABAP adapts to. A query that finds fewer than m such plays is searched exactly.

use super::search::{Near, Scratch, UNMET, by_probability, outward};
use super::{History, bucket};
use crate::abap::key::BeliefKey;

/// Plays measured per play of the answer.
pub(super) const PER_ANSWER: usize = 4;

impl History {
    /// About the `m` plays nearest `q`, nearest first (ties: most recent first); the exact
    /// answer where the newest plays near the query's mode are fewer than m.
    pub fn nearest_approx_in(&self, q: &BeliefKey, m: usize, w: &mut Scratch) -> Vec<Near> {
        let n = self.plays.len();
        if m == 0 || n == 0 || q.len == 0 {
            return self.nearest_in(q, m, w);
        }
        if w.at.len() < n {
            w.at.resize(n, UNMET);
        }
        w.list.clear();
        let want = PER_ANSWER * m;
        let order = by_probability(q);
        'states: for &i in &order[..q.len as usize] {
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
            return self.nearest_in(q, m, w);
        }
        w.counts.queries += 1;
        w.counts.distances += w.list.len() as u64;
        self.spread(q, w);
        let qn = self.norm(q);
        w.list.iter().for_each(|&s| self.prefetch_key(s));
        // Every play read is measured, so the m nearest are selected at the end rather than
        // kept in order as they come (`Near`'s order is total: the same m either way).
        let mut best: Vec<Near> = w
            .list
            .iter()
            .map(|&slot| {
                let s = slot as usize;
                let d = (qn + self.norms[s] - 2.0 * self.overlap(&w.dense, s)).max(0.0);
                self.near(d, slot)
            })
            .collect();
        Self::unspread(q, w);
        if best.len() > m {
            best.select_nth_unstable(m - 1);
            best.truncate(m);
        }
        best.sort_unstable();
        best
    }
}
