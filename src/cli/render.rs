//! `caql render`: a trace drawn as a still (.svg, .png), an animation (.gif) or a page (.html).

use super::Session;
use super::output::via_temp;
use anyhow::Result;
use caql::error::Error;
use caql::model::map::Map;
use caql::picture::{Board, board, html};
use caql::trace::{self, Step};
use plotters::prelude::*;
use std::path::Path;

/// The most steps a still picture puts side by side.
pub const MAX_STRIP: usize = 16;
/// The most pixels a bitmap picture (all of a strip, one animation frame) may hold.
pub const MAX_PIXELS: u64 = 40_000_000;
/// Milliseconds per animation frame.
const FRAME_MS: u32 = 400;

/// `a` or `a..b` (end excluded), within `0..len`.
fn step_range(spec: Option<&str>, len: usize, still: bool) -> Result<std::ops::Range<usize>> {
    let bad = |msg: String| Error::invalid("--steps", msg);
    let r =
        match spec {
            None if still => len - 1..len,
            None => 0..len,
            Some(s) => match s.split_once("..") {
                None => {
                    let a: usize = s.trim().parse().map_err(|_| {
                        bad(format!(
                            "'{}' is not a step or a..b",
                            caql::error::clip_quoted(s)
                        ))
                    })?;
                    a..a + 1
                }
                Some((a, b)) => {
                    let a: usize = a.trim().parse().map_err(|_| {
                        bad(format!("'{}' is not a..b", caql::error::clip_quoted(s)))
                    })?;
                    let b: usize = b.trim().parse().map_err(|_| {
                        bad(format!("'{}' is not a..b", caql::error::clip_quoted(s)))
                    })?;
                    a..b
                }
            },
        };
    if r.start >= r.end || r.end > len {
        return Err(bad(format!(
            "{}..{} is not within the trial's {len} steps",
            r.start, r.end
        ))
        .into());
    }
    Ok(r)
}

/// Every step must fit the header's map and team.
fn check(
    path: &Path,
    map: &Map,
    robots: usize,
    joint_actions: usize,
    steps: &[Step],
) -> Result<()> {
    for s in steps {
        let bad = s.poses.len() != robots
            || s.poses.iter().any(|p| p.cell >= map.cells)
            || s.marginals.len() != robots
            || s.marginals
                .iter()
                .flatten()
                .any(|&(c, p)| c >= map.cells || !(0.0..=1.0 + 1e-6).contains(&p))
            || s.q.len() != joint_actions
            || s.d.iter().any(|&u| u as usize >= joint_actions)
            || s.choices.len() != robots;
        if bad {
            return Err(Error::invalid(
                path.display().to_string(),
                format!("trial {} step {} does not fit the header's map of {} cells and {robots} robots", s.trial, s.t, map.cells),
            )
            .into());
        }
    }
    Ok(())
}

pub fn render(
    cli: &Session,
    path: &Path,
    trial: Option<usize>,
    spec: Option<&str>,
    out: &Path,
) -> Result<()> {
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if !matches!(ext.as_str(), "svg" | "png" | "gif" | "html") {
        return Err(Error::invalid(
            "-o",
            format!("{}: give a .svg, .png, .gif or .html file", out.display()),
        )
        .into());
    }
    let (header, all, _) = trace::read(path)?;
    let map = Map::parse(&header.map_text, &path.with_extension("header-map")).map_err(|e| {
        Error::invalid(path.display().to_string(), format!("the header's map: {e}"))
    })?;
    if header.robots == 0
        || header.robots > map.robots.len()
        || header.robots > caql::model::team::MAX_ROBOTS
    {
        return Err(Error::invalid(
            path.display().to_string(),
            format!("{} robots do not fit the header's map", header.robots),
        )
        .into());
    }
    let joint_actions = 4usize.pow(header.robots as u32);
    let board = Board::new(&map)?;
    let trial = match trial {
        Some(t) => t,
        None => all
            .first()
            .map(|s| s.trial)
            .ok_or_else(|| Error::invalid(path.display().to_string(), "holds no steps"))?,
    };
    let steps: Vec<Step> = all.into_iter().filter(|s| s.trial == trial).collect();
    if steps.is_empty() {
        return Err(Error::invalid(
            "--trial",
            format!(
                "{}: the trace holds no steps of trial {trial}",
                path.display()
            ),
        )
        .into());
    }
    check(path, &map, header.robots, joint_actions, &steps)?;
    let view = board::View {
        map: &map,
        board: &board,
        steps: &steps,
        joint_actions,
    };
    let still = matches!(ext.as_str(), "svg" | "png");
    let range = step_range(spec, steps.len(), still)?;
    let (fw, fh) = board::frame_size(&board);
    let panels = if still { range.len() as u64 } else { 1 };
    if ext != "html" && ext != "svg" && fw as u64 * fh as u64 * panels > MAX_PIXELS {
        return Err(Error::invalid(
            "-o",
            format!("{}: {panels} picture(s) of {fw} x {fh} pixels pass the {MAX_PIXELS} a bitmap may hold; draw fewer steps or an .svg", out.display()),
        )
        .into());
    }
    match ext.as_str() {
        "html" => {
            let page = html::page(&header, &map, &board, &steps[range]);
            caql::checkpoint::write_atomic(out, page.as_bytes())?;
        }
        "gif" => via_temp(out, |tmp| {
            let area = BitMapBackend::gif(tmp, (fw, fh), FRAME_MS)
                .map_err(|e| e.to_string())?
                .into_drawing_area();
            for k in range.clone() {
                board::draw_step(&area, &view, k)?;
                area.present().map_err(|e| e.to_string())?;
            }
            Ok(())
        })?,
        _ => {
            let n = range.len();
            if n > MAX_STRIP {
                return Err(Error::invalid(
                    "--steps",
                    format!(
                        "{n} steps; a still picture shows at most {MAX_STRIP} (use .gif or .html)"
                    ),
                )
                .into());
            }
            let size = (fw * n as u32, fh);
            if ext == "svg" {
                let mut text = String::new();
                strip(
                    SVGBackend::with_string(&mut text, size).into_drawing_area(),
                    &view,
                    range.clone(),
                )
                .map_err(|e| Error::invalid(out.display().to_string(), e))?;
                caql::checkpoint::write_atomic(out, text.as_bytes())?;
            } else {
                via_temp(out, |tmp| {
                    strip(
                        BitMapBackend::new(tmp, size).into_drawing_area(),
                        &view,
                        range.clone(),
                    )
                })?;
            }
        }
    }
    if !cli.quiet {
        eprintln!(
            "drew trial {trial} of {} -> {}",
            path.display(),
            out.display()
        );
    }
    Ok(())
}

/// Steps side by side, one panel each.
fn strip<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    view: &board::View,
    range: std::ops::Range<usize>,
) -> std::result::Result<(), String> {
    let panels = root.split_evenly((1, range.len()));
    for (panel, k) in panels.iter().zip(range) {
        board::draw_step(panel, view, k)?;
    }
    root.present().map_err(|e| e.to_string())
}
