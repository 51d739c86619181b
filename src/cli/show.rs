//! Drawing a map in the terminal: cells at their layout positions, links between
//! neighbouring positions (`-`/`|` open, `=`/`:` door), robots' starts (`A>`) and goals (`a*`),
//! `A>b*` where one robot's start is another's goal.

use caql::model::map::{Map, Side};
use std::fmt::Write as _;

const W: usize = 6;
/// The most characters a drawing may hold (a terminal shows far fewer).
pub const MAX_CHARS: u64 = 4 << 20;

pub fn draw(map: &Map) -> caql::error::Result<String> {
    let pos = map.layout();
    let span = |f: fn(&(i32, i32)) -> i32| {
        let lo = pos.iter().map(f).min().unwrap_or(0);
        let hi = pos.iter().map(f).max().unwrap_or(0);
        (lo, (hi as i64 - lo as i64 + 1) as u64)
    };
    let ((minx, width), (miny, height)) = (span(|p| p.0), span(|p| p.1));
    let chars = width * W as u64 * height * 2;
    if chars > MAX_CHARS {
        return Err(caql::error::Error::invalid(
            format!("map '{}'", map.name),
            format!(
                "its drawing would be {} columns x {} rows, more than caql show draws ({MAX_CHARS} characters)",
                width * W as u64,
                height * 2
            ),
        ));
    }
    let cols = width as usize * W;
    let rows = height as usize * 2;
    let mut grid = vec![vec![' '; cols]; rows];
    let at = |c: usize| {
        (
            (pos[c].0 as i64 - minx as i64) as usize * W,
            (pos[c].1 as i64 - miny as i64) as usize * 2,
        )
    };
    let mut long = Vec::new();
    for l in &map.links {
        let ((xa, ya), (xb, yb)) = (at(l.a), at(l.b));
        let door = l.kind == Side::Door;
        if ya == yb && xa.abs_diff(xb) == W {
            let x = xa.min(xb) + W - 1;
            grid[ya][x] = if door { '=' } else { '-' };
        } else if xa == xb && ya.abs_diff(yb) == 2 {
            grid[ya.min(yb) + 1][xa + 2] = if door { ':' } else { '|' };
        } else {
            long.push(format!(
                "{}-{}{}",
                l.a,
                l.b,
                if door { " (door)" } else { "" }
            ));
        }
    }
    for c in 0..map.cells {
        let (x, y) = at(c);
        let mut label = format!("{c:>3}");
        let (mut start, mut goal) = (None, None);
        for (i, r) in map.robots.iter().enumerate() {
            let letter = (b'A' + i as u8) as char;
            if r.start == c {
                start = Some(letter);
            }
            if r.goal == c {
                goal = Some(letter.to_ascii_lowercase());
            }
        }
        match (start, goal) {
            // One robot's start is another's goal on crossing trips: both marks, no number.
            (Some(s), Some(g)) => label = format!("{s}>{g}*"),
            (Some(s), None) => label = format!("{s}>{c}"),
            (None, Some(g)) => label = format!("{g}*{c}"),
            (None, None) => {}
        }
        for (k, ch) in label.chars().take(W - 1).enumerate() {
            grid[y][x + k] = ch;
        }
    }
    let mut out = format!(
        "{} — {} cells, {} links\n\n",
        map.name,
        map.cells,
        map.links.len()
    );
    for row in grid {
        let line: String = row.into_iter().collect();
        let _ = writeln!(out, "{}", line.trim_end());
    }
    if !long.is_empty() {
        let _ = writeln!(
            out,
            "\nlinks not drawn (cells not side by side): {}",
            long.join(", ")
        );
    }
    for (i, r) in map.robots.iter().enumerate() {
        let letter = (b'A' + i as u8) as char;
        let _ = writeln!(
            out,
            "robot {letter}: start {} heading {}, goal {} (shortest path {} links)",
            r.start,
            caql::model::map::DIRS[r.heading],
            r.goal,
            map.shortest_path(r.start, r.goal)
                .map_or(0, |p| p.len() - 1)
        );
    }
    Ok(out)
}
