//! Pictures of traced trials (`caql render`) and the font every picture's text uses.
//!
//! The board is the map as `caql show` lays it out: one square per cell at its layout
//! position, links between them, each robot's belief as a strip of its colour over the cells
//! (its marginal, white at 0), and each robot's true cell and heading as a disc with a tick.

pub mod board;
pub mod html;

use crate::model::map::Map;

/// Pixels per cell side.
pub const CELL: i32 = 44;
/// Space around the board, and the text line above it.
pub const MARGIN: i32 = 16;
pub const CAPTION: i32 = 28;
/// The timeline under the board: three rows of marks, one column per step.
pub const TIMELINE: i32 = 78;

/// Robot colours, A first.
pub const ROBOT_RGB: [(u8, u8, u8); 4] =
    [(210, 40, 40), (30, 90, 220), (0, 140, 60), (220, 130, 0)];

/// Registers the embedded DejaVu Sans as the `sans-serif` family, so that bitmap pictures carry
/// their text on a machine without fonts. Idempotent.
pub fn fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        use plotters::style::FontStyle;
        for style in [FontStyle::Normal, FontStyle::Oblique, FontStyle::Italic] {
            plotters::style::register_font("sans-serif", style, dejavu::sans::regular())
                .unwrap_or_else(|_| panic!("the embedded font parses"));
        }
        plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold())
            .unwrap_or_else(|_| panic!("the embedded font parses"));
    });
}

/// Where the board's cells lie in a picture.
#[derive(Debug, Clone)]
pub struct Board {
    pos: Vec<(i32, i32)>,
    pub cols: i32,
    pub rows: i32,
}

/// The largest board `caql render` draws, in cells a side.
pub const MAX_SIDE: i32 = 400;

impl Board {
    pub fn new(map: &Map) -> crate::error::Result<Board> {
        let layout = map.layout();
        let minx = layout.iter().map(|p| p.0).min().unwrap_or(0);
        let miny = layout.iter().map(|p| p.1).min().unwrap_or(0);
        let pos: Vec<(i32, i32)> = layout.iter().map(|p| (p.0 - minx, p.1 - miny)).collect();
        let cols = pos.iter().map(|p| p.0).max().unwrap_or(0) + 1;
        let rows = pos.iter().map(|p| p.1).max().unwrap_or(0) + 1;
        if cols > MAX_SIDE || rows > MAX_SIDE {
            return Err(crate::error::Error::invalid(
                format!("map '{}'", map.name),
                format!(
                    "its layout is {cols} x {rows} cells, more than caql render draws ({MAX_SIDE} a side)"
                ),
            ));
        }
        Ok(Board { pos, cols, rows })
    }

    /// The board's size in pixels, margins included.
    pub fn size(&self) -> (i32, i32) {
        (self.cols * CELL + 2 * MARGIN, self.rows * CELL + 2 * MARGIN)
    }

    /// Cell `c`'s square, (left, top, right, bottom), board coordinates.
    pub fn cell_rect(&self, c: usize) -> (i32, i32, i32, i32) {
        let (x, y) = self.pos[c];
        let (l, t) = (MARGIN + x * CELL + 3, MARGIN + y * CELL + 3);
        (l, t, l + CELL - 6, t + CELL - 6)
    }

    pub fn cell_center(&self, c: usize) -> (i32, i32) {
        let (l, t, r, b) = self.cell_rect(c);
        ((l + r) / 2, (t + b) / 2)
    }

    /// Where robot `i` of `n` is drawn in cell `c`: side by side, so that robots sharing a cell
    /// stay apart.
    pub fn robot_center(&self, c: usize, i: usize, n: usize) -> (i32, i32) {
        let (x, y) = self.cell_center(c);
        let step = CELL / 5;
        (x + (2 * i as i32 - (n as i32 - 1)) * step / 2, y)
    }

    /// The disc's radius.
    pub fn robot_radius(n: usize) -> i32 {
        if n <= 2 { CELL / 5 } else { CELL / 7 }
    }
}

/// The belief strip's strongest tint: a certain belief stays lighter than the robot's disc.
pub const HEAT: f64 = 0.6;

/// A colour mixed from white toward `rgb` by `p` in [0, 1].
pub fn tint(rgb: (u8, u8, u8), p: f64) -> (u8, u8, u8) {
    let p = p.clamp(0.0, 1.0);
    let mix = |c: u8| (255.0 - (255.0 - c as f64) * p).round() as u8;
    (mix(rgb.0), mix(rgb.1), mix(rgb.2))
}
