//! PNG plots with plotters (bitmap backend, text in the shipped DejaVu Sans): reliability diagrams with the
//! diagonal and one curve per representation/stage (UCS in the legend), and UCS against σ_pred for the
//! σ-simulation. Takes computed curves; gives PNG files (RGB, 8 bit), encoded with the `image` crate.

use super::font::{register_with_plotters, FAMILY};
use crate::calibration::simulation::SigmaSimRow;
use crate::calibration::ReliabilityDiagram;
use crate::{Error, Result};
use plotters::prelude::*;
use std::path::Path;

/// Plot size, px.
pub const PLOT_SIZE_PX: (u32, u32) = (900, 800);

/// One curve of a reliability diagram.
#[derive(Clone, Debug)]
pub struct Curve<'a> {
    /// Legend label (the UCS is appended).
    pub label: String,
    /// The diagram.
    pub diagram: &'a ReliabilityDiagram,
    /// Its UCS, shown in the legend.
    pub ucs: f64,
}

pub(crate) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(0, 0, 128),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub(crate) fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::invalid(format!("plot {}", path.display()), e.to_string())
}

pub(crate) fn save_rgb(path: &Path, buf: Vec<u8>, (w, h): (u32, u32)) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| plot_err(path, "bitmap size mismatch"))?;
    img.save_with_format(path, image::ImageFormat::Png).map_err(|e| plot_err(path, e))
}

/// Draws a reliability diagram: expected level p on x, observed p̂ on y, both [0, 1], the dashed grey diagonal
/// (perfect calibration), one line with markers per curve, legend "label (UCS = 0.xxx)".
pub fn plot_reliability(path: impl AsRef<Path>, title: &str, x_label: &str, curves: &[Curve<'_>]) -> Result<()> {
    let path = path.as_ref();
    if !register_with_plotters() {
        return Err(plot_err(path, "the shipped font did not load"));
    }
    let (w, h) = PLOT_SIZE_PX;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 30))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(75)
            .build_cartesian_2d(0f64..1f64, 0f64..1f64)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("observed confidence level p̂")
            .axis_desc_style((FAMILY, 24))
            .label_style((FAMILY, 20))
            .x_labels(11)
            .y_labels(11)
            .x_label_formatter(&|v| format!("{v:.1}"))
            .y_label_formatter(&|v| format!("{v:.1}"))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        let grey = RGBColor(120, 120, 120);
        chart
            .draw_series(DashedLineSeries::new([(0.0, 0.0), (1.0, 1.0)], 10, 6, grey.stroke_width(2)))
            .map_err(|e| plot_err(path, e))?
            .label("perfect calibration")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], grey.stroke_width(2)));
        for (i, c) in curves.iter().enumerate() {
            let color = if c.label == "pooled" { BLACK } else { PALETTE[i % PALETTE.len()] };
            let pts: Vec<(f64, f64)> =
                c.diagram.expected.iter().copied().zip(c.diagram.observed.iter().copied()).collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(3)))
                .map_err(|e| plot_err(path, e))?
                .label(format!("{} (UCS = {:.3})", c.label, c.ucs))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(3)));
            if pts.len() <= 30 {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                    .map_err(|e| plot_err(path, e))?;
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FAMILY, 20))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    save_rgb(path, buf, (w, h))
}

/// Draws UCS against σ_pred (log x axis) for the σ-simulation: with and without outliers, a dashed vertical line
/// at σ_true.
pub fn plot_ucs_vs_sigma(path: impl AsRef<Path>, rows: &[SigmaSimRow], sigma_true: f64, t: usize) -> Result<()> {
    let path = path.as_ref();
    if !register_with_plotters() {
        return Err(plot_err(path, "the shipped font did not load"));
    }
    if rows.is_empty() {
        return Err(plot_err(path, "no rows to plot"));
    }
    let (w, h) = PLOT_SIZE_PX;
    let xmin = rows.iter().map(|r| r.sigma_pred).fold(f64::INFINITY, f64::min).min(sigma_true) * 0.8;
    let xmax = rows.iter().map(|r| r.sigma_pred).fold(0.0, f64::max).max(sigma_true) * 1.25;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("UCS vs predicted σ (T = {t}, σ_true = {sigma_true})"), (FAMILY, 28))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(75)
            .build_cartesian_2d((xmin..xmax).log_scale(), 0f64..1.05f64)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("predicted standard deviation σ_pred (log scale)")
            .y_desc("UCS")
            .axis_desc_style((FAMILY, 24))
            .label_style((FAMILY, 20))
            .y_labels(12)
            .x_label_formatter(&|v| format!("{v}"))
            .y_label_formatter(&|v| format!("{v:.1}"))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        let grey = RGBColor(120, 120, 120);
        chart
            .draw_series(DashedLineSeries::new([(sigma_true, 0.0), (sigma_true, 1.05)], 10, 6, grey.stroke_width(2)))
            .map_err(|e| plot_err(path, e))?
            .label(format!("σ_true = {sigma_true}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], grey.stroke_width(2)));
        let at_true = rows.iter().find(|r| (r.sigma_pred - sigma_true).abs() < 1e-12).map(|r| r.ucs);
        type Series = (String, RGBColor, Vec<(f64, f64)>);
        let series: [Series; 2] = [
            (
                match at_true {
                    Some(u) => format!("without outliers (UCS = {u:.3} at σ_true)"),
                    None => "without outliers".to_string(),
                },
                PALETTE[0],
                rows.iter().map(|r| (r.sigma_pred, r.ucs)).collect(),
            ),
            (
                format!("with {} outlier(s)", rows[0].outliers),
                PALETTE[1],
                rows.iter().map(|r| (r.sigma_pred, r.ucs_with_outliers)).collect(),
            ),
        ];
        for (i, (label, color, pts)) in series.into_iter().enumerate() {
            let width = if i == 0 { 5 } else { 2 };
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(width)))
                .map_err(|e| plot_err(path, e))?
                .label(label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(width)));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, if i == 0 { 6 } else { 3 }, color.filled())))
                .map_err(|e| plot_err(path, e))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font((FAMILY, 20))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    save_rgb(path, buf, (w, h))
}
