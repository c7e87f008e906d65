//! `morph eval --plots`: the paper's figures as SVG, one set per estimator spec.
//!
//! - `<spec>-fig8-total-length.svg`: predicted vs true total length (the paper's Fig. 8),
//!   coloured by predicted link count, with the identity line.
//! - `<spec>-per-count-accuracy.svg`: accuracy per true link count (the paper's Fig. 5).
//! - `<spec>-confusion.svg`: the confusion matrix, true count by row.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{EvalReport, SequenceOutcome, SpecMetrics};
use crate::error::{Error, Result};
use crate::store::write_atomic;

const SIZE: (u32, u32) = (640, 480);

/// Colour of link count `n` (a fixed hue wheel, the same in every plot).
fn count_colour(n: u32) -> HSLColor {
    HSLColor((f64::from(n) * 0.17) % 1.0, 0.75, 0.45)
}

/// A file-name-safe version of a spec name.
pub fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn draw_svg(
    path: &Path,
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> std::result::Result<(), String>,
) -> Result<()> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        let fail = |reason: String| Error::Plot {
            path: path.to_path_buf(),
            reason,
        };
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        draw(&root).map_err(fail)?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    write_atomic(path, svg.as_bytes())
}

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Fig. 8: predicted vs true total length.
pub fn total_length_scatter(path: &Path, name: &str, outcomes: &[SequenceOutcome]) -> Result<()> {
    let pts: Vec<(f64, f64, u32)> = outcomes
        .iter()
        .filter_map(|o| o.predicted_total_m().map(|p| (o.true_total_m(), p, o.map_count())))
        .collect();
    let hi = pts.iter().map(|p| p.0.max(p.1)).fold(0.5f64, f64::max) * 1.05;
    draw_svg(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(format!("{name}: total length (Fig. 8)"), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..hi, 0f64..hi)
            .map_err(e2s)?;
        chart
            .configure_mesh()
            .x_desc("true total length (m)")
            .y_desc("predicted total length (m)")
            .draw()
            .map_err(e2s)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(0.0, 0.0), (hi, hi)],
                BLACK.mix(0.4),
            )))
            .map_err(e2s)?;
        chart
            .draw_series(
                pts.iter()
                    .map(|&(t, p, n)| Circle::new((t, p), 3, count_colour(n).filled())),
            )
            .map_err(e2s)?;
        Ok(())
    })
}

/// Fig. 5: accuracy per true link count.
pub fn per_count_bars(path: &Path, name: &str, m: &SpecMetrics) -> Result<()> {
    let lo = m.confusion_counts.first().copied().unwrap_or(1);
    let hi = m.confusion_counts.last().copied().unwrap_or(lo);
    draw_svg(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(format!("{name}: accuracy by link count (Fig. 5)"), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(f64::from(lo) - 0.5..f64::from(hi) + 0.5, 0f64..100f64)
            .map_err(e2s)?;
        chart
            .configure_mesh()
            .x_desc("true number of links")
            .y_desc("accuracy (%)")
            .x_labels((hi - lo + 1) as usize)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()
            .map_err(e2s)?;
        chart
            .draw_series(m.per_count_accuracy.iter().map(|(&n, &a)| {
                let x = f64::from(n);
                Rectangle::new([(x - 0.35, 0.0), (x + 0.35, 100.0 * a)], count_colour(n).filled())
            }))
            .map_err(e2s)?;
        Ok(())
    })
}

/// The confusion matrix: true count by row, predicted by column, cells shaded by the
/// row's share and labelled with the number of sequences.
pub fn confusion_heatmap(path: &Path, name: &str, m: &SpecMetrics) -> Result<()> {
    let counts = &m.confusion_counts;
    let k = counts.len().max(1) as f64;
    let lo = counts.first().copied().map_or(0.0, f64::from);
    draw_svg(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(format!("{name}: confusion matrix"), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(lo - 0.5..lo + k - 0.5, lo - 0.5..lo + k - 0.5)
            .map_err(e2s)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("predicted number of links")
            .y_desc("true number of links")
            .x_labels(counts.len())
            .y_labels(counts.len())
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .draw()
            .map_err(e2s)?;
        for (r, row) in m.confusion.iter().enumerate() {
            let total: u64 = row.iter().sum();
            for (c, &v) in row.iter().enumerate() {
                let share = if total > 0 { v as f64 / total as f64 } else { 0.0 };
                let (x, y) = (lo + c as f64, lo + r as f64);
                let shade = RGBColor(
                    (255.0 * (1.0 - 0.8 * share)) as u8,
                    (255.0 * (1.0 - 0.6 * share)) as u8,
                    255,
                );
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                        shade.filled(),
                    )))
                    .map_err(e2s)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        v.to_string(),
                        (x - 0.1, y + 0.1),
                        ("sans-serif", 16).into_font(),
                    )))
                    .map_err(e2s)?;
            }
        }
        Ok(())
    })
}

/// Writes every spec's plots into `dir` (created if missing); returns the files written.
pub fn write_plots(report: &EvalReport, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    for name in &report.order {
        let (Some(m), Some(o)) = (report.estimators.get(name), report.outcomes.get(name)) else {
            continue;
        };
        let stem = file_stem(name);
        let fig8 = dir.join(format!("{stem}-fig8-total-length.svg"));
        total_length_scatter(&fig8, name, o)?;
        let bars = dir.join(format!("{stem}-per-count-accuracy.svg"));
        per_count_bars(&bars, name, m)?;
        let conf = dir.join(format!("{stem}-confusion.svg"));
        confusion_heatmap(&conf, name, m)?;
        written.extend([fig8, bars, conf]);
    }
    Ok(written)
}
