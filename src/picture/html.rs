//! One self-contained page that plays a traced trial: the board as inline SVG, the steps as
//! JSON, and a slider. No network access, no external files. Opened with `#selftest`, the page
//! moves the slider through every step itself and reports in `#selftest` (for the browser test).

use super::{Board, ROBOT_RGB};
use crate::model::map::{Map, Side};
use crate::trace::{Header, Step};
use std::fmt::Write as _;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page for `steps` (one trial).
pub fn page(header: &Header, map: &Map, board: &Board, steps: &[Step]) -> String {
    let (w, h) = board.size();
    let n = header.robots;
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg id="board" width="{w}" height="{h}" viewBox="0 0 {w} {h}">"#
    );
    for l in &map.links {
        let (p, q) = (board.cell_center(l.a), board.cell_center(l.b));
        let (colour, width) = if l.kind == Side::Door {
            ("#966428", 3)
        } else {
            ("#aaaaaa", 2)
        };
        let _ = write!(
            svg,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{colour}" stroke-width="{width}"/>"#,
            p.0, p.1, q.0, q.1
        );
    }
    for c in 0..map.cells {
        let (l, t, r, b) = board.cell_rect(c);
        let strip = (b - t) / n.max(1) as i32;
        for i in 0..n {
            let top = t + i as i32 * strip;
            let bottom = if i + 1 == n { b } else { top + strip };
            let _ = write!(
                svg,
                r##"<rect id="m{i}-{c}" x="{l}" y="{top}" width="{}" height="{}" fill="#ffffff"/>"##,
                r - l,
                bottom - top
            );
        }
        let _ = write!(
            svg,
            r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="#787878"><title>cell {c}</title></rect>"##,
            r - l,
            b - t
        );
    }
    for (i, r) in map.robots.iter().enumerate().take(n) {
        let (l, t, _, _) = board.cell_rect(r.goal);
        let (cr, cg, cb) = ROBOT_RGB[i % 4];
        let _ = write!(
            svg,
            r#"<circle cx="{}" cy="{}" r="4" fill="none" stroke="rgb({cr},{cg},{cb})" stroke-width="2"/>"#,
            l + 6 + 9 * i as i32,
            t + 6
        );
    }
    let radius = Board::robot_radius(n);
    for i in 0..n {
        let (cr, cg, cb) = ROBOT_RGB[i % 4];
        let _ = write!(
            svg,
            r#"<g id="robot{i}"><circle r="{radius}" fill="rgb({cr},{cg},{cb})" stroke="black"/><line id="tick{i}" x1="0" y1="0" x2="0" y2="{}" stroke="black" stroke-width="3"/></g>"#,
            -(radius + 5)
        );
    }
    svg.push_str("</svg>");
    // Per step, what the script needs: robots' drawing positions, marginals, the caption.
    let frames: Vec<serde_json::Value> = steps
        .iter()
        .map(|s| {
            let robots: Vec<serde_json::Value> = s
                .poses
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let (x, y) = board.robot_center(p.cell.min(map.cells - 1), i, n);
                    serde_json::json!({"x": x, "y": y, "h": p.heading.to_string(), "cell": p.cell})
                })
                .collect();
            serde_json::json!({
                "trial": s.trial, "t": s.t, "robots": robots, "marginals": s.marginals,
                "choices": s.choices, "reward": s.reward, "d": s.d.len(), "in_d": s.coordinated,
                "collided": s.collided, "goal": s.goal, "still": s.still, "stalled": s.stalled,
                "q_max": s.q.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            })
        })
        .collect();
    let colours: Vec<String> = ROBOT_RGB
        .iter()
        .map(|c| format!("[{},{},{}]", c.0, c.1, c.2))
        .collect();
    // `</` cannot end the script early: JSON's strings never hold a raw '<' after this.
    let data = serde_json::to_string(&frames)
        .unwrap_or_else(|_| "[]".into())
        .replace('<', "\\u003c");
    let title = esc(&format!(
        "{}: trial {} ({})",
        header.map_name,
        steps.first().map_or(0, |s| s.trial),
        header.team
    ));
    format!(
        r##"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'">
<style>body{{font-family:sans-serif;margin:16px}}#info{{font-family:monospace;white-space:pre}}input{{width:{w}px}}</style>
</head><body>
<h3>{title}</h3>
{svg}
<div><input id="slider" type="range" min="0" max="{max}" value="0"> <span id="stepno"></span></div>
<div id="info"></div>
<pre id="selftest"></pre><pre id="errors"></pre>
<script>
"use strict";
const frames = {data};
const colours = [{colours}];
const cells = {cells};
const robots = {n};
window.addEventListener("error", e => {{ document.getElementById("errors").textContent += "error: " + e.message + "\n"; }});
const turn = {{N: 0, E: 90, S: 180, W: 270}};
function tint(c, p) {{
  p = Math.max(0, Math.min(1, p));
  return "rgb(" + c.map(v => Math.round(255 - (255 - v) * p)).join(",") + ")";
}}
function show(k) {{
  const f = frames[k];
  for (let i = 0; i < robots; i++) {{
    const m = new Array(cells).fill(0);
    for (const [c, p] of (f.marginals[i] || [])) if (c < cells) m[c] = p;
    for (let c = 0; c < cells; c++) document.getElementById("m" + i + "-" + c).setAttribute("fill", tint(colours[i % 4], {heat} * m[c]));
    const r = f.robots[i];
    document.getElementById("robot" + i).setAttribute("transform", "translate(" + r.x + "," + r.y + ") rotate(" + turn[r.h] + ")");
  }}
  const acts = f.choices.map((c, i) => String.fromCharCode(65 + i) + " " + c.action + " (" + c.rule + ", " + c.why + ")").join("\n  ");
  document.getElementById("stepno").textContent = "step " + f.t + " of " + (frames.length - 1);
  document.getElementById("info").textContent =
    "trial " + f.trial + ", step " + f.t + "\n  " + acts + "\nreward " + f.reward.toFixed(3) +
    ", |D_t| = " + f.d + (f.in_d ? ", in D_t" : ", not in D_t") + (f.collided ? ", collided" : "") +
    (f.goal ? ", goal" : "") + (f.stalled ? ", still " + f.still + " steps" : "") +
    "\nmax Q " + f.q_max.toFixed(3) + "\ncells: " + f.robots.map(r => r.cell + r.h).join(", ");
  document.body.dataset.step = String(k);
}}
const slider = document.getElementById("slider");
slider.addEventListener("input", () => show(Number(slider.value)));
if (frames.length > 0) show(0);
if (location.hash === "#selftest") {{
  let seen = 0;
  for (let k = 0; k < frames.length; k++) {{
    slider.value = String(k);
    slider.dispatchEvent(new Event("input"));
    if (document.body.dataset.step === String(k) && document.getElementById("stepno").textContent.startsWith("step " + frames[k].t + " ")) seen++;
  }}
  document.getElementById("selftest").textContent = "selftest " + seen + " of " + frames.length;
}}
</script>
</body></html>
"##,
        max = steps.len().saturating_sub(1),
        colours = colours.join(","),
        cells = map.cells,
        heat = super::HEAT,
    )
}
