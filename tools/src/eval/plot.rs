//! PNG plots of an evaluation: PCKh, precision against the distance threshold, and mean error
//! against the refinement iteration.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::prelude::*;

/// One named curve.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// Draws `series` as lines with markers into a 720x480 PNG at `path`.
///
/// # Errors
/// The file cannot be written, or no font is available for the labels.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    x_range: (f64, f64),
    y_range: (f64, f64),
    series: &[Series],
) -> Result<()> {
    let indexed: Vec<(usize, &Series)> = series.iter().enumerate().collect();
    line_chart_indexed(path, title, x_label, y_label, x_range, y_range, &indexed)
}

/// As [`line_chart`], each series with its palette index, so that a method keeps its colour
/// across charts that show different subsets of the methods.
///
/// # Errors
/// As [`line_chart`].
pub fn line_chart_indexed(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    x_range: (f64, f64),
    y_range: (f64, f64),
    series: &[(usize, &Series)],
) -> Result<()> {
    let root = BitMapBackend::new(path, (720, 480)).into_drawing_area();
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()?;
        for &(i, s) in series {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    color.stroke_width(2),
                ))?
                .label(s.label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color));
            chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("drawing {}", path.display()))
}
