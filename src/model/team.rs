//! The team Markov game (docs/model.md, "The team"): N robots on one map.
//!
//! Joint states are indexed as a product, `x = sum_i s_i * S^i` with `S = 4 * cells` (robot 0
//! is the least significant digit), so decoding is arithmetic; tuples with two robots in one
//! cell exist as indices but are never reached and always carry zero belief. Joint actions
//! are indexed the same way with base 4.

use super::map::Map;
use super::navigation::{self, Moves};
use crate::error::{Error, Result};
use crate::rng::Stream;

pub const MAX_ROBOTS: usize = 4;
pub const GOAL_REWARD: f64 = 20.0;
pub const COLLISION_REWARD: f64 = -10.0;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensingKind {
    Camera,
    Onboard,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sensing {
    /// A central camera reports each robot's cell (right with `p_cell`, else a uniform
    /// neighbour) and heading (right with `p_dir`, else one turn off either way).
    Camera { p_cell: f64, p_dir: f64 },
    /// Each robot's own three side readings (docs/model.md, "The robot").
    Onboard,
}

/// Robot states as a small fixed array (the first `n` entries are used).
pub type Tuple = [usize; MAX_ROBOTS];

/// Calls `f(k)` for every choice of one entry per robot, `k[i] < lens[i]`, robot 0 varying
/// fastest; nothing when a list is empty.
pub fn for_each_choice(lens: &[usize], mut f: impl FnMut(&Tuple)) {
    if lens.contains(&0) {
        return;
    }
    let mut k = [0usize; MAX_ROBOTS];
    loop {
        f(&k);
        let mut i = 0;
        loop {
            if i == lens.len() {
                return;
            }
            k[i] += 1;
            if k[i] < lens[i] {
                break;
            }
            k[i] = 0;
            i += 1;
        }
    }
}

#[derive(Debug, Clone)]
pub struct TeamGame {
    pub map: Map,
    pub robots: usize,
    /// Single-robot states, `4 * cells`.
    pub s1: usize,
    /// Joint-state indices, `s1^robots` (valid ones: cells pairwise distinct).
    pub joint_states: usize,
    pub joint_actions: usize,
    pub sensing: Sensing,
    pub gamma: f64,
    /// `moves[s * 4 + a]`
    moves: Vec<Moves>,
    /// Bit set of cells each single-robot move can end in, as a sorted short list.
    support: Vec<[u32; 3]>,
    neighbours: Vec<Vec<u32>>,
    pub start: Tuple,
    pub goal_cells: Tuple,
}

/// Bytes one environment's dense f32 belief takes.
pub fn belief_bytes(joint_states: usize) -> u128 {
    joint_states as u128 * 4
}

impl TeamGame {
    /// Builds the game, refusing (before allocating anything sized by the joint space) one whose
    /// parameter table, its visit counts and a belief would pass `memory_limit` bytes.
    pub fn new(
        map: Map,
        robots: usize,
        sensing: Sensing,
        gamma: f64,
        memory_limit: u128,
    ) -> Result<TeamGame> {
        let origin = format!("map '{}'", map.name);
        if robots == 0 || robots > MAX_ROBOTS {
            return Err(Error::invalid(
                origin,
                format!("robots must be 1..={MAX_ROBOTS}, not {robots}"),
            ));
        }
        if robots > map.robots.len() {
            return Err(Error::invalid(
                "game.robots",
                format!(
                    "{robots} robots asked for, but map '{}' defines {} ('robot' lines)",
                    map.name,
                    map.robots.len()
                ),
            ));
        }
        if !(0.0..1.0).contains(&gamma) {
            return Err(Error::invalid(
                "gamma",
                format!("gamma must be in [0, 1), not {gamma}"),
            ));
        }
        if let Sensing::Camera { p_cell, p_dir } = sensing {
            for (k, v) in [("p_cell", p_cell), ("p_dir", p_dir)] {
                if !(v > 0.0 && v <= 1.0) {
                    return Err(Error::invalid(k, format!("{k} must be in (0, 1], not {v}")));
                }
            }
        }
        let s1 = 4 * map.cells;
        let joint_states = (s1 as u128).pow(robots as u32);
        let joint_actions = 4usize.pow(robots as u32);
        let need = 2 * joint_states * joint_actions as u128 * 4
            + belief_bytes(joint_states.min(usize::MAX as u128) as usize);
        if need > memory_limit {
            return Err(Error::TooLarge {
                what: format!(
                    "{robots} robots on map '{}' ({joint_states} joint states x {joint_actions} joint actions)",
                    map.name
                ),
                need,
                limit: memory_limit,
            });
        }
        let joint_states = joint_states as usize;
        let moves: Vec<Moves> = (0..s1 * 4)
            .map(|k| navigation::moves(&map, k / 4, k % 4))
            .collect();
        let support = moves
            .iter()
            .map(|m| {
                let mut c = [u32::MAX; 3];
                for (i, (to, _)) in m.iter().enumerate() {
                    c[i] = (to / 4) as u32;
                }
                c
            })
            .collect();
        let neighbours = (0..map.cells)
            .map(|c| map.neighbours(c).into_iter().map(|n| n as u32).collect())
            .collect();
        let mut start = [0; MAX_ROBOTS];
        let mut goal_cells = [0; MAX_ROBOTS];
        for i in 0..robots {
            start[i] = 4 * map.robots[i].start + map.robots[i].heading;
            goal_cells[i] = map.robots[i].goal;
        }
        Ok(TeamGame {
            map,
            robots,
            s1,
            joint_states,
            joint_actions,
            sensing,
            gamma,
            moves,
            support,
            neighbours,
            start,
            goal_cells,
        })
    }

    pub fn decode(&self, mut x: usize) -> Tuple {
        let mut t = [0; MAX_ROBOTS];
        for s in t.iter_mut().take(self.robots) {
            *s = x % self.s1;
            x /= self.s1;
        }
        t
    }

    pub fn encode(&self, t: &Tuple) -> usize {
        (0..self.robots).rev().fold(0, |x, i| x * self.s1 + t[i])
    }

    pub fn action_of(&self, u: usize, robot: usize) -> usize {
        (u >> (2 * robot)) & 3
    }

    pub fn start_state(&self) -> usize {
        self.encode(&self.start)
    }

    /// Cells pairwise distinct.
    pub fn valid(&self, t: &Tuple) -> bool {
        (0..self.robots).all(|i| (0..i).all(|j| t[i] / 4 != t[j] / 4))
    }

    pub fn is_goal(&self, t: &Tuple) -> bool {
        (0..self.robots).all(|i| t[i] / 4 == self.goal_cells[i])
    }

    pub fn robot_moves(&self, s: usize, a: usize) -> &Moves {
        &self.moves[s * 4 + a]
    }

    /// The cells a single-robot move can end in (staying included), `u32::MAX`-padded.
    pub fn robot_support(&self, s: usize, a: usize) -> &[u32; 3] {
        &self.support[s * 4 + a]
    }

    /// The paper's rule: two robots' sets of possible end cells (staying included) intersect.
    pub fn collides(&self, t: &Tuple, u: usize) -> bool {
        for i in 0..self.robots {
            let si = &self.support[t[i] * 4 + self.action_of(u, i)];
            for j in 0..i {
                let sj = &self.support[t[j] * 4 + self.action_of(u, j)];
                if si.iter().any(|&c| c != u32::MAX && sj.contains(&c)) {
                    return true;
                }
            }
        }
        false
    }

    /// Calls `f(y, p)` for every successor of `x` under `u` (a collision maps `x` to itself).
    pub fn for_each_successor(&self, x: usize, u: usize, mut f: impl FnMut(usize, f64)) {
        if self.collides(&self.decode(x), u) {
            f(x, 1.0);
            return;
        }
        self.for_each_independent_move(x, u, f);
    }

    /// Calls `f(y, p)` for every successor of `x` under `u` as if the robots could pass through
    /// each other (no collision rule; `y` may put two robots in one cell).
    pub fn for_each_independent_move(&self, x: usize, u: usize, mut f: impl FnMut(usize, f64)) {
        let t = self.decode(x);
        if self.robots == 2 {
            // The same terms in the same order as the general loop below (robot 0 fastest,
            // `p` from 1.0), written out because value iteration spends its time here.
            let m0 = self.robot_moves(t[0], self.action_of(u, 0));
            let m1 = self.robot_moves(t[1], self.action_of(u, 1));
            for j in 0..m1.len as usize {
                for i in 0..m0.len as usize {
                    let y = m0.to[i] as usize + m1.to[j] as usize * self.s1;
                    f(y, 1.0 * m0.p[i] * m1.p[j]);
                }
            }
            return;
        }
        // Fixed arrays: value iteration calls this for every joint state and action, thousands
        // of times over, and two heap vectors a call were a fifth of its time.
        let mut ms = [&self.moves[0]; MAX_ROBOTS];
        let mut lens = [0usize; MAX_ROBOTS];
        for i in 0..self.robots {
            ms[i] = self.robot_moves(t[i], self.action_of(u, i));
            lens[i] = ms[i].len as usize;
        }
        for_each_choice(&lens[..self.robots], |idx| {
            let (mut y, mut p, mut place) = (0, 1.0, 1);
            for i in 0..self.robots {
                y += ms[i].to[idx[i]] as usize * place;
                p *= ms[i].p[idx[i]];
                place *= self.s1;
            }
            f(y, p);
        });
    }

    /// Samples one transition: `(next joint state, reward, collided, reached the goal)`.
    pub fn step(&self, x: usize, u: usize, rng: &mut Stream) -> (usize, f64, bool, bool) {
        let t = self.decode(x);
        if self.collides(&t, u) {
            return (x, COLLISION_REWARD, true, false);
        }
        let mut next = [0; MAX_ROBOTS];
        for i in 0..self.robots {
            let m = self.robot_moves(t[i], self.action_of(u, i));
            let r = rng.uniform();
            let mut acc = 0.0;
            next[i] = m.to[m.len as usize - 1] as usize;
            for (to, p) in m.iter() {
                acc += p;
                if r < acc {
                    next[i] = to;
                    break;
                }
            }
        }
        let goal = self.is_goal(&next);
        (
            self.encode(&next),
            if goal { GOAL_REWARD } else { 0.0 },
            false,
            goal,
        )
    }

    /// Number of symbols one robot's reading takes.
    pub fn obs_symbols(&self) -> usize {
        match self.sensing {
            Sensing::Camera { .. } => self.s1,
            Sensing::Onboard => navigation::ONBOARD_SYMBOLS,
        }
    }

    /// Draws one robot's reading in state `s`.
    pub fn observe_robot(&self, s: usize, rng: &mut Stream) -> usize {
        match self.sensing {
            Sensing::Camera { p_cell, p_dir } => {
                let (c, d) = (s / 4, s % 4);
                let nb = &self.neighbours[c];
                let oc = if rng.uniform() < p_cell || nb.is_empty() {
                    c
                } else {
                    nb[rng.below(nb.len())] as usize
                };
                let od = if rng.uniform() < p_dir {
                    d
                } else if rng.uniform() < 0.5 {
                    (d + 3) % 4
                } else {
                    (d + 1) % 4
                };
                4 * oc + od
            }
            Sensing::Onboard => {
                let truth = navigation::true_symbol(&self.map, s);
                let mut sym = 0;
                for (k, place) in [9, 3, 1].into_iter().enumerate() {
                    let row = &navigation::CONFUSION[truth[k] as usize];
                    let r = rng.uniform();
                    let read = if r < row[0] {
                        0
                    } else if r < row[0] + row[1] {
                        1
                    } else {
                        2
                    };
                    sym += place * read;
                }
                sym
            }
        }
    }

    /// P(reading `z` | robot state `s`).
    pub fn robot_likelihood(&self, s: usize, z: usize) -> f64 {
        match self.sensing {
            Sensing::Camera { p_cell, p_dir } => {
                let (c, d, zc, zd) = (s / 4, s % 4, z / 4, z % 4);
                let nb = &self.neighbours[c];
                let pc = if zc == c {
                    if nb.is_empty() { 1.0 } else { p_cell }
                } else if nb.contains(&(zc as u32)) {
                    (1.0 - p_cell) / nb.len() as f64
                } else {
                    0.0
                };
                let pd = if zd == d {
                    p_dir
                } else if zd == (d + 1) % 4 || zd == (d + 3) % 4 {
                    (1.0 - p_dir) / 2.0
                } else {
                    0.0
                };
                pc * pd
            }
            Sensing::Onboard => {
                navigation::onboard_likelihood(navigation::true_symbol(&self.map, s), z)
            }
        }
    }

    /// Robot states that can produce reading `z` (a superset is fine; the likelihood decides),
    /// into a buffer the caller keeps: the filter asks per robot, environment and step.
    pub fn robot_states_into(&self, z: usize, v: &mut Vec<usize>) {
        v.clear();
        match self.sensing {
            Sensing::Camera { .. } => {
                let zc = z / 4;
                let cells =
                    std::iter::once(zc).chain(self.neighbours[zc].iter().map(|&n| n as usize));
                v.extend(
                    cells
                        .flat_map(|c| (0..4).map(move |d| 4 * c + d))
                        .filter(|&s| self.robot_likelihood(s, z) > 0.0),
                );
                v.sort_unstable();
            }
            Sensing::Onboard => v.extend(0..self.s1),
        }
    }

    /// P(joint observation | joint state).
    pub fn likelihood(&self, t: &Tuple, z: &[u32]) -> f64 {
        (0..self.robots)
            .map(|i| self.robot_likelihood(t[i], z[i] as usize))
            .product()
    }

    /// The initial belief's unnormalised weight of `t`: 1 on valid tuples with every robot outside its goal cell.
    pub fn initial_weight(&self, t: &Tuple) -> bool {
        self.valid(t) && (0..self.robots).all(|i| t[i] / 4 != self.goal_cells[i])
    }

    /// Number of joint states with initial weight.
    pub fn initial_support(&self) -> usize {
        (0..self.joint_states)
            .filter(|&x| self.initial_weight(&self.decode(x)))
            .count()
    }

    pub fn valid_joint_states(&self) -> usize {
        (0..self.robots)
            .map(|i| 4 * (self.map.cells - i.min(self.map.cells)))
            .product()
    }
}
