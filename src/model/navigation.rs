//! The single-robot navigation model (docs/model.md, "The robot"), generated from a map.
//!
//! A robot's state is `4 * cell + heading`. The generator writes the same model as
//! Cassandra's building files (forward / turn left / turn right / declare, four absorbing
//! "done" states, 28 observation symbols), so that comparing it with a file checks our map of
//! that building; the team game uses the same moves with "stay" in place of "declare".

use super::map::{Map, Side};
use super::pomdp::{Pomdp, Values};

pub const FORWARD: usize = 0;
pub const TURN_LEFT: usize = 1;
pub const TURN_RIGHT: usize = 2;
/// The team game's fourth action (the files' "declare" is replaced by it).
pub const STAY: usize = 3;
pub const ACTION_NAMES: [&str; 4] = ["forward", "left", "right", "stay"];

/// Onboard sensor confusion, rows true wall/open/door, columns read wall/open/door.
pub const CONFUSION: [[f64; 3]; 3] = [[0.90, 0.05, 0.05], [0.03, 0.90, 0.07], [0.15, 0.15, 0.70]];
pub const ONBOARD_SYMBOLS: usize = 27;

/// At most three successor states with their probabilities.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Moves {
    pub len: u8,
    pub to: [u32; 3],
    pub p: [f64; 3],
}

impl Moves {
    fn push(&mut self, s: usize, p: f64) {
        self.to[self.len as usize] = s as u32;
        self.p[self.len as usize] = p;
        self.len += 1;
    }
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.len as usize).map(|i| (self.to[i] as usize, self.p[i]))
    }
}

/// The moves of one robot on a map under the team game's four actions.
pub fn moves(map: &Map, s: usize, action: usize) -> Moves {
    let (c, d) = (s / 4, s % 4);
    let mut m = Moves::default();
    match action {
        FORWARD => match map.next(c, d) {
            Some(n) => {
                match map.next(n, d) {
                    Some(n2) => {
                        m.push(4 * n + d, 0.88);
                        m.push(4 * n2 + d, 0.01);
                    }
                    None => m.push(4 * n + d, 0.89),
                }
                m.push(s, 0.11);
            }
            None => m.push(s, 1.0),
        },
        TURN_LEFT | TURN_RIGHT => {
            let turn = if action == TURN_LEFT { 3 } else { 1 };
            m.push(4 * c + (d + turn) % 4, 0.90);
            m.push(s, 0.05);
            m.push(4 * c + (d + 2) % 4, 0.05);
        }
        _ => m.push(s, 1.0),
    }
    m
}

/// The onboard reading symbol of the true sides of state `s`: `9 f(d+1) + 3 f(d) + f(d-1)`.
pub fn true_symbol(map: &Map, s: usize) -> [Side; 3] {
    let (c, d) = (s / 4, s % 4);
    [
        map.side(c, (d + 1) % 4),
        map.side(c, d),
        map.side(c, (d + 3) % 4),
    ]
}

/// P(onboard symbol | true sides).
pub fn onboard_likelihood(truth: [Side; 3], symbol: usize) -> f64 {
    let read = [symbol / 9, (symbol / 3) % 3, symbol % 3];
    (0..3)
        .map(|k| CONFUSION[truth[k] as usize][read[k]])
        .product()
}

/// The single-robot model exactly as the building files lay it out.
pub fn file_model(map: &Map) -> Pomdp {
    let n = map.cells;
    let s_count = 4 * n + 4;
    let sink = 4 * n + 3;
    let no = ONBOARD_SYMBOLS + 1;
    let mut t = vec![0.0; 4 * s_count * s_count];
    let mut o = vec![0.0; 4 * s_count * no];
    for a in 0..4 {
        for s in 0..s_count {
            let row = &mut t[(a * s_count + s) * s_count..(a * s_count + s + 1) * s_count];
            if s >= 4 * n {
                row[s] = 1.0;
            } else if a == 3 {
                if map.declare == Some(s / 4) {
                    row[sink] = 1.0
                } else {
                    row[s] = 1.0
                }
            } else {
                for (to, p) in moves(map, s, a).iter() {
                    row[to] += p;
                }
            }
            let truth = if s >= 4 * n {
                [Side::Wall; 3]
            } else {
                true_symbol(map, s)
            };
            for sym in 0..ONBOARD_SYMBOLS {
                o[(a * s_count + s) * no + sym] = onboard_likelihood(truth, sym);
            }
        }
    }
    Pomdp {
        discount: 0.99,
        values: Values::Reward,
        state_names: (0..s_count).map(|i| i.to_string()).collect(),
        action_names: (0..4).map(|i| i.to_string()).collect(),
        obs_names: (0..no).map(|i| i.to_string()).collect(),
        start: vec![1.0 / s_count as f64; s_count],
        t,
        o,
        rewards: Vec::new(),
    }
}

/// The largest absolute differences (T, O) between two models of the same shape.
pub fn max_difference(a: &Pomdp, b: &Pomdp) -> Option<(f64, f64)> {
    if a.states() != b.states()
        || a.actions() != b.actions()
        || a.observations() != b.observations()
    {
        return None;
    }
    let diff = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max)
    };
    Some((diff(&a.t, &b.t), diff(&a.o, &b.o)))
}
