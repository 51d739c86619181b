//! Biased adaptive play (Wang & Sandholm, NIPS 2002), as docs/model.md ("Coordination") states it.
//!
//! Joint actions are numbers in base `own` (agent 0 the least significant digit). The virtual
//! game gives 1 to the joint actions in D and 0 elsewhere.

use crate::rng::Stream;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JointSpace {
    pub agents: usize,
    /// Actions of one agent.
    pub own: usize,
}

impl JointSpace {
    pub fn size(&self) -> usize {
        self.own.pow(self.agents as u32)
    }
    /// Where agent `i`'s part starts in a joint action's bits, if the own actions are a power
    /// of two (navigation's four): the rules take parts dozens of times a decision, and a shift
    /// spares the divisions.
    #[inline]
    fn shift(&self, i: usize) -> Option<usize> {
        self.own
            .is_power_of_two()
            .then(|| self.own.trailing_zeros() as usize * i)
    }
    /// What agent `i`'s part is multiplied by in a joint action.
    #[inline]
    fn place(&self, i: usize) -> usize {
        self.shift(i)
            .map_or_else(|| self.own.pow(i as u32), |s| 1 << s)
    }
    #[inline]
    pub fn part(&self, u: u32, i: usize) -> usize {
        match self.shift(i) {
            Some(s) => (u as usize >> s) & (self.own - 1),
            None => (u as usize / self.place(i)) % self.own,
        }
    }
    /// `u` with agent `i`'s part replaced by `a`.
    #[inline]
    pub fn with_part(&self, u: u32, i: usize, a: usize) -> u32 {
        let place = self.place(i);
        (u as usize - self.part(u, i) * place + a * place) as u32
    }
    /// Whether D (its members, sorted) holds two joint actions whose parts do not combine: some
    /// mix of them, each agent's part taken from one or the other, is not in D. That is where
    /// agents that pick members of D independently can miscoordinate.
    pub fn conflict(&self, members: &[u32]) -> bool {
        for (k, &u) in members.iter().enumerate() {
            for &v in &members[k + 1..] {
                for pick in 1..(1u32 << self.agents) - 1 {
                    let mut mix = u;
                    for i in (0..self.agents).filter(|i| pick >> i & 1 == 1) {
                        mix = self.with_part(mix, i, self.part(v, i));
                    }
                    if members.binary_search(&mix).is_err() {
                        return true;
                    }
                }
            }
        }
        false
    }
    /// Whether D (as `in_d`) is a product set: every mix of its members, each agent's part
    /// taken from any member, is a member. That is D without a `conflict`; it is tested here by
    /// size, since D always lies in the product of its agents' parts.
    pub fn product(&self, in_d: &[bool]) -> bool {
        let members = || (0..in_d.len() as u32).filter(|&u| in_d[u as usize]);
        // One pass per agent, so that nothing is allocated per decision.
        let parts = |i| {
            members()
                .fold(0u64, |p, u| p | 1 << self.part(u, i))
                .count_ones()
        };
        let mixes: usize = (0..self.agents).map(|i| parts(i) as usize).product();
        let size = members().count();
        size > 0 && mixes == size
    }
    /// The others' profile: `u` with agent `i`'s part zeroed.
    pub fn others(&self, u: u32, i: usize) -> u32 {
        self.with_part(u, i, 0)
    }
}

/// One agent's view of one decision: the m sampled-from plays (joint action, time) and D.
pub struct Decision<'a> {
    pub space: JointSpace,
    pub agent: usize,
    /// The nearest plays, each (joint action, time).
    pub plays: &'a [(u32, u64)],
    pub m: usize,
    pub k: usize,
    /// `in_d[u]`: u is in the delta-optimal set.
    pub in_d: &'a [bool],
    pub uninformed: Uninformed,
}

/// What an agent plays when none of its sampled profiles can be completed into D, so every own
/// action ties at payoff 0 in the virtual game.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Uninformed {
    /// Any own action, uniformly (the tie rule read literally).
    Any,
    /// Its own part of a uniformly drawn member of D: the tie is broken toward actions that
    /// some member of D uses, since the rest can never score in the virtual game.
    OwnPartOfD,
}

/// What CAQL plays where D holds more than one joint action and is a product set
/// (`JointSpace::product`): there any own part of any member coordinates, whatever the others
/// pick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Product {
    /// BAP as everywhere else (with the search, and its bias toward the latest convention).
    #[default]
    Bap,
    /// Its own part of a uniformly drawn member of D, as No-Coord plays, with no search.
    OwnPartOfD,
}

/// Checks `k <= m / (N + 2)`, the condition BAP's convergence proof needs.
pub fn check_k(k: usize, m: usize, agents: usize) -> Result<(), String> {
    if k == 0 || m == 0 {
        return Err(format!("k and m must be at least 1 (k = {k}, m = {m})"));
    }
    if k * (agents + 2) > m {
        return Err(format!(
            "k = {k} is more than m/(N+2) = {m}/{} = {:.3}; BAP needs k <= m/(N+2)",
            agents + 2,
            m as f64 / (agents + 2) as f64
        ));
    }
    Ok(())
}

/// The most draws `sample` makes on the stack.
const SMALL: usize = 16;

/// `k` draws of `0..m`, on the stack when there are few (every decision makes one).
pub enum Sampled {
    Small([usize; SMALL], usize),
    Large(Vec<usize>),
}

impl std::ops::Deref for Sampled {
    type Target = [usize];
    fn deref(&self) -> &[usize] {
        match self {
            Sampled::Small(a, k) => &a[..*k],
            Sampled::Large(v) => v,
        }
    }
}

/// `sample`'s draws by shuffling the whole of `0..m` (its reference, and its way for many
/// draws).
pub fn sample_by_shuffle(m: usize, k: usize, rng: &mut Stream) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..m).collect();
    for i in 0..k {
        let j = i + rng.below(m - i);
        idx.swap(i, j);
    }
    idx.truncate(k);
    idx
}

/// Draws `k` of `0..m` without replacement (partial Fisher-Yates). For few draws the shuffle
/// keeps only the places it moved, at most k of them, so nothing of size m is built; the
/// draws are the same either way.
pub fn sample(m: usize, k: usize, rng: &mut Stream) -> Sampled {
    if k > SMALL {
        return Sampled::Large(sample_by_shuffle(m, k, rng));
    }
    // (place, value) of the places past i that a swap has moved.
    let mut moved = [(0usize, 0usize); SMALL];
    let mut n = 0;
    let mut out = [0usize; SMALL];
    for i in 0..k {
        let j = i + rng.below(m - i);
        let at =
            |p: usize, moved: &[(usize, usize)]| moved.iter().find(|e| e.0 == p).map_or(p, |e| e.1);
        let (vi, vj) = (at(i, &moved[..n]), at(j, &moved[..n]));
        out[i] = vj;
        // Place i is never read again; place j now holds i's value.
        match moved[..n].iter_mut().find(|e| e.0 == j) {
            Some(e) => e.1 = vi,
            None => {
                moved[n] = (j, vi);
                n += 1;
            }
        }
    }
    Sampled::Small(out, k)
}

/// Best response in the virtual game to the sampled profiles, ties uniformly at random; also
/// whether no sample could be completed into D (the uninformed case).
fn best_response(d: &Decision, sampled: &[usize], rng: &mut Stream) -> (usize, bool) {
    const ON_STACK: usize = 16;
    let (mut stack, mut heap) = ([0usize; ON_STACK], Vec::new());
    let score = crate::scratch::stack_or_heap(&mut stack, &mut heap, d.space.own, 0);
    for &s in sampled {
        let u = d.plays[s].0;
        for (a, sc) in score.iter_mut().enumerate() {
            *sc += d.in_d[d.space.with_part(u, d.agent, a) as usize] as usize;
        }
    }
    let top = *score.iter().max().unwrap();
    if top == 0 && d.uninformed == Uninformed::OwnPartOfD {
        let size = d.in_d.iter().filter(|&&x| x).count();
        if size > 0 {
            let r = rng.below(size);
            let u = (0..d.in_d.len()).filter(|&u| d.in_d[u]).nth(r).unwrap();
            return (d.space.part(u as u32, d.agent), true);
        }
    }
    let ties = || (0..d.space.own).filter(|&a| score[a] == top);
    let r = rng.below(ties().count());
    (
        ties().nth(r).expect("the draw is below the count"),
        top == 0,
    )
}

/// Which branch of BAP chose an action (for `caql trace`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Branch {
    /// D holds one joint action: its part, with no play drawn (see `sole`).
    Sole,
    /// Fewer than m plays to sample from: a uniform own action.
    FewPlays,
    /// The bias: the samples agree on the others' profile and it fits D, so the agent keeps
    /// its part of the most recent sampled play in D.
    Recent,
    /// Best response to the samples in the virtual game.
    BestResponse,
    /// Best response with no sample completable into D (see `Uninformed`).
    Uninformed,
    /// D a product set, under `Product::OwnPartOfD`: an own part of a drawn member of D.
    Product,
}

impl Branch {
    pub fn name(self) -> &'static str {
        match self {
            Branch::Sole => "sole",
            Branch::FewPlays => "few-plays",
            Branch::Recent => "recent",
            Branch::BestResponse => "best-response",
            Branch::Uninformed => "uninformed",
            Branch::Product => "product",
        }
    }
}

/// Whether BAP reads the plays when D holds `members` joint actions. With one member and the
/// uninformed case playing a part of D, every branch gives the agent its part of that member
/// (the bias and the best response score only it; the uninformed case draws it), so no play
/// need be drawn or even found. With `Uninformed::Any` the uninformed case may play anything.
pub fn needs_plays(members: usize, uninformed: Uninformed) -> bool {
    !(members == 1 && uninformed == Uninformed::OwnPartOfD)
}

/// Whether CAQL plays D by `Product::OwnPartOfD`, without the plays: D of more than one member
/// (one member keeps `sole`) and a product set.
pub fn by_product(space: &JointSpace, in_d: &[bool], product: Product) -> bool {
    product == Product::OwnPartOfD && in_d.iter().filter(|&&d| d).count() > 1 && space.product(in_d)
}

/// D's one member, where BAP plays it without the plays (`needs_plays`).
pub fn sole(in_d: &[bool], uninformed: Uninformed) -> Option<u32> {
    let members = in_d.iter().filter(|&&d| d).count();
    if needs_plays(members, uninformed) {
        return None;
    }
    in_d.iter().position(|&d| d).map(|u| u as u32)
}

/// BAP: the agent's own action.
pub fn bap(d: &Decision, rng: &mut Stream) -> usize {
    bap_branch(d, rng).0
}

/// BAP: the agent's own action and the branch that chose it.
pub fn bap_branch(d: &Decision, rng: &mut Stream) -> (usize, Branch) {
    if let Some(u) = sole(d.in_d, d.uninformed) {
        return (d.space.part(u, d.agent), Branch::Sole);
    }
    if d.plays.len() < d.m {
        return (rng.below(d.space.own), Branch::FewPlays);
    }
    let sampled = sample(d.m, d.k, rng);
    let first = d.space.others(d.plays[sampled[0]].0, d.agent);
    let same_others = sampled
        .iter()
        .all(|&s| d.space.others(d.plays[s].0, d.agent) == first);
    // The joint actions whose others' profile is `first` are its completions by an own part.
    let fits_d = same_others
        && (0..d.space.own).any(|a| d.in_d[d.space.with_part(first, d.agent, a) as usize]);
    let recent_in_d = sampled
        .iter()
        .filter(|&&s| d.in_d[d.plays[s].0 as usize])
        .max_by_key(|&&s| d.plays[s].1);
    match recent_in_d {
        Some(&s) if fits_d => (d.space.part(d.plays[s].0, d.agent), Branch::Recent),
        _ => match best_response(d, &sampled, rng) {
            (a, false) => (a, Branch::BestResponse),
            (a, true) => (a, Branch::Uninformed),
        },
    }
}

/// Adaptive play without the bias: always the best response to the samples.
pub fn adaptive_play(d: &Decision, rng: &mut Stream) -> usize {
    if d.plays.len() < d.m {
        return rng.below(d.space.own);
    }
    let sampled = sample(d.m, d.k, rng);
    best_response(d, &sampled, rng).0
}
