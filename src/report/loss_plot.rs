//! Training loss curves as one PNG: step on x, loss on a log y axis, one solid line per run for InfoNCE and one
//! dashed line for the mask BCE (the same colour per run), so the ten members of an ensemble fit one picture.

use super::font::{register_with_plotters, FAMILY};
use super::plots::{plot_err, save_rgb, PALETTE, PLOT_SIZE_PX};
use crate::Result;
use plotters::prelude::*;
use std::path::Path;

/// One run's logged losses.
#[derive(Clone, Debug, Default)]
pub struct LossSeries {
    /// Legend label (e.g. "seed 3").
    pub label: String,
    /// (optimizer step, InfoNCE loss).
    pub nce: Vec<(f64, f64)>,
    /// (optimizer step, mask BCE loss).
    pub mask: Vec<(f64, f64)>,
}

/// Draws the curves of `runs` into `path` (PNG). Non-finite or non-positive losses are left out of the line (a log
/// axis cannot show them); a run with no points is an error naming it.
pub fn plot_loss_curves(path: impl AsRef<Path>, title: &str, runs: &[LossSeries]) -> Result<()> {
    let path = path.as_ref();
    if !register_with_plotters() {
        return Err(plot_err(path, "the shipped font did not load"));
    }
    let ok = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && p.1 > 0.0;
    let pts = || runs.iter().flat_map(|r| r.nce.iter().chain(&r.mask)).filter(ok);
    if let Some(r) = runs.iter().find(|r| r.nce.iter().chain(&r.mask).filter(ok).count() == 0) {
        return Err(plot_err(path, format!("run {:?} has no finite positive loss to plot", r.label)));
    }
    if runs.is_empty() {
        return Err(plot_err(path, "no runs to plot"));
    }
    let x_max = pts().map(|p| p.0).fold(1.0f64, f64::max);
    let y_min = pts().map(|p| p.1).fold(f64::INFINITY, f64::min) * 0.8;
    let y_max = pts().map(|p| p.1).fold(0.0f64, f64::max) * 1.25;
    let (w, h) = PLOT_SIZE_PX;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 30))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(85)
            .build_cartesian_2d(0f64..x_max, (y_min..y_max).log_scale())
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("optimizer step")
            .y_desc("loss (solid: InfoNCE, dashed: mask BCE)")
            .axis_desc_style((FAMILY, 24))
            .label_style((FAMILY, 20))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (i, r) in runs.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let nce: Vec<(f64, f64)> = r.nce.iter().filter(ok).copied().collect();
            let mask: Vec<(f64, f64)> = r.mask.iter().filter(ok).copied().collect();
            chart
                .draw_series(LineSeries::new(nce, color.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?
                .label(r.label.clone())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(3)));
            chart
                .draw_series(DashedLineSeries::new(mask, 8, 5, color.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FAMILY, 20))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    save_rgb(path, buf, (w, h))
}
