//! The CPU filter's sums found by pushing the belief's support forward.
//!
//! `CpuBackend::pull` visits every joint state the observation allows and looks up each of its
//! predecessors in the belief, and most of them are not there: camera sensing leaves about a
//! hundred candidates of about ten predecessors each, while a belief after its first step holds
//! about thirty states of at most nine successors. Here each support state's successors are
//! generated instead, those the observation rules out dropped, and the terms left are summed
//! per candidate in the order pull sums them (its stay term first, then its predecessors,
//! robot 0 fastest), so the new belief is the same bit for bit whichever way it was found.

use crate::belief::sparse::SparseBelief;
use crate::model::team::{MAX_ROBOTS, TeamGame, Tuple, for_each_choice};

/// One robot's moves from a state under an action, each with its place in the predecessor
/// list of the state it reaches (`CpuBackend::pre`), which fixes pull's order of terms.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Onward {
    pub len: u8,
    pub to: [u32; 3],
    pub p: [f32; 3],
    pub place: [u8; 3],
}

/// A predecessor list longer than this would not fit its place in a term's order key.
pub(super) const MAX_PREDECESSORS: usize = u8::MAX as usize;

/// One filter task's buffers for `sums`.
#[derive(Debug, Default)]
pub(super) struct Scratch {
    /// Per robot and single-robot state: its place among the robot's candidates, or `FREE`.
    at: [Vec<u32>; MAX_ROBOTS],
    /// (candidate << 32 | order within the candidate's sum, term).
    terms: Vec<(u64, f32)>,
    /// Per candidate, where its terms start (`by_candidate`), and the terms' copy.
    starts: Vec<u32>,
    spare: Vec<(u64, f32)>,
}

const FREE: u32 = u32::MAX;

/// Whether pushing `b` forward costs no more than pulling the candidates: both generate one
/// term per (state, move) pair, over the support one way and over the candidates the other.
/// (A candidate's place must fit in 32 bits of a term's key.) A support of more than
/// `MAX_PUSHED` states pulls too: its terms, some states times the moves, would take a work
/// space per task that the memory estimate does not count (onboard sensing spreads beliefs
/// over much of the joint space; camera sensing keeps them to about a hundred states).
pub(super) fn pays(b: &SparseBelief, lens: &[usize]) -> bool {
    let candidates = lens.iter().try_fold(1u64, |c, &l| c.checked_mul(l as u64));
    !b.initial
        && b.idx.len() <= MAX_PUSHED
        && candidates.is_some_and(|c| c < 1 << 32 && b.idx.len() as u64 <= c)
}

/// The largest support pushed forward.
const MAX_PUSHED: usize = 4096;

/// Appends to `out` the unnormalised new belief, `(joint state, likelihood * prediction)`
/// for every candidate whose prediction is not zero, in increasing joint state: what pull
/// gives, bit for bit. `cands[i]` are robot i's candidate states (increasing) with their
/// likelihoods; `onward[s * 4 + a]` a robot's moves.
pub(super) fn sums(
    g: &TeamGame,
    onward: &[Onward],
    b: &SparseBelief,
    u: usize,
    cands: &[Vec<(usize, f32)>],
    w: &mut Scratch,
    out: &mut Vec<(u32, f32)>,
) {
    let n = g.robots;
    for (i, c) in cands.iter().enumerate().take(n) {
        if w.at[i].len() < g.s1 {
            w.at[i].resize(g.s1, FREE);
        }
        for (k, &(s, _)) in c.iter().enumerate() {
            w.at[i][s] = k as u32;
        }
    }
    let mut lens = [0usize; MAX_ROBOTS];
    for i in 0..n {
        lens[i] = cands[i].len();
    }
    let at = &w.at;
    // A tuple's place in pull's enumeration of candidates (robot 0 fastest), if it is one.
    let place = |t: &Tuple| -> Option<u64> {
        let (mut cell, mut stride) = (0u64, 1u64);
        for i in 0..n {
            let k = at[i][t[i]];
            if k == FREE {
                return None;
            }
            cell += k as u64 * stride;
            stride *= lens[i] as u64;
        }
        Some(cell)
    };
    let terms = &mut w.terms;
    terms.clear();
    for (&x, &bx) in b.idx.iter().zip(&b.p) {
        // Pull skips a predecessor whose belief is zero, invalid or colliding.
        if bx == 0.0 {
            continue;
        }
        let t = g.decode(x as usize);
        if !g.valid(&t) {
            continue;
        }
        if g.collides(&t, u) {
            // Its stay term, which pull adds first.
            if let Some(cell) = place(&t) {
                terms.push((cell << 32, bx));
            }
            continue;
        }
        // Each robot's moves that end on one of its candidates: (its part of the candidate's
        // place, its part of the order key, its probability).
        let mut kept = [[(0u64, 0u64, 0.0f32); 3]; MAX_ROBOTS];
        let mut counts = [0usize; MAX_ROBOTS];
        let mut stride = 1u64;
        for i in 0..n {
            let m = &onward[t[i] * 4 + g.action_of(u, i)];
            for j in 0..m.len as usize {
                let k = at[i][m.to[j] as usize];
                if k != FREE {
                    // Pull's predecessor choice, robot 0 fastest: the last robot's place
                    // weighs most.
                    kept[i][counts[i]] =
                        (k as u64 * stride, (m.place[j] as u64) << (8 * i), m.p[j]);
                    counts[i] += 1;
                }
            }
            stride *= lens[i] as u64;
        }
        if n == 2 {
            // The usual team, without the general loop's bookkeeping; the same terms.
            for &(c1, o1, p1) in &kept[1][..counts[1]] {
                for &(c0, o0, p0) in &kept[0][..counts[0]] {
                    terms.push(((c0 + c1) << 32 | ((o0 | o1) + 1), 1.0f32 * p0 * p1 * bx));
                }
            }
            continue;
        }
        for_each_choice(&counts[..n], |k| {
            let (mut cell, mut order, mut p) = (0u64, 0u64, 1.0f32);
            for i in 0..n {
                let (c, o, pi) = kept[i][k[i]];
                cell += c;
                order |= o;
                p *= pi;
            }
            terms.push((cell << 32 | (order + 1), p * bx));
        });
    }
    by_candidate(
        terms,
        &mut w.spare,
        &mut w.starts,
        lens[..n].iter().product(),
    );
    let mut i = 0;
    while i < terms.len() {
        let cell = terms[i].0 >> 32;
        let mut sum = 0.0f32;
        while i < terms.len() && terms[i].0 >> 32 == cell {
            sum += terms[i].1;
            i += 1;
        }
        let (mut y, mut like, mut rest) = ([0usize; MAX_ROBOTS], 1.0f32, cell as usize);
        for r in 0..n {
            let c = &cands[r][rest % lens[r]];
            rest /= lens[r];
            y[r] = c.0;
            like *= c.1;
        }
        if sum != 0.0 && g.valid(&y) {
            out.push((g.encode(&y) as u32, like * sum));
        }
    }
    for (i, c) in cands.iter().enumerate().take(n) {
        for &(s, _) in c {
            w.at[i][s] = FREE;
        }
    }
}

/// Sorts the terms by key. A step's terms are a few per candidate: where the candidates are
/// few, they are counted into place by candidate and each candidate's few put in order;
/// otherwise sorted.
fn by_candidate(
    terms: &mut Vec<(u64, f32)>,
    spare: &mut Vec<(u64, f32)>,
    starts: &mut Vec<u32>,
    candidates: usize,
) {
    if candidates > 4 * terms.len() + 64 {
        terms.sort_unstable_by_key(|t| t.0);
        return;
    }
    starts.clear();
    starts.resize(candidates + 1, 0);
    for t in terms.iter() {
        starts[(t.0 >> 32) as usize + 1] += 1;
    }
    for c in 0..candidates {
        starts[c + 1] += starts[c];
    }
    spare.clear();
    spare.resize(terms.len(), (0, 0.0));
    for t in terms.iter() {
        let c = (t.0 >> 32) as usize;
        spare[starts[c] as usize] = *t;
        starts[c] += 1;
    }
    // `starts[c]` is now candidate c's end; its terms came in support order.
    let mut from = 0;
    for &end in &starts[..candidates] {
        let run = &mut spare[from..end as usize];
        for i in 1..run.len() {
            let mut j = i;
            while j > 0 && run[j - 1].0 > run[j].0 {
                run.swap(j - 1, j);
                j -= 1;
            }
        }
        from = end as usize;
    }
    std::mem::swap(terms, spare);
}
