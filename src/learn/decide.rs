//! Each environment's joint action in one step: its rules over its Q-row, D_t and nearest
//! plays, and the in-turn order of the environments that share a key (docs/model.md,
//! "Environments that share a key in one step").

use super::policy::{self, Shared, Why};
use crate::abap::bap::JointSpace;
use crate::config::{Config, Team};
use crate::model::team::MAX_ROBOTS;
use crate::rng::Stream;
use rayon::prelude::*;

/// One environment of `choose_in_turn`: its index, its agents' streams, and where its plays go.
type Seat<'a> = (u32, &'a mut Vec<Stream>, &'a mut Vec<(u32, u64)>);
/// One decision of `choose_in_turn`: environment, joint action, whether in D, why.
pub(super) type Turn = (u32, u32, bool, [Why; MAX_ROBOTS]);

/// What every environment's decision in one step reads: its Q-row, its D_t, the rules.
pub(super) struct Decider<'a> {
    pub(super) cfg: &'a Config,
    pub(super) team: &'a Team,
    pub(super) space: JointSpace,
    pub(super) q: &'a [f32],
    pub(super) mask: &'a [u32],
    pub(super) delta: f64,
    pub(super) explore: Option<(f64, f64)>,
}

impl Decider<'_> {
    /// Environment `e`'s joint action from `plays`, whether it is in D_t, and why each robot
    /// chose its part; `in_d` is the caller's work space.
    pub(super) fn decide(
        &self,
        e: usize,
        plays: &[(u32, u64)],
        in_d: &mut [bool],
        rng: &mut [Stream],
    ) -> (u32, bool, [Why; MAX_ROBOTS]) {
        let na = in_d.len();
        let words = crate::backend::mask_words(na);
        let m = &self.mask[e * words..(e + 1) * words];
        crate::backend::unpack_mask(m, in_d);
        let shared = Shared {
            space: self.space,
            q: &self.q[e * na..(e + 1) * na],
            delta: self.delta,
            plays,
            m: self.cfg.abap.m,
            k: self.cfg.abap.k,
            uninformed: self.cfg.abap.uninformed,
            product: self.cfg.abap.product,
        };
        let mut why = [Why::default(); MAX_ROBOTS];
        let u = policy::joint_action(self.team, &shared, in_d, self.explore, rng, &mut why);
        (u, in_d[u as usize], why)
    }
}

/// The rules' joint actions with `abap.same_key = "in-turn"`: the environments that asked
/// with one key decide one after another in environment order, each seeing the plays of
/// those before it (distance 0, this step's time: nearer and newer than any in the
/// history) ahead of the history's answer, as if each play had entered the history at
/// once. Distinct keys still run in parallel.
pub(super) fn choose_in_turn(
    decider: &Decider,
    agent_rng: &mut [Vec<Stream>],
    near: &mut [Vec<(u32, u64)>],
    query_of: &[u32],
    answers: &[Vec<(u32, u64)>],
    t: u64,
    done: &[bool],
) -> Vec<Turn> {
    let m = decider.cfg.abap.m;
    let na = decider.space.size();
    let mut runs: Vec<(u32, u32)> = (0..done.len())
        .filter(|&e| !done[e])
        .map(|e| (query_of[e], e as u32))
        .collect();
    runs.sort_unstable();
    // Each environment's streams and plays, handed out once in key order.
    let mut seats: Vec<Option<Seat>> = agent_rng
        .iter_mut()
        .zip(near.iter_mut())
        .enumerate()
        .map(|(e, (rng, plays))| Some((e as u32, rng, plays)))
        .collect();
    let mut ordered: Vec<(u32, Seat)> = runs
        .iter()
        .map(|&(q, e)| {
            (
                q,
                seats[e as usize].take().expect("one seat per environment"),
            )
        })
        .collect();
    let groups: Vec<&mut [(u32, Seat)]> = ordered.chunk_by_mut(|a, b| a.0 == b.0).collect();
    // One list of turns per rayon task, not per key.
    let lists: Vec<Vec<Turn>> = groups
        .into_par_iter()
        .with_min_len(16)
        .fold(
            || (vec![false; na], Vec::new(), Vec::new()),
            |(mut in_d, mut before, mut out), group| {
                let answer = &answers[group[0].0 as usize];
                before.clear();
                for (_, (e, rng, plays)) in group.iter_mut() {
                    plays.clear();
                    let newest = before.iter().rev().map(|&u| (u, t));
                    plays.extend(newest.chain(answer.iter().copied()).take(m));
                    let (u, inside, why) = decider.decide(*e as usize, plays, &mut in_d, rng);
                    before.push(u);
                    out.push((*e, u, inside, why));
                }
                (in_d, before, out)
            },
        )
        .map(|(_, _, out)| out)
        .collect();
    lists.into_iter().flatten().collect()
}
