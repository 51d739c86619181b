//! Learning-curve pictures: `caql plot <run>...` (mean and band over the seeds of each
//! scenario and method) and Figure 3 of `caql reproduce`, as PNG and SVG.

use super::Session;
use anyhow::{Context, Result};
use caql::checkpoint::state::CurveRow;
use caql::error::Error;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One line: (transitions, mean, low, high) of total reward; low = high = mean for one seed.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64, f64, f64)>,
}

impl Series {
    pub fn single(label: &str, rows: &[CurveRow]) -> Series {
        Series {
            label: label.into(),
            points: rows
                .iter()
                .map(|r| {
                    (
                        r.transitions as f64,
                        r.total_reward,
                        r.total_reward,
                        r.total_reward,
                    )
                })
                .collect(),
        }
    }

    /// Mean and min..max over seeds, at the transitions every curve has.
    pub fn over_seeds(label: &str, curves: &[Vec<CurveRow>]) -> Series {
        let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
        for c in curves {
            for r in c {
                at.entry(r.transitions).or_default().push(r.total_reward);
            }
        }
        Series {
            label: label.into(),
            points: at
                .into_iter()
                .filter(|(_, v)| v.len() == curves.len())
                .map(|(t, v)| {
                    let mean = v.iter().sum::<f64>() / v.len() as f64;
                    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    (t as f64, mean, lo, hi)
                })
                .collect(),
        }
    }
}

const COLORS: [RGBColor; 6] = [
    BLUE,
    RED,
    RGBColor(0, 140, 0),
    MAGENTA,
    RGBColor(200, 120, 0),
    CYAN,
];

/// Writes `<stem>.png` and `<stem>.svg`.
pub fn draw_both(stem: &Path, title: &str, series: &[Series]) -> Result<()> {
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    caql::picture::fonts();
    // Each written whole or not at all (`via_temp`, `write_atomic`).
    super::output::via_temp(&png, |tmp| {
        draw(
            BitMapBackend::new(tmp, (800, 500)).into_drawing_area(),
            title,
            series,
        )
        .map_err(|e| e.to_string())
    })?;
    let mut text = String::new();
    draw(
        SVGBackend::with_string(&mut text, (800, 500)).into_drawing_area(),
        title,
        series,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", svg.display()))?;
    caql::checkpoint::write_atomic(&svg, text.as_bytes())?;
    Ok(())
}

/// The same picture on any back end; the bitmap's text uses the embedded font.
fn draw<DB: DrawingBackend>(
    area: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    series: &[Series],
) -> std::result::Result<(), Box<dyn std::error::Error + 'static>>
where
    DB::ErrorType: 'static,
{
    area.fill(&WHITE)?;
    let pts = || series.iter().flat_map(|s| s.points.iter());
    let xmax = pts().map(|p| p.0).fold(1.0, f64::max);
    let ymin = pts().map(|p| p.2).fold(0.0, f64::min);
    let ymax = pts().map(|p| p.3).fold(1.0, f64::max);
    let mut b = ChartBuilder::on(&area);
    b.margin(20)
        .caption(title, ("sans-serif", 20))
        .x_label_area_size(40)
        .y_label_area_size(70);
    let pad = (ymax - ymin).abs() * 0.05 + 1.0;
    let mut chart = b.build_cartesian_2d(0.0..xmax, ymin - pad..ymax + pad)?;
    chart
        .configure_mesh()
        .x_desc("transitions")
        .y_desc("total reward")
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        if s.points.iter().any(|p| p.2 != p.3) {
            let mut band: Vec<(f64, f64)> = s.points.iter().map(|p| (p.0, p.3)).collect();
            band.extend(s.points.iter().rev().map(|p| (p.0, p.2)));
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))?;
        }
        let line = chart.draw_series(LineSeries::new(
            s.points.iter().map(|p| (p.0, p.1)),
            color.stroke_width(2),
        ))?;
        line.label(s.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    area.present()?;
    Ok(())
}

/// A run folder's label ("MIT caql") and curve.
pub fn read_run(dir: &Path) -> Result<(String, Vec<CurveRow>)> {
    let (meta, rows) = run_record(dir)?;
    let label = format!(
        "{} {}",
        meta["map"].as_str().unwrap_or("?"),
        meta["method"].as_str().unwrap_or("?")
    );
    let curve_path = dir.join("curve.csv");
    if rows.is_empty() {
        return Err(Error::invalid(
            curve_path.display().to_string(),
            "holds no rows: the run logged no point of its learning curve",
        )
        .into());
    }
    Ok((label, rows))
}

/// A run folder's run.json and its curve's rows (none for a run that logged none).
pub fn run_record(dir: &Path) -> Result<(serde_json::Value, Vec<CurveRow>)> {
    caql::runs::finished_run(dir)?;
    let meta_path = dir.join("run.json");
    let text = caql::error::read_text(&meta_path, "run record", caql::runs::MAX_RECORD_BYTES)?;
    let meta: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::invalid(meta_path.display().to_string(), format!("not JSON: {e}")))?;
    let curve_path = dir.join("curve.csv");
    let curve =
        caql::error::read_text(&curve_path, "learning curve", caql::runs::MAX_RECORD_BYTES)?;
    let mut rd = csv::Reader::from_reader(curve.as_bytes());
    let mut rows = Vec::new();
    for (i, r) in rd.deserialize().enumerate() {
        rows.push(r.map_err(|e| {
            Error::invalid(
                format!("{}:{}", curve_path.display(), i + 2),
                format!("bad row: {e}"),
            )
        })?);
    }
    Ok((meta, rows))
}

pub fn plot(cli: &Session, runs: &[PathBuf], out: &Path) -> Result<()> {
    let mut groups: BTreeMap<String, Vec<Vec<CurveRow>>> = BTreeMap::new();
    for r in runs {
        let (label, rows) = read_run(r)?;
        groups.entry(label).or_default().push(rows);
    }
    let series: Vec<Series> = groups
        .iter()
        .map(|(label, curves)| {
            let name = if curves.len() > 1 {
                format!("{label} (mean, min..max of {} seeds)", curves.len())
            } else {
                label.clone()
            };
            Series::over_seeds(&name, curves)
        })
        .collect();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    draw_both(out, "total reward during learning", &series).context("plot")?;
    if !cli.quiet {
        println!(
            "wrote {} and {}",
            out.with_extension("png").display(),
            out.with_extension("svg").display()
        );
    }
    Ok(())
}
