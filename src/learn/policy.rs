//! Turning one environment's Q-values into a joint action: the virtual game D_t, Boltzmann
//! exploration, ABAP (CAQL) and the baselines' rules. Every agent draws from its own stream.

use crate::abap::bap::{self, Decision, JointSpace};
use crate::config::Method;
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
}

/// Boltzmann over `Q_i(a_i) = max_{a_-i} Q(a_i, a_-i)` at temperature `tau`.
fn boltzmann(s: &Shared, agent: usize, tau: f64, rng: &mut Stream) -> usize {
    let mut qi = vec![f64::NEG_INFINITY; s.space.own];
    for (u, &v) in s.q.iter().enumerate() {
        let a = s.space.part(u as u32, agent);
        qi[a] = qi[a].max(v as f64);
    }
    let top = qi.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = qi
        .iter()
        .map(|&v| ((v - top) / tau.max(1e-12)).exp())
        .collect();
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

fn uniform_among(mask: impl Iterator<Item = bool>, rng: &mut Stream) -> u32 {
    let members: Vec<u32> = mask
        .enumerate()
        .filter(|e| e.1)
        .map(|e| e.0 as u32)
        .collect();
    members[rng.below(members.len())]
}

/// The joint action of one environment. `explore` is `(epsilon, tau)` or `None` (exploration off).
pub fn joint_action(
    method: Method,
    s: &Shared,
    in_d: &[bool],
    explore: Option<(f64, f64)>,
    agents: &mut [Stream],
) -> u32 {
    let space = s.space;
    let max = s.q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    // Central and QMDP: one controller, coordination for free.
    if matches!(method, Method::Central | Method::Qmdp) {
        if let Some((eps, tau)) = explore
            && agents[0].uniform() < eps
        {
            let mut u = 0;
            for (i, rng) in agents.iter_mut().enumerate() {
                u = space.with_part(u, i, boltzmann(s, i, tau, rng));
            }
            return u;
        }
        return uniform_among(s.q.iter().map(|&v| v == max), &mut agents[0]);
    }
    let mut u = 0u32;
    for (i, rng) in agents.iter_mut().enumerate() {
        if let Some((eps, tau)) = explore
            && rng.uniform() < eps
        {
            u = space.with_part(u, i, boltzmann(s, i, tau, rng));
            continue;
        }
        let a = match method {
            Method::Caql => bap::bap(
                &Decision {
                    space,
                    agent: i,
                    plays: s.plays,
                    m: s.m,
                    k: s.k,
                    in_d,
                    uninformed: s.uninformed,
                },
                rng,
            ),
            Method::NoCoord => space.part(uniform_among(in_d.iter().copied(), rng), i),
            _ => space.part(uniform_among(s.q.iter().map(|&v| v == max), rng), i),
        };
        u = space.with_part(u, i, a);
    }
    u
}
