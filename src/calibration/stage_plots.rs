//! The stage sweep's outputs for people: a Markdown table per measure and a PNG of UCS along the pipeline, one
//! line per (σ_q, wrong fraction) setting, drawn like [`crate::report::plots`] (plotters' bitmap backend, the
//! shipped DejaVu Sans, 900 × 800 px).

use super::stages::{PoseStageScore, ScalarScore, Stage, StageSetting, StageSweepReport};
use crate::report::font::{register_with_plotters, FAMILY};
use crate::report::plots::{plot_err, save_rgb, PALETTE, PLOT_SIZE_PX};
use crate::Result;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Which part of a pose stage a table or plot shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PosePart {
    /// The rotation matrix's components.
    Rotation,
    /// The translation's components.
    Translation,
}

impl PosePart {
    fn of(self, p: &PoseStageScore) -> &ScalarScore {
        match self {
            PosePart::Rotation => &p.rotation_matrix,
            PosePart::Translation => &p.translation,
        }
    }

    fn name(self) -> &'static str {
        match self {
            PosePart::Rotation => "rotation",
            PosePart::Translation => "translation",
        }
    }
}

/// A stage's scalar score of one setting (queries or a pose stage's `part`); None for correspondences.
fn scalar(s: &StageSetting, stage: Stage, part: PosePart) -> Option<&ScalarScore> {
    match stage {
        Stage::Queries => s.queries.as_ref(),
        Stage::Correspondences => None,
        Stage::Hypotheses => s.hypotheses.as_ref().map(|p| part.of(p)),
        Stage::Refined => s.refined.as_ref().map(|p| part.of(p)),
        Stage::EnsembleMean => s.ensemble_mean.as_ref().map(|p| part.of(p)),
    }
}

/// The paper's UCS of a stage (the ensemble mixture's PIT UCS for correspondences).
pub fn stage_ucs(s: &StageSetting, stage: Stage, part: PosePart) -> Option<f64> {
    match stage {
        Stage::Correspondences => s.correspondences.as_ref().map(|c| c.ensemble.ucs),
        _ => scalar(s, stage, part).map(|v| v.ucs),
    }
}

fn f3(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".into(), |v| format!("{v:.3}"))
}

/// Markdown tables: per setting, UCS along the pipeline (rotation and translation), the finite-N UCS and spread
/// ratio of the scalar stages, the so(3) / 3-D χ² UCS, NLL, and the share of wrong stage means.
pub fn stage_tables_markdown(r: &StageSweepReport) -> String {
    let mut md = String::new();
    let head = |md: &mut String, cols: &[&str]| {
        let _ = writeln!(md, "| setting | {} |", cols.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(cols.len()));
    };
    for part in [PosePart::Rotation, PosePart::Translation] {
        let _ = writeln!(md, "UCS along the pipeline ({} components for the pose stages):\n", part.name());
        head(
            &mut md,
            &["queries", "correspondences (ensemble / member)", "P3P hypotheses", "refined", "ensemble mean"],
        );
        for s in &r.settings {
            let corr = s
                .correspondences
                .as_ref()
                .map_or("n/a".into(), |c| format!("{:.3} / {:.3}", c.ensemble.ucs, c.member.ucs));
            let _ = writeln!(
                md,
                "| {} | {} | {corr} | {} | {} | {} |",
                s.label,
                f3(stage_ucs(s, Stage::Queries, part)),
                f3(stage_ucs(s, Stage::Hypotheses, part)),
                f3(stage_ucs(s, Stage::Refined, part)),
                f3(stage_ucs(s, Stage::EnsembleMean, part)),
            );
        }
        md.push('\n');
    }
    let _ = writeln!(md, "Finite-N UCS / spread ratio (1 = members scatter as much as they err):\n");
    head(&mut md, &["queries", "P3P R", "P3P t", "refined R", "refined t", "mean R", "mean t"]);
    for s in &r.settings {
        let cell = |stage: Stage, part: PosePart| {
            scalar(s, stage, part).map_or("n/a".into(), |v| format!("{} / {}", f3(v.ucs_finite_n), f3(v.spread_ratio)))
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            s.label,
            cell(Stage::Queries, PosePart::Rotation),
            cell(Stage::Hypotheses, PosePart::Rotation),
            cell(Stage::Hypotheses, PosePart::Translation),
            cell(Stage::Refined, PosePart::Rotation),
            cell(Stage::Refined, PosePart::Translation),
            cell(Stage::EnsembleMean, PosePart::Rotation),
            cell(Stage::EnsembleMean, PosePart::Translation),
        );
    }
    let _ = writeln!(md, "\nCorrespondences: NLL (nats) ensemble / member, mean p(true sample):\n");
    head(&mut md, &["NLL ensemble", "NLL member", "mean p_true", "surface samples"]);
    for s in &r.settings {
        if let Some(c) = &s.correspondences {
            let _ = writeln!(
                md,
                "| {} | {:.3} | {:.3} | {:.3} | {} |",
                s.label, c.ensemble.nll, c.member.nll, c.ensemble.mean_p_true, c.surface_samples
            );
        }
    }
    let _ = writeln!(md, "\nPose stages: χ² UCS (so(3) rotation / 3-D translation), NLL, errors and bias:\n");
    head(
        &mut md,
        &[
            "stage",
            "crops",
            "so(3) UCS",
            "t 3-D UCS",
            "NLL R / t (nats)",
            "mean wrong",
            "median MSSD/d",
            "median depth error",
            "mean z of t",
        ],
    );
    for s in &r.settings {
        for (name, p) in [("P3P", &s.hypotheses), ("refined", &s.refined), ("mean", &s.ensemble_mean)] {
            let Some(p) = p else { continue };
            let _ = writeln!(
                md,
                "| {} | {name} | {} | {:.3} | {:.3} | {:.2} / {:.2} | {:.2} | {} | {:+.2} % | {:+.2} |",
                s.label,
                p.detections,
                p.so3_rotation.ucs,
                p.translation_3d.ucs,
                p.rotation_matrix.nll,
                p.translation.nll,
                p.mean_wrong_share,
                f3(p.median_mssd_over_diameter),
                100.0 * p.median_depth_error_rel,
                p.translation.mean_z,
            );
        }
    }
    md
}

/// Writes `stages_ucs_rotation.png` and `stages_ucs_translation.png` into `out`: UCS (y, −1 … 1) at each stage
/// (x), one solid line per setting, dashed its finite-N UCS where the stage has one. Gives their paths.
pub fn plot_stages(out: &Path, r: &StageSweepReport) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for part in [PosePart::Rotation, PosePart::Translation] {
        let path = out.join(format!("stages_ucs_{}.png", part.name()));
        plot_one(&path, r, part)?;
        files.push(path);
    }
    Ok(files)
}

fn plot_one(path: &Path, r: &StageSweepReport, part: PosePart) -> Result<()> {
    if !register_with_plotters() {
        return Err(plot_err(path, "the shipped font did not load"));
    }
    let (w, h) = PLOT_SIZE_PX;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let title = format!("UCS by stage ({}, N = {}, {})", part.name(), r.members, r.source);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 26))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(75)
            .build_cartesian_2d(-0.3f64..4.3f64, -1f64..1f64)
            .map_err(|e| plot_err(path, e))?;
        let names = ["queries", "corresp.", "P3P", "refined", "mean"];
        chart
            .configure_mesh()
            .x_desc("pipeline stage")
            .y_desc("UCS (dashed: finite-N UCS)")
            .axis_desc_style((FAMILY, 24))
            .label_style((FAMILY, 20))
            .x_labels(5)
            .y_labels(11)
            .x_label_formatter(&|v| {
                let i = v.round();
                if (v - i).abs() < 1e-6 && (0.0..5.0).contains(&i) {
                    names[i as usize].to_string()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|v| format!("{v:.1}"))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (i, s) in r.settings.iter().enumerate() {
            let c = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = Stage::ALL
                .iter()
                .enumerate()
                .filter_map(|(x, &st)| stage_ucs(s, st, part).map(|u| (x as f64, u)))
                .collect();
            let style = c.stroke_width(3);
            chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(|e| plot_err(path, e))?
                .label(s.label.clone())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], style));
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 5, c.filled()))).map_err(|e| plot_err(path, e))?;
            let fin: Vec<(f64, f64)> = Stage::ALL
                .iter()
                .enumerate()
                .filter_map(|(x, &st)| scalar(s, st, part).and_then(|v| v.ucs_finite_n).map(|u| (x as f64, u)))
                .collect();
            chart.draw_series(DashedLineSeries::new(fin, 8, 5, c.stroke_width(2))).map_err(|e| plot_err(path, e))?;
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
