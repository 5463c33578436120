//! The query model's calibration (the paper's pixel-wise query-embedding statistic) for `infer` runs on GT crops:
//! [`posemble::ensemble::query_calibration_run`] plus its JSON and reliability PNG.

use anyhow::Result;
use posemble::engine::Engine;
use posemble::io::bop::BopDataset;
use posemble::io::models::ModelSet;
use posemble::Error;
use serde_json::{json, Value};
use std::path::Path;

/// GT crops the query-model calibration runs on at most (a stride over the run's crops): a second pass through
/// the networks, kept to a fraction of the run's cost.
const QUERY_CAL_MAX_DETECTIONS: usize = 200;

/// The query-model calibration (the paper's pixel-wise query statistic) on the GT crops: writes
/// OUT/calibration/query.json and query_reliability.png and returns the report's entry. A one-member ensemble or
/// a statistic that cannot be formed gives `{"absent": why}` (also on stderr) instead of failing the run.
pub fn query_calibration(
    engine: &mut Engine,
    models: &ModelSet,
    ds: &BopDataset,
    out: &Path,
    max_images: Option<usize>,
) -> Result<Value> {
    use posemble::ensemble::{query_calibration_run, QueryCalibrationRun};
    let run = QueryCalibrationRun {
        max_detections: QUERY_CAL_MAX_DETECTIONS,
        max_pixels: posemble::ensemble::query_calibration::DEFAULT_MAX_PIXELS,
        max_images,
    };
    let rep = match query_calibration_run(engine, models, ds, &run) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("posemble: query-model calibration absent: {e}");
            return Ok(json!({ "absent": e.to_string() }));
        }
    };
    let dir = out.join("calibration");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    posemble::report::finite::check_finite("query calibration", &rep)?;
    let jp = dir.join("query.json");
    std::fs::write(&jp, serde_json::to_string_pretty(&rep)?).map_err(|e| Error::io(&jp, e))?;
    let png = dir.join("query_reliability.png");
    let curve = posemble::report::plots::Curve {
        label: format!("queries, {} members ({} px of {} crops)", rep.members, rep.pixels_used, rep.detections),
        diagram: &rep.reliability,
        ucs: rep.ucs,
    };
    posemble::report::plots::plot_reliability(
        &png,
        &format!("Query model ensemble ({})", engine.source().label()),
        "expected confidence level p",
        &[curve],
    )?;
    Ok(json!({
        "ucs": rep.ucs, "pixels": rep.pixels_used, "pixels_seen": rep.pixels_seen, "detections": rep.detections,
        "png": png, "json": jp,
    }))
}
