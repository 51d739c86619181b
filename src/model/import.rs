//! Reading a building back out of a navigation model file of Cassandra's family.
//!
//! The forward action's most likely successor gives each cell's exits, the most likely onboard
//! reading gives each side's type, and the declare action gives the goal cell. The result is a
//! caql map; `navigation::file_model` of that map regenerates the file when it is of the family.

use super::map::{DIRS, Link, Map, Robot, Side};
use super::navigation::ONBOARD_SYMBOLS;
use super::pomdp::Pomdp;

/// Why a model file is not a navigation model of this family.
pub fn import(p: &Pomdp) -> Result<Map, String> {
    let s_count = p.states();
    if p.actions() != 4
        || p.observations() != ONBOARD_SYMBOLS + 1
        || !s_count.is_multiple_of(4)
        || s_count < 12
    {
        return Err(format!(
            "not a navigation model of this family: it has {} states, {} actions and {} observations (expected 4*cells+4 states, 4 actions, 28 observations)",
            s_count,
            p.actions(),
            p.observations()
        ));
    }
    let n = s_count / 4 - 1;
    let mut exit: Vec<[Option<usize>; 4]> = vec![[None; 4]; n];
    let mut side: Vec<[Option<Side>; 4]> = vec![[None; 4]; n];
    for c in 0..n {
        for d in 0..4 {
            let s = 4 * c + d;
            let (best, pbest) = (0..s_count)
                .filter(|&x| x != s)
                .map(|x| (x, p.trans(0, s, x)))
                .fold((s, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc });
            if pbest >= 0.5 {
                if best >= 4 * n || best % 4 != d {
                    return Err(format!(
                        "not a navigation model of this family: forward from state {s} leads to state {best}, not to a cell with the same heading"
                    ));
                }
                exit[c][d] = Some(best / 4);
            }
            let (sym, _) = (0..ONBOARD_SYMBOLS)
                .map(|o| (o, p.obs(0, s, o)))
                .fold((0, -1.0), |acc, x| if x.1 > acc.1 { x } else { acc });
            let read = [sym / 9, (sym / 3) % 3, sym % 3];
            for (k, dd) in [(d + 1) % 4, d, (d + 3) % 4].into_iter().enumerate() {
                let t = [Side::Wall, Side::Open, Side::Door][read[k]];
                if side[c][dd].is_some_and(|old| old != t) {
                    return Err(format!(
                        "not a navigation model of this family: cell {c} side {} reads as two different types",
                        DIRS[dd]
                    ));
                }
                side[c][dd] = Some(t);
            }
        }
    }
    let mut links = Vec::new();
    for c in 0..n {
        for d in 0..4 {
            let kind = side[c][d].unwrap_or(Side::Wall);
            let Some(b) = exit[c][d] else {
                if kind != Side::Wall {
                    return Err(format!(
                        "not a navigation model of this family: cell {c} side {} reads as a link but forward does not move",
                        DIRS[d]
                    ));
                }
                continue;
            };
            if kind == Side::Wall {
                return Err(format!(
                    "not a navigation model of this family: cell {c} side {} reads as a wall but forward moves to cell {b}",
                    DIRS[d]
                ));
            }
            let back: Vec<usize> = (0..4).filter(|&db| exit[b][db] == Some(c)).collect();
            let db = if back.contains(&((d + 2) % 4)) {
                (d + 2) % 4
            } else if let Some(&x) = back.first() {
                x
            } else {
                return Err(format!(
                    "not a navigation model of this family: cell {c} leads to cell {b}, but no side of cell {b} leads back"
                ));
            };
            if side[b][db] != Some(kind) {
                return Err(format!(
                    "not a navigation model of this family: the link between cells {c} and {b} has a different type at each end"
                ));
            }
            if (b, db) > (c, d) {
                links.push(Link {
                    a: c,
                    da: d,
                    b,
                    db,
                    kind,
                });
            }
        }
    }
    let declare: Vec<usize> = (0..n)
        .filter(|&c| (0..4).any(|d| p.trans(3, 4 * c + d, 4 * n + 3) > 0.5))
        .collect();
    let goal = declare.first().copied();
    let start = p
        .start
        .iter()
        .position(|&x| x > 0.999)
        .filter(|&s| s < 4 * n);
    let robots = default_robots(n, &exit, start, goal);
    let mut map = Map::new(String::new(), n, links, robots, goal, vec![None; n])?;
    let layout = map.layout();
    map.at = layout.into_iter().map(Some).collect();
    Ok(map)
}

/// Robot 0 goes from the file's start to its goal; robot 1 the other way round (edit as needed).
fn default_robots(
    n: usize,
    exit: &[[Option<usize>; 4]],
    start: Option<usize>,
    goal: Option<usize>,
) -> Vec<Robot> {
    let heading = |c: usize| (0..4).find(|&d| exit[c][d].is_some()).unwrap_or(0);
    let goal = goal.unwrap_or(n - 1);
    let start_cell = start
        .map(|s| s / 4)
        .filter(|&c| c != goal)
        .unwrap_or(if goal == 0 { n - 1 } else { 0 });
    let h0 = start.map_or(heading(start_cell), |s| s % 4);
    vec![
        Robot {
            start: start_cell,
            heading: h0,
            goal,
        },
        Robot {
            start: goal,
            heading: heading(goal),
            goal: start_cell,
        },
    ]
}
