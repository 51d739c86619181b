//! One traced step drawn on any plotters backend: caption, board, timeline.

use super::{Board, CAPTION, MARGIN, ROBOT_RGB, TIMELINE, tint};
use crate::model::map::{DIRS, Map, Side};
use crate::trace::Step;
use plotters::coord::Shift;
use plotters::prelude::*;

/// What a picture of one step needs.
pub struct View<'a> {
    pub map: &'a Map,
    pub board: &'a Board,
    /// The whole trial, for the timeline.
    pub steps: &'a [Step],
    pub joint_actions: usize,
}

/// The size of one step's picture.
pub fn frame_size(board: &Board) -> (u32, u32) {
    let (w, h) = board.size();
    (w.max(360) as u32, (CAPTION + h + TIMELINE) as u32)
}

fn rgb(c: (u8, u8, u8)) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

type Drawn = Result<(), String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Step `at` of `v.steps` on `area`, which is `frame_size` large.
pub fn draw_step<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, v: &View, at: usize) -> Drawn {
    super::fonts();
    let s = &v.steps[at];
    area.fill(&WHITE).map_err(err)?;
    let font = ("sans-serif", 13).into_font();
    let names: Vec<String> = s
        .choices
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{} {}", (b'A' + i as u8) as char, c.action))
        .collect();
    let line1 = format!(
        "trial {} step {}: {}  reward {:+.2}",
        s.trial,
        s.t,
        names.join(", "),
        s.reward
    );
    let mut flags = vec![format!("|D_t| = {}", s.d.len())];
    if s.conflict {
        flags.push("conflict".into());
    }
    flags.push(if s.coordinated {
        "in D_t".into()
    } else {
        "not in D_t".into()
    });
    if s.collided {
        flags.push("collided".into());
    }
    if s.goal {
        flags.push("goal".into());
    }
    if s.stalled {
        flags.push(format!("still {} steps", s.still));
    }
    let why: Vec<String> = s
        .choices
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{} {}", (b'A' + i as u8) as char, c.why))
        .collect();
    let line2 = format!("{}; {}", flags.join(", "), why.join(", "));
    area.draw(&Text::new(line1, (6, 3), font.clone()))
        .map_err(err)?;
    area.draw(&Text::new(line2, (6, 15), ("sans-serif", 11).into_font()))
        .map_err(err)?;
    let (bw, bh) = v.board.size();
    let board = area.clone().shrink((0, CAPTION), (bw as u32, bh as u32));
    draw_board(&board, v, s)?;
    let timeline = area
        .clone()
        .shrink((0, CAPTION + bh), (area.dim_in_pixel().0, TIMELINE as u32));
    draw_timeline(&timeline, v, at)
}

fn draw_board<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, v: &View, s: &Step) -> Drawn {
    let (map, b) = (v.map, v.board);
    let n = s.poses.len();
    for l in &map.links {
        let (p, q) = (b.cell_center(l.a), b.cell_center(l.b));
        let style = if l.kind == Side::Door {
            RGBColor(150, 100, 40).stroke_width(3)
        } else {
            RGBColor(170, 170, 170).stroke_width(2)
        };
        area.draw(&PathElement::new(vec![p, q], style))
            .map_err(err)?;
    }
    // Each robot's marginal as a strip of the cell.
    let mut marg = vec![vec![0.0f64; map.cells]; n];
    for (i, m) in s.marginals.iter().enumerate().take(n) {
        for &(c, p) in m {
            if c < map.cells {
                marg[i][c] = p;
            }
        }
    }
    for c in 0..map.cells {
        let (l, t, r, bt) = b.cell_rect(c);
        let h = (bt - t) / n.max(1) as i32;
        for (i, m) in marg.iter().enumerate() {
            let top = t + i as i32 * h;
            let bottom = if i + 1 == n { bt } else { top + h };
            let fill = rgb(tint(ROBOT_RGB[i % 4], super::HEAT * m[c]));
            area.draw(&Rectangle::new([(l, top), (r, bottom)], fill.filled()))
                .map_err(err)?;
        }
        area.draw(&Rectangle::new(
            [(l, t), (r, bt)],
            RGBColor(120, 120, 120).stroke_width(1),
        ))
        .map_err(err)?;
    }
    // Goals: a ring in the robot's colour at the cell's corner.
    for (i, r) in map.robots.iter().enumerate().take(n) {
        let (l, t, _, _) = b.cell_rect(r.goal);
        let at = (l + 6 + 9 * i as i32, t + 6);
        area.draw(&Circle::new(at, 4, rgb(ROBOT_RGB[i % 4]).stroke_width(2)))
            .map_err(err)?;
    }
    let radius = Board::robot_radius(n);
    for (i, p) in s.poses.iter().enumerate() {
        if p.cell >= map.cells {
            continue;
        }
        let (x, y) = b.robot_center(p.cell, i, n);
        let colour = rgb(ROBOT_RGB[i % 4]);
        area.draw(&Circle::new((x, y), radius, colour.filled()))
            .map_err(err)?;
        area.draw(&Circle::new((x, y), radius, BLACK.stroke_width(1)))
            .map_err(err)?;
        let d = DIRS.iter().position(|&h| h == p.heading).unwrap_or(0);
        let (dx, dy) = [(0, -1), (1, 0), (0, 1), (-1, 0)][d];
        let from = (x + dx * radius / 2, y + dy * radius / 2);
        let to = (x + dx * (radius + 5), y + dy * (radius + 5));
        area.draw(&PathElement::new(vec![from, to], BLACK.stroke_width(3)))
            .map_err(err)?;
    }
    Ok(())
}

fn draw_timeline<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, v: &View, at: usize) -> Drawn {
    let (w, _) = area.dim_in_pixel();
    let n = v.steps.len().max(1) as i32;
    let usable = w as i32 - 2 * MARGIN;
    let col = (usable / n).clamp(1, 12);
    let label = ("sans-serif", 11).into_font();
    area.draw(&Text::new(
        "reward, |D_t|, in D_t per step",
        (MARGIN, 2),
        label,
    ))
    .map_err(err)?;
    let (r0, r1, r2) = (16, 36, 60);
    for (k, s) in v.steps.iter().enumerate() {
        let x = MARGIN + k as i32 * col;
        if x + col > w as i32 - MARGIN + col {
            break;
        }
        let reward = if s.reward > 0.0 {
            RGBColor(0, 150, 60)
        } else if s.reward < 0.0 {
            RGBColor(200, 30, 30)
        } else {
            RGBColor(200, 200, 200)
        };
        area.draw(&Rectangle::new(
            [(x, r0), (x + col, r0 + 14)],
            reward.filled(),
        ))
        .map_err(err)?;
        let frac = s.d.len() as f64 / v.joint_actions.max(1) as f64;
        let h = ((20.0 * frac).ceil() as i32).clamp(1, 20);
        area.draw(&Rectangle::new(
            [(x, r1 + 20 - h), (x + col, r1 + 20)],
            RGBColor(90, 90, 160).filled(),
        ))
        .map_err(err)?;
        let c = if s.coordinated {
            RGBColor(0, 150, 60)
        } else {
            RGBColor(200, 30, 30)
        };
        area.draw(&Rectangle::new([(x, r2), (x + col, r2 + 12)], c.filled()))
            .map_err(err)?;
        if k == at {
            area.draw(&Rectangle::new(
                [(x - 1, r0 - 2), (x + col, r2 + 14)],
                BLACK.stroke_width(1),
            ))
            .map_err(err)?;
        }
    }
    Ok(())
}
