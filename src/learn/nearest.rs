//! ABAP's part of a step before the choice: the m nearest plays of each distinct belief key,
//! searched once per key and in parallel (docs/model.md, "Coordination"; docs/architecture.md,
//! "One step of E environments").

use crate::abap::bap::{self, JointSpace};
use crate::abap::history::{History, Scratch};
use crate::abap::key::{BeliefKey, HashMap64, HashedKey, KeyMap};
use crate::config::{Config, Search};
use rayon::prelude::*;
use std::sync::Mutex;

/// What a step's searches read from the environments.
pub(super) struct Asking<'a> {
    /// Each environment's belief key.
    pub(super) keys: &'a [BeliefKey],
    /// Each environment's D_t as a bit mask.
    pub(super) mask: &'a [u32],
    pub(super) space: &'a JointSpace,
    /// Whether a trace records the plays (then every key is searched).
    pub(super) record: bool,
    pub(super) done: &'a [bool],
}

/// The searches' work space, kept across steps so that a step allocates little.
#[derive(Default)]
pub(super) struct Searches {
    /// The distinct queries: key hash -> query (the first key of that hash; 12 bytes an
    /// entry, where a whole key is 144), the keys whose hash an unequal key took first
    /// (`first_odd`, empty but for a 64-bit collision), each environment's query, and each
    /// query's answer.
    first_of: HashMap64<u32>,
    first_odd: KeyMap<u32>,
    /// Each environment's key with its hash, and where its search reads
    /// (`BeliefKey::search_place`), worked out on every core while the key is in the cache.
    hashed: Vec<HashedKey>,
    places: Vec<u64>,
    /// Each environment's query (`u32::MAX` for one that is done).
    pub(super) query_of: Vec<u32>,
    /// The environment that asks each distinct query.
    queries: Vec<usize>,
    /// Each distinct query's answer, (joint action, time), nearest first.
    pub(super) answers: Vec<Vec<(u32, u64)>>,
    /// The queries searched (place, query), in the order they are searched, and their
    /// answers in that order.
    search_order: Vec<(u64, u32)>,
    found: Vec<Vec<(u32, u64)>>,
    /// Per distinct query: whether some environment asking it reads the answer.
    needed: Vec<bool>,
    /// Per environment: whether its rules read the plays this step.
    reads: Vec<bool>,
    /// The search's work spaces, lent to rayon's jobs and given back: a fresh one would be
    /// allocated and zeroed per job (tens per step), each as large as the history.
    scratch: Mutex<Vec<Scratch>>,
}

impl Searches {
    /// Each running environment's m nearest plays, as (joint action, time). Equal keys get
    /// equal answers, so each distinct key is searched once (every environment just reset
    /// asks with the initial belief's key), and the distinct searches run on every core.
    /// A key whose every environment has a D_t of one joint action is not searched where BAP
    /// plays that member without a draw (`bap::needs_plays`): its answer would not be read, unless
    /// a trace records it.
    /// Returns how many keys were searched.
    pub(super) fn search(&mut self, history: &History, cfg: &Config, ask: &Asking) -> usize {
        let (m, search, done) = (cfg.abap.m, cfg.abap.search, ask.done);
        ask.keys
            .par_iter()
            .with_min_len(256)
            .map(|k| (HashedKey::of(k), k.search_place()))
            .unzip_into_vecs(&mut self.hashed, &mut self.places);
        // Whether each environment's rules read the plays, on every core: D is unpacked only
        // under the option.
        let (space, mask, record) = (ask.space, ask.mask, ask.record);
        let na = space.size();
        let words = crate::backend::mask_words(na);
        (0..done.len())
            .into_par_iter()
            .with_min_len(256)
            .map_init(Vec::new, |in_d: &mut Vec<bool>, e| {
                if done[e] {
                    return false;
                }
                let mask = &mask[e * words..(e + 1) * words];
                let members = mask.iter().map(|w| w.count_ones() as usize).sum();
                let product = cfg.abap.product != bap::Product::Bap && {
                    in_d.resize(na, false);
                    crate::backend::unpack_mask(mask, in_d);
                    bap::by_product(space, in_d, cfg.abap.product)
                };
                record || (bap::needs_plays(members, cfg.abap.uninformed) && !product)
            })
            .collect_into_vec(&mut self.reads);
        let (first, odd) = (&mut self.first_of, &mut self.first_odd);
        let (of, queries) = (&mut self.query_of, &mut self.queries);
        first.clear();
        odd.clear();
        of.clear();
        queries.clear();
        let needed = &mut self.needed;
        needed.clear();
        let hashed = &self.hashed;
        for (e, k) in hashed.iter().enumerate() {
            if done[e] {
                of.push(u32::MAX);
                continue;
            }
            let n = queries.len() as u32;
            let q = match *first.entry(k.hash()).or_insert(n) {
                q if q == n || hashed[queries[q as usize]] == *k => q,
                _ => *odd.entry(*k).or_insert(n),
            };
            if q == n {
                queries.push(e);
                needed.push(false);
            }
            needed[q as usize] |= self.reads[e];
            of.push(q);
        }
        let keys = ask.keys;
        let searched = needed.iter().filter(|&&n| n).count();
        // Searched by `search_place`, not in environment order: on a saved CMU* history that
        // is a quarter faster on two threads. Each answer depends on its key alone. The
        // places were worked out with the hashes, not at each comparison.
        let (order, places) = (&mut self.search_order, &self.places);
        order.clear();
        order.extend(
            (0..queries.len() as u32)
                .filter(|&q| needed[q as usize])
                .map(|q| (places[queries[q as usize]], q)),
        );
        order.par_sort_unstable();
        self.answers.resize_with(queries.len(), Vec::new);
        self.answers[..queries.len()]
            .iter_mut()
            .for_each(Vec::clear);
        self.found.resize_with(order.len(), Vec::new);
        // In runs of queries; each search asks for the lists of the query after next, and for
        // the next one's newest postings near its mode (all the approximate search reads, the
        // start of the exact one's walk), while it works. Further ahead gained no more.
        self.found[..order.len()]
            .par_chunks_mut(QUERY_RUN)
            .zip(order.par_chunks(QUERY_RUN))
            .for_each_init(
                || (Lent::from(&self.scratch), Vec::new()),
                |(w, near), (outs, run)| {
                    for (i, (out, &(_, q))) in outs.iter_mut().zip(run).enumerate() {
                        if let Some(&(place, _)) = run.get(i + 2) {
                            history.ask_for_lists(place);
                        }
                        if let Some(&(place, _)) = run.get(i + 1) {
                            history.ask_for_place(place, m);
                        }
                        out.clear();
                        let key = &keys[queries[q as usize]];
                        match search {
                            Search::Exact => *near = history.nearest_in(key, m, w),
                            Search::Approximate => history.nearest_approx_into(key, m, w, near),
                        }
                        out.extend(near.iter().map(|n| (n.action, n.time)));
                    }
                },
            );
        for (found, &(_, q)) in self.found.iter_mut().zip(order.iter()) {
            std::mem::swap(&mut self.answers[q as usize], found);
        }
        searched
    }

    /// Copies each environment's answer to its plays (`near`); none for one that is done.
    pub(super) fn fill(&self, near: &mut [Vec<(u32, u64)>]) {
        let answers = &self.answers;
        near.par_iter_mut()
            .zip(self.query_of.par_iter())
            .with_min_len(256)
            .for_each(|(near, &q)| {
                near.clear();
                if q != u32::MAX {
                    near.extend_from_slice(&answers[q as usize]);
                }
            });
    }
}

/// Queries a search task takes in turn (`Searches::search`).
const QUERY_RUN: usize = 16;

/// A work space taken from a pool for one rayon job, given back when the job ends.
struct Lent<'a> {
    pool: &'a Mutex<Vec<Scratch>>,
    w: Scratch,
}

impl<'a> Lent<'a> {
    fn from(pool: &'a Mutex<Vec<Scratch>>) -> Lent<'a> {
        let w = pool.lock().map(|mut p| p.pop()).ok().flatten();
        Lent {
            pool,
            w: w.unwrap_or_default(),
        }
    }
}

impl Drop for Lent<'_> {
    fn drop(&mut self) {
        if let Ok(mut p) = self.pool.lock() {
            p.push(std::mem::take(&mut self.w));
        }
    }
}

impl std::ops::Deref for Lent<'_> {
    type Target = Scratch;
    fn deref(&self) -> &Scratch {
        &self.w
    }
}

impl std::ops::DerefMut for Lent<'_> {
    fn deref_mut(&mut self) -> &mut Scratch {
        &mut self.w
    }
}
