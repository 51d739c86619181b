//! Turning one environment's Q-values into a joint action: the virtual game D_t, Boltzmann
//! exploration, ABAP (CAQL) and the baselines' rules. Every agent draws from its own stream.

use crate::abap::bap::{self, Branch, Decision, JointSpace};
use crate::config::{Rule, Team};
use crate::rng::Stream;

/// What an environment's agents share at one decision.
pub struct Shared<'a> {
    pub space: JointSpace,
    pub q: &'a [f32],
    pub delta: f64,
    /// The nearest plays (joint action, time), for ABAP.
    pub plays: &'a [(u32, u64)],
    pub m: usize,
    pub k: usize,
    pub uninformed: bap::Uninformed,
    pub product: bap::Product,
}

/// Boltzmann over `Q_i(a_i) = max_{a_-i} Q(a_i, a_-i)` at temperature `tau`.
fn boltzmann(s: &Shared, agent: usize, tau: f64, rng: &mut Stream) -> usize {
    // On the stack for the usual few own actions: exploring robots draw this every step.
    const ON_STACK: usize = 16;
    let (mut stack, mut heap) = ([f64::NEG_INFINITY; ON_STACK], Vec::new());
    let w = crate::scratch::stack_or_heap(&mut stack, &mut heap, s.space.own, f64::NEG_INFINITY);
    for (u, &v) in s.q.iter().enumerate() {
        let a = s.space.part(u as u32, agent);
        w[a] = w[a].max(v as f64);
    }
    let top = w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    for x in w.iter_mut() {
        *x = ((*x - top) / tau.max(1e-12)).exp();
    }
    let total: f64 = w.iter().sum();
    let mut r = rng.uniform() * total;
    for (a, &x) in w.iter().enumerate() {
        if r < x {
            return a;
        }
        r -= x;
    }
    s.space.own - 1
}

fn uniform_among(mask: impl Iterator<Item = bool> + Clone, rng: &mut Stream) -> u32 {
    // Counted, then walked to the drawn one: no list of members per decision.
    let r = rng.below(mask.clone().filter(|&m| m).count());
    mask.enumerate()
        .filter(|e| e.1)
        .nth(r)
        .map(|e| e.0 as u32)
        .expect("the draw is below the count")
}

/// Its own part of the lowest-numbered member of D (`fixed`); `None` if D is empty.
pub fn fixed_part(space: JointSpace, agent: usize, in_d: &[bool]) -> Option<usize> {
    in_d.iter()
        .position(|&d| d)
        .map(|u| space.part(u as u32, agent))
}

/// Its own part of its favourite member of D (`stubborn`): the highest Q, ties to the
/// highest-numbered member. `None` if D is empty.
pub fn stubborn_part(space: JointSpace, agent: usize, q: &[f32], in_d: &[bool]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for u in (0..in_d.len()).filter(|&u| in_d[u]) {
        if best.is_none_or(|b| q[u] >= q[b]) {
            best = Some(u);
        }
    }
    best.map(|u| space.part(u as u32, agent))
}

/// Why a robot took its action (for `caql trace`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Why {
    /// Its rule's own choice (every rule but CAQL).
    #[default]
    Rule,
    /// Exploration while learning.
    Explore,
    /// One controller chose the joint action (Central, QMDP).
    Joint,
    /// One of ABAP's branches.
    Bap(Branch),
}

impl Why {
    pub fn name(self) -> &'static str {
        match self {
            Why::Rule => "rule",
            Why::Explore => "explore",
            Why::Joint => "joint",
            Why::Bap(b) => b.name(),
        }
    }
}

/// Robot `agent`'s own action under `rule`, exploration aside.
fn own_action(
    rule: Rule,
    s: &Shared,
    agent: usize,
    in_d: &[bool],
    rng: &mut Stream,
) -> (usize, Why) {
    let space = s.space;
    let greedy = |rng: &mut Stream| {
        let max = s.q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        space.part(uniform_among(s.q.iter().map(|&v| v == max), rng), agent)
    };
    let a = match rule {
        Rule::Caql => {
            if bap::by_product(&space, in_d, s.product) {
                let u = uniform_among(in_d.iter().copied(), rng);
                return (space.part(u, agent), Why::Bap(Branch::Product));
            }
            let (a, b) = bap::bap_branch(
                &Decision {
                    space,
                    agent,
                    plays: s.plays,
                    m: s.m,
                    k: s.k,
                    in_d,
                    uninformed: s.uninformed,
                },
                rng,
            );
            return (a, Why::Bap(b));
        }
        Rule::NoCoord => space.part(uniform_among(in_d.iter().copied(), rng), agent),
        Rule::Greedy => greedy(rng),
        // D_t always holds a maximiser of Q; the fallback only guards an empty mask.
        Rule::Fixed => fixed_part(space, agent, in_d).unwrap_or_else(|| greedy(rng)),
        Rule::Stubborn => stubborn_part(space, agent, s.q, in_d).unwrap_or_else(|| greedy(rng)),
        Rule::Random => rng.below(space.own),
    };
    (a, Why::Rule)
}

/// The joint action of one environment. `explore` is `(epsilon, tau)` or `None` (exploration
/// off); `why[i]` receives why robot i acted. Exploration belongs to learning, not to a rule: while learning, every robot but a
/// `random` one explores, so that the joint actions a scripted teammate never picks get tried.
pub fn joint_action(
    team: &Team,
    s: &Shared,
    in_d: &[bool],
    explore: Option<(f64, f64)>,
    agents: &mut [Stream],
    why: &mut [Why],
) -> u32 {
    let space = s.space;
    // Central and QMDP: one controller, coordination for free.
    if team.joint() {
        let max = s.q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if let Some((eps, tau)) = explore
            && agents[0].uniform() < eps
        {
            let mut u = 0;
            for (i, rng) in agents.iter_mut().enumerate() {
                u = space.with_part(u, i, boltzmann(s, i, tau, rng));
                why[i] = Why::Explore;
            }
            return u;
        }
        why.iter_mut().for_each(|w| *w = Why::Joint);
        return uniform_among(s.q.iter().map(|&v| v == max), &mut agents[0]);
    }
    let mut u = 0u32;
    for (i, rng) in agents.iter_mut().enumerate() {
        let rule = team
            .rule(i)
            .expect("a decentralised team has a rule per robot");
        if let Some((eps, tau)) = explore
            && rule != Rule::Random
            && rng.uniform() < eps
        {
            u = space.with_part(u, i, boltzmann(s, i, tau, rng));
            why[i] = Why::Explore;
            continue;
        }
        let (a, w) = own_action(rule, s, i, in_d, rng);
        u = space.with_part(u, i, a);
        why[i] = w;
    }
    u
}
