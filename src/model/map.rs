//! caql's own plain-text map format: a building as a graph of cells.
//!
//! ```text
//! # comment
//! map MIT                      # display name
//! cells 49                     # cells are numbered 0..cells
//! link 0 E 1 W open            # cell 0's east side leads to cell 1's west side, an open link
//! link 1 N 7 S door            # a door
//! robot start 3 N goal 12      # one line per robot, in order: start cell and heading, goal cell
//! declare 42                   # optional: the goal cell of the single-robot model file
//! at 0 4 2                     # optional: where cell 0 is drawn (column 4, row 2)
//! ```
//!
//! A side with no link is a wall. A link has one type seen from both ends. Keywords may come
//! in any order; every error names the file and line.

use crate::error::{Error, Result, Span};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub const DIRS: [char; 4] = ['N', 'E', 'S', 'W'];

/// What a robot's side sensor reads as truth: 0 wall, 1 open, 2 door.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Wall = 0,
    Open = 1,
    Door = 2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Link {
    pub a: usize,
    pub da: usize,
    pub b: usize,
    pub db: usize,
    pub kind: Side,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Robot {
    pub start: usize,
    pub heading: usize,
    pub goal: usize,
}

#[derive(Debug, Clone)]
pub struct Map {
    pub name: String,
    pub cells: usize,
    pub links: Vec<Link>,
    pub robots: Vec<Robot>,
    pub declare: Option<usize>,
    pub at: Vec<Option<(i32, i32)>>,
    /// `exits[c][d]`: the cell and the side a robot leaving `c` heading `d` enters.
    exits: Vec<[Option<(usize, Side)>; 4]>,
}

fn dir_of(w: &str) -> Option<usize> {
    match w {
        "N" | "n" => Some(0),
        "E" | "e" => Some(1),
        "S" | "s" => Some(2),
        "W" | "w" => Some(3),
        _ => None,
    }
}

/// Largest cell count a map may declare (keeps every later size estimate in range).
const MAX_CELLS: usize = 1 << 20;
/// The largest map file read: `MAX_CELLS` cells of a line each, with room to spare.
const MAX_FILE_BYTES: u64 = 256 << 20;

impl Map {
    /// Builds a map from its parts and checks it (links in range, one link per side,
    /// robots' starts and goals distinct and reachable).
    pub fn new(
        name: String,
        cells: usize,
        links: Vec<Link>,
        robots: Vec<Robot>,
        declare: Option<usize>,
        at: Vec<Option<(i32, i32)>>,
    ) -> std::result::Result<Map, String> {
        if cells == 0 || cells > MAX_CELLS {
            return Err(format!(
                "cells must be between 1 and {MAX_CELLS}, not {cells}"
            ));
        }
        let mut exits = vec![[None; 4]; cells];
        for l in &links {
            for (c, d) in [(l.a, l.da), (l.b, l.db)] {
                if c >= cells {
                    return Err(format!(
                        "link names cell {c}, but the map has cells 0..{}",
                        cells - 1
                    ));
                }
                if exits[c][d].is_some() {
                    return Err(format!("cell {c} side {} has two links", DIRS[d]));
                }
                exits[c][d] = Some((0, l.kind));
            }
            if l.a == l.b {
                return Err(format!("link joins cell {} to itself", l.a));
            }
            if l.kind == Side::Wall {
                return Err("a link must be open or door".into());
            }
            exits[l.a][l.da] = Some((l.b, l.kind));
            exits[l.b][l.db] = Some((l.a, l.kind));
        }
        let map = Map {
            name,
            cells,
            links,
            robots,
            declare,
            at,
            exits,
        };
        if let Some(g) = map.declare
            && g >= cells
        {
            return Err(format!(
                "declare cell {g} is outside the map (cells 0..{})",
                cells - 1
            ));
        }
        map.check_robots()?;
        Ok(map)
    }

    fn check_robots(&self) -> std::result::Result<(), String> {
        for (i, r) in self.robots.iter().enumerate() {
            for (what, c) in [("start", r.start), ("goal", r.goal)] {
                if c >= self.cells {
                    return Err(format!(
                        "robot {i} {what} cell {c} is outside the map (cells 0..{})",
                        self.cells - 1
                    ));
                }
            }
            if r.start == r.goal {
                return Err(format!(
                    "robot {i} start and goal are the same cell {}",
                    r.start
                ));
            }
            for (j, q) in self.robots.iter().enumerate().take(i) {
                if q.start == r.start {
                    return Err(format!(
                        "robot {i} starts in the same cell {} as robot {j}",
                        r.start
                    ));
                }
                if q.goal == r.goal {
                    return Err(format!(
                        "robot {i} has the same goal cell {} as robot {j}",
                        r.goal
                    ));
                }
            }
            if self.distances_from(r.start)[r.goal].is_none() {
                return Err(format!(
                    "robot {i} cannot reach its goal cell {} from its start cell {}",
                    r.goal, r.start
                ));
            }
        }
        Ok(())
    }

    /// The cell entered by moving forward from `c` heading `d`, if that side has a link.
    pub fn next(&self, c: usize, d: usize) -> Option<usize> {
        self.exits[c][d].map(|(n, _)| n)
    }

    /// The true type of side `d` of cell `c`.
    pub fn side(&self, c: usize, d: usize) -> Side {
        self.exits[c][d].map_or(Side::Wall, |(_, k)| k)
    }

    /// The graph neighbours of a cell, each once, in side order.
    pub fn neighbours(&self, c: usize) -> Vec<usize> {
        let mut v: Vec<usize> = Vec::with_capacity(4);
        for d in 0..4 {
            if let Some(n) = self.next(c, d)
                && !v.contains(&n)
            {
                v.push(n);
            }
        }
        v
    }

    /// Breadth-first cell distances (in links) from `c`.
    pub fn distances_from(&self, c: usize) -> Vec<Option<usize>> {
        let mut dist = vec![None; self.cells];
        let mut queue = std::collections::VecDeque::from([c]);
        dist[c] = Some(0);
        while let Some(x) = queue.pop_front() {
            for n in self.neighbours(x) {
                if dist[n].is_none() {
                    dist[n] = Some(dist[x].unwrap() + 1);
                    queue.push_back(n);
                }
            }
        }
        dist
    }

    /// One shortest path of cells from `a` to `b` (inclusive), if any.
    pub fn shortest_path(&self, a: usize, b: usize) -> Option<Vec<usize>> {
        let dist = self.distances_from(b);
        dist[a]?;
        let mut path = vec![a];
        let mut x = a;
        while x != b {
            x = self
                .neighbours(x)
                .into_iter()
                .find(|&n| dist[n].is_some_and(|d| d + 1 == dist[x].unwrap()))?;
            path.push(x);
        }
        Some(path)
    }

    pub fn read(path: &Path) -> Result<Map> {
        let text = crate::error::read_text(path, "map", MAX_FILE_BYTES)?;
        Map::parse(&text, path)
    }

    pub fn parse(text: &str, file: &Path) -> Result<Map> {
        // A byte-order mark some editors write is not part of the first keyword.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let err = |line: usize, col: usize, msg: String| Error::Parse {
            span: Span {
                file: PathBuf::from(file),
                line,
                col,
            },
            msg,
        };
        let mut name = None;
        let mut cells = None;
        let mut links = Vec::new();
        let mut robots = Vec::new();
        let mut declare = None;
        let mut at_lines = Vec::new();
        let mut last_line = 1;
        for (ln, raw) in text.lines().enumerate() {
            let ln = ln + 1;
            last_line = ln;
            let body = raw.split('#').next().unwrap_or("");
            let words: Vec<(usize, &str)> = body
                .split_whitespace()
                .map(|w| (w.as_ptr() as usize - raw.as_ptr() as usize + 1, w))
                .collect();
            let Some(&(col0, key)) = words.first() else {
                continue;
            };
            let arg = |i: usize, what: &str| -> Result<(usize, &str)> {
                words
                    .get(i)
                    .copied()
                    .ok_or_else(|| err(ln, raw.len() + 1, format!("'{key}' needs {what}")))
            };
            let num = |i: usize, what: &str| -> Result<usize> {
                let (c, w) = arg(i, what)?;
                w.parse::<usize>().map_err(|_| {
                    err(
                        ln,
                        c,
                        format!("expected {what} (a whole number), found '{w}'"),
                    )
                })
            };
            let int = |i: usize, what: &str| -> Result<i32> {
                let (c, w) = arg(i, what)?;
                w.parse::<i32>().map_err(|_| {
                    err(
                        ln,
                        c,
                        format!("expected {what} (a whole number), found '{w}'"),
                    )
                })
            };
            let dir = |i: usize| -> Result<usize> {
                let (c, w) = arg(i, "a heading N, E, S or W")?;
                dir_of(w).ok_or_else(|| {
                    err(
                        ln,
                        c,
                        format!("expected a heading N, E, S or W, found '{w}'"),
                    )
                })
            };
            let word = |i: usize, expect: &str| -> Result<()> {
                let (c, w) = arg(i, &format!("'{expect}'"))?;
                if w == expect {
                    Ok(())
                } else {
                    Err(err(ln, c, format!("expected '{expect}', found '{w}'")))
                }
            };
            let expected_len = match key {
                "map" => 2,
                "cells" | "declare" => 2,
                "link" => 6,
                "robot" => 6,
                "at" => 4,
                _ => {
                    return Err(err(
                        ln,
                        col0,
                        format!(
                            "unknown keyword '{key}' (expected map, cells, link, robot, declare or at)"
                        ),
                    ));
                }
            };
            if key == "map" {
                if words.len() < 2 {
                    return Err(err(ln, raw.len() + 1, "'map' needs a name".into()));
                }
                name = Some(words[1..].iter().map(|w| w.1).collect::<Vec<_>>().join(" "));
                continue;
            }
            if words.len() > expected_len {
                return Err(err(
                    ln,
                    words[expected_len].0,
                    format!(
                        "unexpected '{}' after a complete '{key}' line",
                        words[expected_len].1
                    ),
                ));
            }
            match key {
                "cells" => {
                    if cells.is_some() {
                        return Err(err(ln, col0, "'cells' given twice".into()));
                    }
                    let n = num(1, "the number of cells")?;
                    if n == 0 || n > MAX_CELLS {
                        return Err(err(
                            ln,
                            words[1].0,
                            format!("cells must be between 1 and {MAX_CELLS}, not {n}"),
                        ));
                    }
                    cells = Some((n, ln));
                }
                "declare" => declare = Some((num(1, "a cell")?, ln)),
                "link" => {
                    let (kc, kw) = arg(5, "a type open or door")?;
                    let kind = match kw {
                        "open" => Side::Open,
                        "door" => Side::Door,
                        _ => {
                            return Err(err(
                                ln,
                                kc,
                                format!("expected a link type open or door, found '{kw}'"),
                            ));
                        }
                    };
                    links.push((
                        Link {
                            a: num(1, "a cell")?,
                            da: dir(2)?,
                            b: num(3, "a cell")?,
                            db: dir(4)?,
                            kind,
                        },
                        ln,
                    ));
                }
                "robot" => {
                    word(1, "start")?;
                    let start = num(2, "a start cell")?;
                    let heading = dir(3)?;
                    word(4, "goal")?;
                    robots.push((
                        Robot {
                            start,
                            heading,
                            goal: num(5, "a goal cell")?,
                        },
                        ln,
                    ));
                }
                _ => {
                    let (x, y) = (int(2, "a column")?, int(3, "a row")?);
                    for (i, v) in [(2, x), (3, y)] {
                        if v.unsigned_abs() > MAX_COORD as u32 {
                            return Err(err(
                                ln,
                                words[i].0,
                                format!(
                                    "drawing position {v} is outside -{MAX_COORD}..={MAX_COORD}"
                                ),
                            ));
                        }
                    }
                    at_lines.push((num(1, "a cell")?, x, y, ln))
                }
            }
        }
        let (cells, cells_line) =
            cells.ok_or_else(|| err(last_line, 1, "missing 'cells' line".into()))?;
        // Check each line's references so that errors name the line, then build.
        let mut seen = vec![[None::<usize>; 4]; cells];
        for (l, ln) in &links {
            for (c, d) in [(l.a, l.da), (l.b, l.db)] {
                if c >= cells {
                    return Err(err(
                        *ln,
                        1,
                        format!("cell {c} is outside the map (cells 0..{})", cells - 1),
                    ));
                }
                if l.a == l.b && l.da == l.db {
                    return Err(err(
                        *ln,
                        1,
                        format!("the link joins cell {c} side {} to itself", DIRS[d]),
                    ));
                }
                if let Some(prev) = seen[c][d] {
                    return Err(err(
                        *ln,
                        1,
                        format!("cell {c} side {} already has a link (line {prev})", DIRS[d]),
                    ));
                }
                seen[c][d] = Some(*ln);
            }
            if l.a == l.b {
                return Err(err(*ln, 1, format!("link joins cell {} to itself", l.a)));
            }
        }
        let mut at = vec![None; cells];
        for &(c, x, y, ln) in &at_lines {
            if c >= cells {
                return Err(err(
                    ln,
                    1,
                    format!("cell {c} is outside the map (cells 0..{})", cells - 1),
                ));
            }
            at[c] = Some((x, y));
        }
        if robots.is_empty() {
            return Err(err(
                last_line,
                1,
                "the map names no robot ('robot start <cell> <heading> goal <cell>')".into(),
            ));
        }
        let robot_lines: Vec<usize> = robots.iter().map(|r| r.1).collect();
        let name = name.unwrap_or_else(|| {
            file.file_stem()
                .map_or("map".into(), |s| s.to_string_lossy().into_owned())
        });
        let declare_line = declare.map_or(cells_line, |d| d.1);
        Map::new(
            name,
            cells,
            links.into_iter().map(|l| l.0).collect(),
            robots.into_iter().map(|r| r.0).collect(),
            declare.map(|d| d.0),
            at,
        )
        .map_err(|msg| {
            // Name the robot's line when the problem is a robot's.
            let line = msg
                .strip_prefix("robot ")
                .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
                .and_then(|i| i.parse::<usize>().ok())
                .and_then(|i| robot_lines.get(i).copied())
                .unwrap_or(declare_line);
            err(line, 1, msg)
        })
    }

    /// The map in its text format; `Map::parse` reads it back to an equal map.
    pub fn to_text(&self, header: &str) -> String {
        let mut s = String::new();
        for line in header.lines() {
            let _ = writeln!(s, "# {line}");
        }
        if !self.name.is_empty() {
            let _ = writeln!(s, "map {}", self.name);
        }
        let _ = writeln!(s, "cells {}", self.cells);
        for l in &self.links {
            let kind = if l.kind == Side::Door { "door" } else { "open" };
            let _ = writeln!(
                s,
                "link {} {} {} {} {kind}",
                l.a, DIRS[l.da], l.b, DIRS[l.db]
            );
        }
        for r in &self.robots {
            let _ = writeln!(
                s,
                "robot start {} {} goal {}",
                r.start, DIRS[r.heading], r.goal
            );
        }
        if let Some(g) = self.declare {
            let _ = writeln!(s, "declare {g}");
        }
        for (c, p) in self.at.iter().enumerate() {
            if let Some((x, y)) = p {
                let _ = writeln!(s, "at {c} {x} {y}");
            }
        }
        s
    }

    /// Drawing positions: those given by `at` lines, the rest laid out by walking the links
    /// (east is one column right, south one row down), moved to the nearest free spot on clashes.
    /// Each cell is placed once; each part of the map not linked to the last starts to the right
    /// of everything so far.
    pub fn layout(&self) -> Vec<(i32, i32)> {
        let mut pos: Vec<Option<(i32, i32)>> = self.at.clone();
        let mut used: std::collections::HashSet<(i32, i32)> =
            pos.iter().flatten().copied().collect();
        let step = [(0, -1), (1, 0), (0, 1), (-1, 0)];
        let mut right = used.iter().map(|p| p.0).max().unwrap_or(-2);
        let mut next_origin = 0;
        for root in 0..self.cells {
            if pos[root].is_some() && root != 0 {
                continue;
            }
            if pos[root].is_none() {
                let p = free_near(&used, (next_origin, 0));
                used.insert(p);
                right = right.max(p.0);
                pos[root] = Some(p);
            }
            let mut queue = std::collections::VecDeque::from([root]);
            while let Some(c) = queue.pop_front() {
                let (x, y) = pos[c].unwrap();
                for (d, &(dx, dy)) in step.iter().enumerate() {
                    if let Some(n) = self.next(c, d)
                        && pos[n].is_none()
                    {
                        let p = free_near(&used, (x + dx, y + dy));
                        used.insert(p);
                        right = right.max(p.0);
                        pos[n] = Some(p);
                        queue.push_back(n);
                    }
                }
            }
            next_origin = right + 2;
        }
        pos.into_iter().map(|p| p.unwrap()).collect()
    }
}

/// The largest drawing coordinate an `at` line may give.
pub const MAX_COORD: i32 = 100_000;

fn free_near(used: &std::collections::HashSet<(i32, i32)>, want: (i32, i32)) -> (i32, i32) {
    for r in 0i32.. {
        for dx in -r..=r {
            for dy in -r..=r {
                if dx.abs().max(dy.abs()) == r && !used.contains(&(want.0 + dx, want.1 + dy)) {
                    return (want.0 + dx, want.1 + dy);
                }
            }
        }
    }
    unreachable!("the plane has a free spot")
}
