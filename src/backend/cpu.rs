//! The CPU backend: E beliefs in f32, each a `SparseBelief`, filtered in parallel with rayon.
//!
//! Only joint states the observation allows (camera sensing leaves a few cells per robot) are
//! candidates for the new belief, and each sums over its predecessors under the joint action.
//! From the diffuse initial belief each candidate pulls its predecessors from the belief; from
//! any smaller support the support's moves are pushed forward instead (`pushed`), which gives
//! the same sums bit for bit. A step then costs about the observation's support or the
//! belief's, not the joint space. Environments never interact inside the filter and the
//! parameter update is applied in environment order, so results do not depend on the number
//! of threads.

use crate::abap::key::BeliefKey;
use crate::backend::{Backend, FilterReport, StepSize, UpdateForm};
use crate::backend::{pushed, summed};
use crate::belief::sparse::{Initial, SparseBelief};
use crate::model::team::{MAX_ROBOTS, TeamGame, Tuple, for_each_choice};
use rayon::prelude::*;
use std::sync::Arc;

/// Per entry of theta, one step's `sum(w c)` and `sum(w)` (`Backend::learn`), side by side
/// (an addition reads and writes both: one cache line, not two), and the entries touched, so
/// that clearing costs what the step touched.
#[derive(Default)]
struct Batch {
    sums: Vec<summed::Sum>,
    /// Per range of joint states, its task's work space (kept to save allocations per step).
    ranges: Vec<summed::Scratch>,
    /// Per joint action, the environments on the initial belief that update it.
    initial_by_action: Vec<Vec<u32>>,
    /// The ranges of joint states and the environments' spans.
    plan: summed::Plan,
    /// Counts shared by the entries only initial beliefs reach (`summed::Range::shared`):
    /// per entry whether it shares, and per joint action the shared count. `sharing` is off
    /// until a step with the reuse pass, and after any other step.
    shares: Vec<bool>,
    shared_count: Vec<f32>,
    sharing: bool,
    /// Per joint action, this step's chain of its common count (`summed::Step::leads`).
    leads: Vec<summed::Lead>,
}

/// Entries of the initial support whose counts choose the shared ones (`common_counts`).
const SHARED_SAMPLE: usize = 64;

/// Ranges of joint states per thread: more than one, so that a thread that finishes early
/// takes another.
const RANGES_PER_THREAD: usize = 4;

pub struct CpuBackend {
    game: Arc<TeamGame>,
    init: Arc<Initial>,
    /// `pre[(s * 4 + a)]` = the (state, probability) pairs that move to `s` under `a`.
    pre_start: Vec<u32>,
    pre: Vec<(u32, f32)>,
    /// `onward[s * 4 + a]` = a robot's moves from `s` under `a`, for the pushed filter.
    onward: Vec<pushed::Onward>,
    /// The belief after the initial one, and whether it fell back, per (joint action,
    /// observation) met (`filter_initial`).
    after_initial: std::collections::HashMap<Box<[u32]>, (SparseBelief, bool)>,
    after_initial_entries: usize,
    beliefs: Vec<SparseBelief>,
    /// The beliefs before the last `filter`, which `learn` reads.
    prev: Vec<SparseBelief>,
    theta: Vec<f32>,
    /// The batched update's sums, kept so a step allocates nothing.
    batch: Batch,
    /// `StepSize::Visits` counts, one per entry of theta; empty until the first such update.
    visits: Vec<f32>,
}

/// One rayon task's buffers for `filter_one`.
#[derive(Default)]
struct FilterScratch {
    states: Vec<usize>,
    /// Per robot, the states its observation allows and their likelihoods.
    cands: [Vec<(usize, f32)>; MAX_ROBOTS],
    out: Vec<(u32, f32)>,
    pushed: pushed::Scratch,
}

/// A belief's support hashed to 256 bits: a joint state whose bit is clear is not in it, so
/// most predecessors are turned away without a search of the support.
struct Held([u64; 4]);

impl Held {
    fn of(b: &SparseBelief) -> Held {
        if b.initial {
            return Held([u64::MAX; 4]);
        }
        let mut bits = [0u64; 4];
        for &x in &b.idx {
            bits[(x as usize >> 6) & 3] |= 1 << (x & 63);
        }
        Held(bits)
    }
    #[inline]
    fn may_hold(&self, x: usize) -> bool {
        self.0[(x >> 6) & 3] >> (x & 63) & 1 != 0
    }
}

impl CpuBackend {
    /// Writes the shared counts out to their entries, which count on their own from then on.
    fn stop_sharing(&mut self) {
        let mut visits = std::mem::take(&mut self.visits);
        self.write_shared(&mut visits);
        self.visits = visits;
        self.forget_shares();
    }

    /// Every entry counts on its own, in `visits`.
    fn forget_shares(&mut self) {
        self.batch.shares.clear();
        self.batch.sharing = false;
    }

    /// Per joint action, the count most entries of the initial support hold, judged on a
    /// sample of the support: the entries with it join the shared count as the reuse pass
    /// meets them. Any count would give the same result; a common one saves the most.
    fn common_counts(&self) -> Vec<f32> {
        let na = self.game.joint_actions;
        let support = &self.init.support;
        let picks = SHARED_SAMPLE.min(support.len());
        (0..na)
            .map(|a| {
                let mut seen: Vec<u32> = (0..picks)
                    .map(|i| self.visits[support[i * support.len() / picks] as usize * na + a])
                    .map(f32::to_bits)
                    .collect();
                seen.sort_unstable();
                let runs = seen.chunk_by(|x, y| x == y);
                let most = runs.max_by_key(|r| r.len()).map_or(0, |r| r[0]);
                f32::from_bits(most)
            })
            .collect()
    }

    /// `visits` with the shared counts written to the entries that share them.
    fn write_shared(&self, visits: &mut [f32]) {
        if !self.batch.sharing {
            return;
        }
        let na = self.game.joint_actions;
        let counts = &self.batch.shared_count;
        let rows = visits
            .par_chunks_mut(na)
            .zip(self.batch.shares.par_chunks(na));
        rows.for_each(|(visits, shares)| {
            for (a, (v, &sharing)) in visits.iter_mut().zip(shares).enumerate() {
                if sharing {
                    *v = counts[a];
                }
            }
        });
    }

    pub fn new(game: Arc<TeamGame>, envs: usize) -> CpuBackend {
        let theta = vec![0.0; game.joint_states * game.joint_actions];
        let init = Arc::new(Initial::new(&game));
        let mut lists: Vec<Vec<(u32, f32)>> = vec![Vec::new(); game.s1 * 4];
        let mut onward = vec![pushed::Onward::default(); game.s1 * 4];
        for s in 0..game.s1 {
            for a in 0..4 {
                let on = &mut onward[s * 4 + a];
                for (j, (to, p)) in game.robot_moves(s, a).iter().enumerate() {
                    let list = &mut lists[to * 4 + a];
                    assert!(
                        list.len() < pushed::MAX_PREDECESSORS,
                        "a robot state has few predecessors under one action"
                    );
                    (on.to[j], on.p[j], on.place[j]) = (to as u32, p as f32, list.len() as u8);
                    on.len = j as u8 + 1;
                    list.push((s as u32, p as f32));
                }
            }
        }
        let mut pre_start = vec![0u32];
        let mut pre = Vec::new();
        for l in lists {
            pre.extend(l);
            pre_start.push(pre.len() as u32);
        }
        let beliefs = vec![
            SparseBelief {
                initial: true,
                ..Default::default()
            };
            envs
        ];
        CpuBackend {
            game,
            init,
            pre_start,
            pre,
            onward,
            after_initial: Default::default(),
            after_initial_entries: 0,
            prev: beliefs.clone(),
            beliefs,
            theta,
            batch: Batch::default(),
            visits: Vec::new(),
        }
    }

    pub fn description() -> String {
        format!("cpu (sparse f32, {} threads)", rayon::current_num_threads())
    }

    pub fn game(&self) -> &TeamGame {
        &self.game
    }

    pub fn sparse(&self, env: usize) -> &SparseBelief {
        &self.beliefs[env]
    }

    fn predecessors(&self, s: usize, a: usize) -> &[(u32, f32)] {
        &self.pre[self.pre_start[s * 4 + a] as usize..self.pre_start[s * 4 + a + 1] as usize]
    }

    /// `sum_x P(y|x,u) b(x)` for one joint state `y`; `held` is `b`'s support as bits.
    fn pull(&self, b: &SparseBelief, held: &Held, y: &Tuple, u: usize) -> f32 {
        let g = &*self.game;
        let mut sum = if g.collides(y, u) {
            b.get(g.encode(y), &self.init)
        } else {
            0.0
        };
        // On the stack: this runs for every candidate state of every environment.
        let mut lists: [&[(u32, f32)]; MAX_ROBOTS] = [&[]; MAX_ROBOTS];
        let mut lens = [0usize; MAX_ROBOTS];
        for i in 0..g.robots {
            lists[i] = self.predecessors(y[i], g.action_of(u, i));
            lens[i] = lists[i].len();
        }
        // The belief is looked up first: most predecessors lie outside its support, and the
        // lookup is cheaper than the collision test it spares.
        for_each_choice(&lens[..g.robots], |k| {
            let mut x = [0usize; MAX_ROBOTS];
            for i in 0..g.robots {
                x[i] = lists[i][k[i]].0 as usize;
            }
            let xi = g.encode(&x);
            if !held.may_hold(xi) {
                return;
            }
            let bx = b.get(xi, &self.init);
            if bx != 0.0 && g.valid(&x) && !g.collides(&x, u) {
                let mut p = 1.0f32;
                for i in 0..g.robots {
                    p *= lists[i][k[i]].1;
                }
                sum += p * bx;
            }
        });
        sum
    }

    /// Prediction alone by pushing the support through the kernel (the zero-likelihood fallback).
    fn push_predict(&self, b: &SparseBelief, u: usize) -> SparseBelief {
        let g = &*self.game;
        let mut acc: std::collections::BTreeMap<u32, f32> = std::collections::BTreeMap::new();
        let mut add = |x: usize, bx: f32| {
            g.for_each_successor(x, u, |y, q| {
                *acc.entry(y as u32).or_insert(0.0) += q as f32 * bx
            })
        };
        if b.initial {
            for &x in &self.init.support {
                add(x as usize, self.init.p);
            }
        } else {
            for (&x, &bx) in b.idx.iter().zip(&b.p) {
                add(x as usize, bx);
            }
        }
        let total: f64 = acc.values().map(|&v| v as f64).sum();
        SparseBelief {
            initial: false,
            idx: acc.keys().copied().collect(),
            p: acc.values().map(|&v| (v as f64 / total) as f32).collect(),
        }
    }

    /// One environment's next belief, written into `into`'s buffers (an old belief's, so
    /// that a step allocates nothing), and whether it fell back to the prediction.
    fn filter_one(
        &self,
        b: &SparseBelief,
        u: usize,
        z: &[u32],
        w: &mut FilterScratch,
        into: SparseBelief,
    ) -> (SparseBelief, bool) {
        let g = &*self.game;
        let lens = self.candidates(z, w);
        w.out.clear();
        if pushed::pays(b, &lens[..g.robots]) {
            pushed::sums(g, &self.onward, b, u, &w.cands, &mut w.pushed, &mut w.out);
        } else {
            self.pull_all(b, u, &w.cands, &lens[..g.robots], &mut w.out);
        }
        self.normalised(b, u, &mut w.out, into)
    }

    /// Each robot's states that observation `z` allows, with their likelihoods, into
    /// `w.cands` (increasing); how many each.
    fn candidates(&self, z: &[u32], w: &mut FilterScratch) -> [usize; MAX_ROBOTS] {
        let g = &*self.game;
        let mut lens = [0usize; MAX_ROBOTS];
        for i in 0..g.robots {
            g.robot_states_into(z[i] as usize, &mut w.states);
            let c = &mut w.cands[i];
            c.clear();
            c.extend(
                w.states
                    .iter()
                    .map(|&s| (s, g.robot_likelihood(s, z[i] as usize) as f32))
                    .filter(|c| c.1 > 0.0),
            );
            lens[i] = c.len();
        }
        lens
    }

    /// The unnormalised new belief by pulling every candidate (robot 0 fastest) from its
    /// predecessors: `(joint state, likelihood * prediction)` where the prediction is not zero.
    fn pull_all(
        &self,
        b: &SparseBelief,
        u: usize,
        cands: &[Vec<(usize, f32)>],
        lens: &[usize],
        out: &mut Vec<(u32, f32)>,
    ) {
        let g = &*self.game;
        let held = Held::of(b);
        for_each_choice(lens, |k| {
            let mut y = [0usize; MAX_ROBOTS];
            let mut like = 1.0f32;
            for i in 0..g.robots {
                y[i] = cands[i][k[i]].0;
                like *= cands[i][k[i]].1;
            }
            if g.valid(&y) {
                let pr = self.pull(b, &held, &y, u);
                if pr != 0.0 {
                    out.push((g.encode(&y) as u32, like * pr));
                }
            }
        });
    }

    /// `out` normalised into `into`'s buffers, or the prediction alone where the observation
    /// leaves nothing (and whether it fell back so).
    fn normalised(
        &self,
        b: &SparseBelief,
        u: usize,
        out: &mut [(u32, f32)],
        into: SparseBelief,
    ) -> (SparseBelief, bool) {
        let norm: f64 = out.iter().map(|e| e.1 as f64).sum();
        if !(norm > 0.0 && norm.is_finite()) {
            return (self.push_predict(b, u), true);
        }
        out.sort_unstable_by_key(|e| e.0);
        let inv = 1.0 / norm;
        let (mut idx, mut p) = (into.idx, into.p);
        idx.clear();
        p.clear();
        idx.extend(out.iter().map(|e| e.0));
        p.extend(out.iter().map(|e| (e.1 as f64 * inv) as f32));
        (
            SparseBelief {
                initial: false,
                idx,
                p,
            },
            false,
        )
    }

    fn for_each_entry(&self, b: &SparseBelief, mut f: impl FnMut(usize, f32)) {
        if b.initial {
            for &x in &self.init.support {
                f(x as usize, self.init.p);
            }
        } else {
            for (&x, &p) in b.idx.iter().zip(&b.p) {
                f(x as usize, p);
            }
        }
    }

    /// Restores beliefs (from a checkpoint).
    pub fn set_beliefs(&mut self, beliefs: Vec<SparseBelief>) {
        assert_eq!(beliefs.len(), self.beliefs.len());
        self.prev = beliefs.clone();
        self.beliefs = beliefs;
    }

    pub fn beliefs(&self) -> &[SparseBelief] {
        &self.beliefs
    }
}

impl CpuBackend {
    fn q_of(&self, beliefs: &[SparseBelief], out: &mut [f32]) {
        let na = self.game.joint_actions;
        // The initial belief spans nearly every joint state and is the same in every
        // environment: its Q is summed once (in the same order, so bit for bit the same), on
        // one core while the other beliefs' run on the rest.
        let initial = beliefs.iter().any(|b| b.initial);
        let (init_q, ()) = rayon::join(
            || {
                initial.then(|| {
                    let mut q = vec![0.0; na];
                    self.q_one(
                        &SparseBelief {
                            initial: true,
                            ..Default::default()
                        },
                        &mut q,
                    );
                    q
                })
            },
            || {
                out.par_chunks_mut(na)
                    .zip(beliefs.par_iter())
                    .filter(|(_, b)| !b.initial)
                    .for_each(|(q, b)| self.q_one(b, q))
            },
        );
        if let Some(qi) = init_q {
            for (q, _) in out.chunks_mut(na).zip(beliefs).filter(|(_, b)| b.initial) {
                q.copy_from_slice(&qi);
            }
        }
    }

    fn q_one(&self, b: &SparseBelief, q: &mut [f32]) {
        let na = self.game.joint_actions;
        let theta = &self.theta;
        q.fill(0.0);
        self.for_each_entry(b, |x, p| {
            let row = &theta[x * na..(x + 1) * na];
            for (qu, &t) in q.iter_mut().zip(row) {
                *qu += p * t;
            }
        });
    }

    fn update(&mut self, actions: &[u32], obs: &[u32], skip: &[bool]) -> FilterReport {
        let n = self.game.robots;
        self.filter_initial(actions, obs, skip);
        // The belief before the last step is no longer needed: its buffers take the next one.
        let old = std::mem::take(&mut self.prev);
        let me = &*self;
        let results: Vec<(SparseBelief, bool)> = old
            .into_par_iter()
            .enumerate()
            .map_init(FilterScratch::default, |w, (e, into)| {
                if skip[e] {
                    return (into, false);
                }
                let (u, z) = (actions[e] as usize, &obs[e * n..(e + 1) * n]);
                let from_initial = me.beliefs[e]
                    .initial
                    .then(|| me.after_initial.get(&initial_key(u, z)[..=n]));
                if let Some(Some((b, fell_back))) = from_initial {
                    (b.copy_into(into), *fell_back)
                } else {
                    me.filter_one(&me.beliefs[e], u, z, w, into)
                }
            })
            .collect();
        let mut report = FilterReport::default();
        self.prev = Vec::with_capacity(results.len());
        for (e, (b, fell_back)) in results.into_iter().enumerate() {
            if skip[e] {
                self.prev.push(self.beliefs[e].clone());
            } else {
                self.prev.push(std::mem::replace(&mut self.beliefs[e], b));
                report.fallbacks += fell_back as usize;
            }
        }
        report
    }
}

impl CpuBackend {
    /// Fills `after_initial` with the new belief of each (joint action, observation) that an
    /// environment on the initial belief meets this step: every environment just reset starts
    /// from that one belief, and its filter, the costliest (every predecessor is in the
    /// support), depends on nothing else. Up to `AFTER_INITIAL` pairs are kept across steps.
    fn filter_initial(&mut self, actions: &[u32], obs: &[u32], skip: &[bool]) {
        let n = self.game.robots;
        if self.after_initial.len() >= AFTER_INITIAL
            || self.after_initial_entries >= AFTER_INITIAL_ENTRIES
        {
            return;
        }
        let mut missing: Vec<(usize, &[u32])> = (0..skip.len())
            .filter(|&e| !skip[e] && self.beliefs[e].initial)
            .map(|e| (actions[e] as usize, &obs[e * n..(e + 1) * n]))
            .filter(|&(u, z)| !self.after_initial.contains_key(&initial_key(u, z)[..=n]))
            .collect();
        missing.sort_unstable();
        missing.dedup();
        missing.truncate(AFTER_INITIAL - self.after_initial.len());
        let initial = SparseBelief {
            initial: true,
            ..Default::default()
        };
        let me = &*self;
        let made: Vec<(SparseBelief, bool)> = missing
            .par_iter()
            .map_init(FilterScratch::default, |w, &(u, z)| {
                me.filter_one(&initial, u, z, w, SparseBelief::default())
            })
            .collect();
        for ((u, z), b) in missing.into_iter().zip(made) {
            // Onboard sensing leaves beliefs of thousands of states: the table's size is
            // bounded in entries, which the memory estimate counts, as well as in pairs.
            if self.after_initial_entries + b.0.idx.len() > AFTER_INITIAL_ENTRIES {
                break;
            }
            self.after_initial_entries += b.0.idx.len();
            self.after_initial.insert(initial_key(u, z)[..=n].into(), b);
        }
    }
}

/// The most (joint action, observation) pairs whose belief after the initial one is kept,
/// and the most belief entries they hold together (8 bytes each).
const AFTER_INITIAL: usize = 4096;
pub const AFTER_INITIAL_ENTRIES: usize = 1 << 18;

/// `after_initial`'s key: the joint action, then the observation (its first `1 + robots`).
fn initial_key(u: usize, z: &[u32]) -> [u32; 1 + MAX_ROBOTS] {
    let mut key = [0u32; 1 + MAX_ROBOTS];
    key[0] = u as u32;
    key[1..=z.len()].copy_from_slice(z);
    key
}

impl Backend for CpuBackend {
    fn describe(&self) -> String {
        CpuBackend::description()
    }

    fn envs(&self) -> usize {
        self.beliefs.len()
    }

    fn set_theta(&mut self, theta: &[f32]) {
        assert_eq!(theta.len(), self.theta.len(), "theta has J * U entries");
        self.theta.copy_from_slice(theta);
    }

    fn theta(&mut self) -> Vec<f32> {
        self.theta.clone()
    }

    fn reset(&mut self, envs: &[usize]) {
        for &e in envs {
            self.beliefs[e] = SparseBelief {
                initial: true,
                ..Default::default()
            };
        }
    }

    fn observe(
        &mut self,
        delta: f64,
        q: &mut [f32],
        mask: &mut [u32],
        keys: Option<&mut [BeliefKey]>,
    ) {
        self.q_of(&self.beliefs, q);
        let na = self.game.joint_actions;
        let w = crate::backend::mask_words(na);
        q.par_chunks(na)
            .zip(mask.par_chunks_mut(w))
            .with_min_len(256)
            .for_each(|(qe, me)| crate::backend::delta_optimal(qe, delta, me));
        if let Some(out) = keys {
            out.par_iter_mut()
                .zip(self.beliefs.par_iter())
                .for_each(|(k, b)| {
                    *k = if b.initial {
                        self.init.key
                    } else {
                        BeliefKey::top(&b.idx, &b.p)
                    };
                });
        }
    }

    fn filter(
        &mut self,
        actions: &[u32],
        obs: &[u32],
        skip: &[bool],
        q_next: Option<&mut [f32]>,
    ) -> FilterReport {
        let report = self.update(actions, obs, skip);
        if let Some(q) = q_next {
            self.q_of(&self.beliefs, q);
        }
        report
    }

    fn learn(
        &mut self,
        form: UpdateForm,
        step: StepSize,
        actions: &[u32],
        coeff: &[f32],
        target: &[f32],
    ) {
        let na = self.game.joint_actions;
        let counted = matches!(step, StepSize::Visits { .. });
        if counted && self.visits.is_empty() {
            self.visits = vec![0.0; self.theta.len()];
        }
        if self.batch.sums.len() != self.theta.len() {
            self.batch.sums = vec![summed::Sum::default(); self.theta.len()];
        }
        // The joint states are cut into ranges, one task each (`summed`). An entry lies in one
        // range, whose task takes the environments in order, so the result does not depend on
        // the cut or the number of threads.
        let states = self.game.joint_states;
        summed::initial_by_action(
            &self.prev,
            actions,
            coeff,
            &mut self.batch.initial_by_action,
            na,
        );
        let reuse = summed::reuses(&self.batch.initial_by_action, form);
        self.batch.plan.make(
            &self.prev,
            coeff,
            &self.init,
            (&self.batch.initial_by_action, reuse),
            states,
            RANGES_PER_THREAD * rayon::current_num_threads(),
        );
        let lead = form == UpdateForm::SemiGradient && reuse;
        let share = lead && counted && !self.init.support.is_empty();
        if !share {
            self.stop_sharing();
        } else if !self.batch.sharing {
            self.batch.shared_count = self.common_counts();
            self.batch.shares.clear();
            self.batch.shares.resize(self.theta.len(), false);
            self.batch.sharing = true;
        }
        let mut parts = Vec::new();
        let (mut theta, mut sums) = (&mut self.theta[..], &mut self.batch.sums[..]);
        let mut visits = &mut self.visits[..];
        let mut shares = &mut self.batch.shares[..];
        self.batch
            .ranges
            .resize_with(self.batch.plan.cuts.len() - 1, Default::default);
        let mut scratch = self.batch.ranges.iter_mut();
        for cut in self.batch.plan.cuts.windows(2) {
            let (lo, hi) = (cut[0], cut[1]);
            let n = (hi - lo) * na;
            let (t, t_rest) = std::mem::take(&mut theta).split_at_mut(n);
            let (s, s_rest) = std::mem::take(&mut sums).split_at_mut(n);
            let (v, v_rest) = std::mem::take(&mut visits).split_at_mut(if counted { n } else { 0 });
            (theta, sums, visits) = (t_rest, s_rest, v_rest);
            let (h, h_rest) = std::mem::take(&mut shares).split_at_mut(if share { n } else { 0 });
            shares = h_rest;
            let range = summed::Range {
                lo,
                hi,
                theta: t,
                sums: s,
                visits: v,
                shared: h,
            };
            parts.push((range, scratch.next().expect("one work space per range")));
        }
        let step = summed::Step {
            prev: &self.prev,
            init: &self.init,
            actions,
            coeff,
            target,
            step,
            form,
            na,
            initial_by_action: &self.batch.initial_by_action,
            reuse,
            spans: &self.batch.plan.spans,
            shared_start: &[],
            leads: &[],
        };
        if lead {
            let starts = share.then_some(&self.batch.shared_count[..]);
            summed::leads(&step, starts, &mut self.batch.leads);
        }
        let step = summed::Step {
            shared_start: if share { &self.batch.shared_count } else { &[] },
            leads: if lead { &self.batch.leads } else { &[] },
            ..step
        };
        parts
            .into_par_iter()
            .for_each(|(range, w)| summed::update_range(&step, range, w));
        if share {
            for (a, lead) in self.batch.leads.iter().enumerate() {
                if !self.batch.initial_by_action[a].is_empty() {
                    self.batch.shared_count[a] = lead.count;
                }
            }
        }
    }

    fn visits(&mut self) -> Vec<f32> {
        if self.visits.is_empty() {
            return vec![0.0; self.theta.len()];
        }
        let mut out = self.visits.clone();
        self.write_shared(&mut out);
        out
    }

    fn set_visits(&mut self, visits: &[f32]) {
        assert_eq!(visits.len(), self.theta.len(), "visits have J * U entries");
        self.visits = visits.to_vec();
        self.forget_shares();
    }

    fn save_beliefs(&mut self) -> Vec<SparseBelief> {
        self.beliefs.clone()
    }

    fn load_beliefs(&mut self, beliefs: &[SparseBelief]) {
        self.set_beliefs(beliefs.to_vec());
    }

    fn belief(&mut self, env: usize) -> Vec<(usize, f64)> {
        let mut v = Vec::new();
        self.for_each_entry(&self.beliefs[env], |x, p| v.push((x, p as f64)));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::map::Map;
    use crate::model::team::Sensing;
    use crate::rng::Stream;

    /// A belief over `k` distinct valid joint states drawn near `x` (each robot a few moves
    /// from its part of it, so that supports overlap the candidates' predecessors), with some
    /// entries exactly zero.
    fn belief_near(g: &TeamGame, x: &Tuple, k: usize, rng: &mut Stream) -> SparseBelief {
        let mut picked = std::collections::BTreeMap::new();
        for _ in 0..k * 4 {
            let mut t = *x;
            for s in t.iter_mut().take(g.robots) {
                for _ in 0..rng.below(3) {
                    let moves = g.robot_moves(*s, rng.below(4));
                    *s = moves.to[rng.below(moves.len as usize)] as usize;
                }
            }
            if g.valid(&t) && picked.len() < k {
                let p = if rng.below(10) == 0 {
                    0.0
                } else {
                    rng.uniform() as f32
                };
                picked.insert(g.encode(&t) as u32, p);
            }
        }
        SparseBelief {
            initial: false,
            idx: picked.keys().copied().collect(),
            p: picked.values().copied().collect(),
        }
    }

    fn bits(v: &[(u32, f32)]) -> Vec<(u32, u32)> {
        v.iter().map(|&(x, p)| (x, p.to_bits())).collect()
    }

    /// The pushed sums are pull's, bit for bit: on beliefs met along simulated trajectories
    /// and on made-up supports, with camera and onboard sensing, for one to three robots.
    #[test]
    fn pushing_the_support_forward_sums_what_pulling_the_candidates_does() {
        let small = "cells 6\nlink 0 E 1 W open\nlink 1 E 2 W open\nlink 3 E 4 W open\n\
                     link 4 E 5 W door\nlink 0 S 3 N open\nlink 2 S 5 N open\n\
                     robot start 0 E goal 2\nrobot start 3 E goal 5\nrobot start 4 N goal 1\n";
        let camera = Sensing::Camera {
            p_cell: 0.8,
            p_dir: 0.9,
        };
        let maps = [
            (crate::scenario::load_map("isr").unwrap(), 2, camera),
            (crate::scenario::load_map("mit").unwrap(), 1, camera),
            (
                Map::parse(small, std::path::Path::new("small")).unwrap(),
                3,
                camera,
            ),
            (
                Map::parse(small, std::path::Path::new("small")).unwrap(),
                2,
                Sensing::Onboard,
            ),
        ];
        let mut compared = 0;
        for (case, (map, robots, sensing)) in maps.into_iter().enumerate() {
            let g = Arc::new(TeamGame::new(map, robots, sensing, 0.95, 1 << 30).unwrap());
            let cpu = CpuBackend::new(g.clone(), 1);
            let mut rng = Stream::new(7, case as u64);
            let mut w = FilterScratch::default();
            let (mut pulled, mut pushed) = (Vec::new(), Vec::new());
            for trial in 0..60 {
                let mut x = g.start_state();
                let mut b = SparseBelief {
                    initial: true,
                    ..Default::default()
                };
                for step in 0..25 {
                    let u = rng.below(g.joint_actions);
                    x = g.step(x, u, &mut rng).0;
                    let t = g.decode(x);
                    let z: Vec<u32> = (0..robots)
                        .map(|i| g.observe_robot(t[i], &mut rng) as u32)
                        .collect();
                    let made_up = belief_near(&g, &t, 1 + rng.below(60), &mut rng);
                    for belief in [&b, &made_up] {
                        if belief.initial {
                            continue;
                        }
                        let lens = cpu.candidates(&z, &mut w);
                        pulled.clear();
                        pushed.clear();
                        cpu.pull_all(belief, u, &w.cands, &lens[..robots], &mut pulled);
                        pushed::sums(
                            &g,
                            &cpu.onward,
                            belief,
                            u,
                            &w.cands,
                            &mut w.pushed,
                            &mut pushed,
                        );
                        assert_eq!(
                            bits(&pushed),
                            bits(&pulled),
                            "case {case}, trial {trial}, step {step}"
                        );
                        compared += 1;
                    }
                    b = cpu.filter_one(&b, u, &z, &mut w, SparseBelief::default()).0;
                }
            }
        }
        assert!(compared > 5000, "{compared}");
    }

    /// Environments on the initial belief take its filtered belief from the table of
    /// (joint action, observation) pairs, across steps too: each equals its own filter.
    #[test]
    fn the_belief_after_the_initial_one_is_each_environments_own() {
        let map = crate::scenario::load_map("isr").unwrap();
        let camera = Sensing::Camera {
            p_cell: 0.8,
            p_dir: 0.9,
        };
        let g = Arc::new(TeamGame::new(map, 2, camera, 0.95, 1 << 30).unwrap());
        let envs = 64;
        let mut cpu = CpuBackend::new(g.clone(), envs);
        let mut rng = Stream::new(3, 0);
        let mut w = FilterScratch::default();
        let t = g.decode(g.start_state());
        for step in 0..4 {
            // Few actions, so that pairs repeat within a step and across steps.
            let actions: Vec<u32> = (0..envs).map(|_| rng.below(3) as u32).collect();
            let obs: Vec<u32> = (0..envs * 2)
                .map(|i| g.observe_robot(t[i % 2], &mut rng) as u32)
                .collect();
            let skip: Vec<bool> = (0..envs).map(|e| e % 9 == 8).collect();
            let before: Vec<SparseBelief> = cpu.beliefs.clone();
            cpu.update(&actions, &obs, &skip);
            for e in 0..envs {
                if skip[e] {
                    continue;
                }
                let (u, z) = (actions[e] as usize, &obs[2 * e..2 * e + 2]);
                let own = cpu.filter_one(&before[e], u, z, &mut w, SparseBelief::default());
                assert_eq!(cpu.beliefs[e], own.0, "step {step}, environment {e}");
            }
            let resets: Vec<usize> = (0..envs).filter(|e| e % 3 != step % 3).collect();
            cpu.reset(&resets);
        }
        assert!(!cpu.after_initial.is_empty());
    }
}
