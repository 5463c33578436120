//! PNGs of the failure-detection curves (ROC for "wrong" and for "out of domain", risk–coverage, AR–coverage) and
//! of the SO(3)-aware reliability diagrams, drawn like [`crate::report::plots`] (plotters' bitmap backend, the
//! shipped DejaVu Sans, 900 × 800 px).

use super::failure::{FailureReport, ScoreReport};
use super::so3_report::So3Report;
use crate::report::font::{register_with_plotters, FAMILY};
use crate::report::plots::{plot_err, plot_reliability, save_rgb, Curve, PALETTE, PLOT_SIZE_PX};
use crate::Result;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One line of a chart.
struct Series {
    label: String,
    points: Vec<(f64, f64)>,
    dashed: bool,
    color: RGBColor,
}

/// A line chart on [0, 1]², with an optional dashed grey diagonal and the legend where the curves are not.
fn plot_lines(
    path: &Path,
    title: &str,
    axes: (&str, &str),
    legend: SeriesLabelPosition,
    diagonal: bool,
    series: &[Series],
) -> Result<()> {
    let y_max = 1.0;
    if !register_with_plotters() {
        return Err(plot_err(path, "the shipped font did not load"));
    }
    let (w, h) = PLOT_SIZE_PX;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 28))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(75)
            .build_cartesian_2d(0f64..1f64, 0f64..y_max)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc(axes.0)
            .y_desc(axes.1)
            .axis_desc_style((FAMILY, 24))
            .label_style((FAMILY, 20))
            .x_labels(11)
            .y_labels(11)
            .x_label_formatter(&|v| format!("{v:.1}"))
            .y_label_formatter(&|v| format!("{v:.2}"))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        if diagonal {
            let grey = RGBColor(120, 120, 120);
            chart
                .draw_series(DashedLineSeries::new([(0.0, 0.0), (1.0, y_max.min(1.0))], 10, 6, grey.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?
                .label("chance")
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], grey.stroke_width(2)));
        }
        for s in series {
            let c = s.color;
            let style = c.stroke_width(if s.dashed { 2 } else { 3 });
            if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(s.points.clone(), 8, 5, style))
                    .map_err(|e| plot_err(path, e))?
                    .label(s.label.clone())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], style));
            } else {
                chart
                    .draw_series(LineSeries::new(s.points.clone(), style))
                    .map_err(|e| plot_err(path, e))?
                    .label(s.label.clone())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], style));
            }
        }
        chart
            .configure_series_labels()
            .position(legend)
            .label_font((FAMILY, 20))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    save_rgb(path, buf, (w, h))
}

/// Picks one ROC curve and its AUROC out of a score's report.
type RocPick<'a> = &'a dyn Fn(&ScoreReport) -> (&Vec<[f64; 2]>, Option<f64>);

fn fmt_opt(x: Option<f64>) -> String {
    x.map_or("n/a".into(), |v| format!("{v:.3}"))
}

/// Coverage k/n for k = 1..=n.
fn coverage_points(ys: &[f64]) -> Vec<(f64, f64)> {
    let n = ys.len() as f64;
    ys.iter().enumerate().map(|(i, &y)| ((i + 1) as f64 / n, y)).collect()
}

/// Writes `failure_roc_wrong_DOMAIN.png`, `failure_risk_coverage_DOMAIN.png`, `failure_ar_coverage_DOMAIN.png`
/// and, for "all", `failure_roc_out_of_domain.png` into `out`; gives their paths.
pub fn plot_failure(out: &Path, r: &FailureReport) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let dom = r.domain.replace('_', "-");
    let color = |i: usize| PALETTE[i % PALETTE.len()];
    let roc = |pick: RocPick<'_>| -> Vec<Series> {
        r.scores
            .iter()
            .enumerate()
            .filter(|(_, s)| !pick(s).0.is_empty())
            .map(|(i, s)| Series {
                label: format!("{} (AUROC = {})", s.score, fmt_opt(pick(s).1)),
                points: pick(s).0.iter().map(|p| (p[0], p[1])).collect(),
                dashed: false,
                color: color(i),
            })
            .collect()
    };
    let wrong = roc(&|s| (&s.roc_wrong, s.auroc_wrong));
    if !wrong.is_empty() {
        let f = out.join(format!("failure_roc_wrong_{}.png", r.domain));
        let title = format!("ROC: mean pose wrong at MSSD 0.1·d — {dom} ({} of {})", r.wrong, r.detections);
        plot_lines(
            &f,
            &title,
            ("false-positive rate", "true-positive rate"),
            SeriesLabelPosition::LowerRight,
            true,
            &wrong,
        )?;
        files.push(f);
    }
    let ood = roc(&|s| (&s.roc_out_of_domain, s.auroc_out_of_domain));
    if !ood.is_empty() {
        let f = out.join("failure_roc_out_of_domain.png");
        plot_lines(
            &f,
            "ROC: out-of-domain vs in-domain",
            ("false-positive rate", "true-positive rate"),
            SeriesLabelPosition::LowerRight,
            true,
            &ood,
        )?;
        files.push(f);
    }
    let mut risk: Vec<Series> = r
        .scores
        .iter()
        .enumerate()
        .map(|(i, s)| Series {
            label: format!("{} (AURC = {:.3})", s.score, s.aurc),
            points: coverage_points(&s.risk_coverage),
            dashed: false,
            color: color(i),
        })
        .collect();
    let n = r.detections;
    let oracle: Vec<f64> = (1..=n).map(|k| k.saturating_sub(n - r.wrong) as f64 / k as f64).collect();
    risk.push(Series {
        label: format!("oracle (AURC = {:.3})", r.oracle_aurc),
        points: coverage_points(&oracle),
        dashed: true,
        color: BLACK,
    });
    risk.push(Series {
        label: format!("random (AURC = {:.3})", r.random_aurc),
        points: vec![(0.0, r.random_aurc), (1.0, r.random_aurc)],
        dashed: true,
        color: RGBColor(120, 120, 120),
    });
    let f = out.join(format!("failure_risk_coverage_{}.png", r.domain));
    let title = format!("Risk–coverage — {dom} ({n} detections)");
    plot_lines(
        &f,
        &title,
        ("coverage (most certain kept)", "risk: share wrong at MSSD 0.1·d"),
        SeriesLabelPosition::UpperLeft,
        false,
        &risk,
    )?;
    files.push(f);
    let ar: Vec<Series> = r
        .scores
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let at = |c: f64| s.ar_at_coverage.iter().find(|a| a.coverage == c).map_or(f64::NAN, |a| a.ar_mssd_mspd);
            Series {
                label: format!("{} (AR at 50/80/100 %: {:.2}/{:.2}/{:.2})", s.score, at(0.5), at(0.8), at(1.0)),
                points: coverage_points(&s.ar_coverage),
                dashed: false,
                color: color(i),
            }
        })
        .collect();
    let f = out.join(format!("failure_ar_coverage_{}.png", r.domain));
    let title = format!("AR_MSSD+MSPD of the kept detections — {dom}");
    plot_lines(
        &f,
        &title,
        ("coverage (most certain kept)", "(AR_MSSD + AR_MSPD) / 2"),
        SeriesLabelPosition::LowerLeft,
        false,
        &ar,
    )?;
    files.push(f);
    Ok(files)
}

/// Writes `reliability_so3_DOMAIN.png`: the χ² diagrams of the so(3) rotation and 3-D translation Gaussians,
/// their finite-ensemble references, and the pooled per-component curves are in the `uncertainty` PNGs.
pub fn plot_so3(out: &Path, r: &So3Report) -> Result<PathBuf> {
    let mut curves = vec![
        Curve {
            label: "so(3) rotation, χ²(k)".into(), diagram: &r.so3_rotation.reliability, ucs: r.so3_rotation.ucs
        },
        Curve {
            label: "translation 3-D, χ²(3)".into(),
            diagram: &r.translation_3d.reliability,
            ucs: r.translation_3d.ucs,
        },
    ];
    if let Some(e) = &r.so3_rotation.exchangeable {
        curves.push(Curve { label: "so(3), finite-N F(k, N−k)".into(), diagram: &e.reliability, ucs: e.ucs });
    }
    if let Some(e) = &r.translation_3d.exchangeable {
        curves.push(Curve { label: "translation, finite-N F(3, N−3)".into(), diagram: &e.reliability, ucs: e.ucs });
    }
    let f = out.join(format!("reliability_so3_{}.png", r.domain));
    let title = format!("SO(3)-aware calibration — {} ({} detections)", r.domain.replace('_', "-"), r.detections);
    plot_reliability(&f, &title, "expected level p (ellipsoid probability)", &curves)?;
    Ok(f)
}
