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

/// Most lines read from one training log (a 500 000-step SurfEmb run logs one line per step).
pub const MAX_LOG_LINES: usize = 10_000_000;

/// A run's losses from the `log.jsonl` that `posemble train` writes (one object per step with `step`,
/// `nce_loss` and `mask_loss`), each smoothed by a trailing mean over `window` logged steps (1 = raw), so that ten
/// noisy per-step curves stay readable in one picture. Errors name the file, the line and the field.
pub fn read_loss_log(path: impl AsRef<Path>, label: &str, window: usize) -> Result<LossSeries> {
    use crate::Error;
    let path = path.as_ref();
    if window == 0 {
        return Err(Error::invalid("smoothing window", "must be ≥ 1 step"));
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut raw: Vec<(f64, f64, f64)> = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        if raw.len() >= MAX_LOG_LINES {
            return Err(Error::parse(path, "lines", format!("more than {MAX_LOG_LINES}")));
        }
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(|e| Error::parse(path, format!("line {}", i + 1), e.to_string()))?;
        let field = |k: &str| {
            v.get(k)
                .and_then(|x| x.as_f64())
                .ok_or_else(|| Error::parse(path, format!("line {}: {k}", i + 1), "missing or not a number"))
        };
        raw.push((field("step")?, field("nce_loss")?, field("mask_loss")?));
    }
    if raw.is_empty() {
        return Err(Error::parse(path, "lines", "no logged step"));
    }
    let smooth = |k: usize, pick: fn(&(f64, f64, f64)) -> f64| -> f64 {
        let lo = (k + 1).saturating_sub(window);
        raw[lo..=k].iter().map(pick).sum::<f64>() / (k + 1 - lo) as f64
    };
    let nce = (0..raw.len()).map(|k| (raw[k].0, smooth(k, |r| r.1))).collect();
    let mask = (0..raw.len()).map(|k| (raw[k].0, smooth(k, |r| r.2))).collect();
    Ok(LossSeries { label: label.to_string(), nce, mask })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn read_loss_log_smooths_with_a_trailing_mean_and_names_bad_lines() {
        let dir = std::env::temp_dir().join(format!("posemble-losslog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("log.jsonl");
        let lines = [(0, 4.0, 1.0), (1, 2.0, 3.0), (2, 6.0, 2.0)];
        let text: String = lines
            .iter()
            .map(|(s, n, m)| format!("{{\"step\":{s},\"nce_loss\":{n},\"mask_loss\":{m},\"seconds\":0.1}}\n"))
            .collect();
        std::fs::write(&p, text).unwrap();
        let s = read_loss_log(&p, "seed 0", 2).unwrap();
        // Trailing means over 2: nce 4, (4+2)/2, (2+6)/2; mask 1, 2, 2.5.
        assert_eq!(s.nce, vec![(0.0, 4.0), (1.0, 3.0), (2.0, 4.0)]);
        assert_eq!(s.mask, vec![(0.0, 1.0), (1.0, 2.0), (2.0, 2.5)]);
        assert_eq!(read_loss_log(&p, "raw", 1).unwrap().nce[2], (2.0, 6.0));
        assert!(read_loss_log(&p, "w0", 0).is_err());
        std::fs::write(&p, "{\"step\":0,\"nce_loss\":1.0,\"mask_loss\":1.0}\n{\"step\":1,\"mask_loss\":2}\n").unwrap();
        let e = read_loss_log(&p, "bad", 1).unwrap_err().to_string();
        assert!(e.contains("line 2: nce_loss") && e.contains("log.jsonl"), "{e}");
        std::fs::write(&p, "").unwrap();
        assert!(read_loss_log(&p, "empty", 1).is_err());
        let png = dir.join("loss.png");
        plot_loss_curves(&png, "t", &[read_loss_log(dir.join("missing.jsonl"), "m", 1).unwrap_or_default()])
            .expect_err("a run with no points is an error");
        std::fs::remove_dir_all(&dir).ok();
    }
}
